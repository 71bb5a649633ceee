"""The error of a bad config or data file (the lowest core module: config, scenario and profiles
all raise it)."""


class ConfigError(ValueError):
    """A config or data file broke a rule: the message names the file, the key, the value and the rule."""

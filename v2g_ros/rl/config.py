"""Typed training configuration (config/train_default.yaml), validated on load.

Every value the paper gives is marked with its place in the paper; every other value cites its
source in the YAML's comments and docs/training.md. The defaults below are the YAML's (a test checks
that they agree), so TrainConfig() is the shipped training setup.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from v2g_ros.core.config import load_yaml_file
from v2g_ros.core.observation import ACTION_REFERENCES, OBSERVATION_KINDS

DEFAULT_TRAIN_CONFIG_NAME = "train_default.yaml"
# The imitation's days (rl/imitation.py) take the seeds day_seed(IMITATION_SEED_START + j): above every
# training episode's and below the next training seed's block (the rules at the end of train_config_from_dict).
IMITATION_SEED_START = 500_000
ALGORITHMS = ("macpo", "ppo")
OBSERVATIONS = OBSERVATION_KINDS
TRAINING_DAYS = ("scenario", "distribution", "user")
ACTION_RANGES = ("sop", "feasible")  # core/env.py
REWARD_NORMALIZATIONS = ("fixed", "zero_day")  # core/env.py


class TrainConfigError(ValueError):
    """A training config broke a rule: the message names the file, the key, the value and the rule."""


@dataclass(frozen=True)
class TrainConfig:
    algo: str = "macpo"
    seed: int = 0
    episodes: int = 3500  # paper Sec. IV-B
    n_parallel_days: int = 5  # paper Sec. IV-B: 5 parallel environments
    scenario_config: str | None = None  # None: the default scenario
    observation: str = "paper"  # what the agents observe (core/observation.py)
    # scenario: the scenario's day with sessions sampled per day; distribution: days drawn from the
    # train split of the day distribution (core/day_distribution.py, days_config)
    days: str = "scenario"
    days_config: str | None = None  # None: config/days_default.yaml
    user_sessions_csv: str | None = None  # days: user: the sessions CSV spanning many days (docs/days.md)
    user_profiles_csv: str | None = None  # days: user: the profiles time series
    action_range: str = "sop"  # sop: eq. (7)'s SOP limits (the paper); feasible: the safety layer's interval
    action_reference: str = "none"  # none: a is the action (the paper); flat_load: a corrects the flat-load rule
    reward_normalization: str = "fixed"  # fixed: reward.scale; zero_day: each day's doing-nothing cost
    hidden_sizes: tuple[int, ...] = (64, 64)
    log_std_init: float = -0.5
    min_log_std: float | None = -3.0  # floor of the MACPO policies' learnable log std (None: unbounded)
    obs_clip: float = 10.0
    gamma: float = 0.99  # paper Sec. IV-B
    gae_lambda: float = 0.95  # paper Sec. IV-B
    bootstrap_final_value: bool = False  # V(s_K) = 0: the day is the whole task (buffer.py)
    cost_limit: float = 0.1  # d, paper Sec. IV-B; per-step average cost (fraction of steps violated)
    max_kl: float = 0.01  # delta, the KL radius (TRPO / HATRPO / OmniSafe CPO default; the YAML says why)
    cg_iterations: int = 10  # paper Sec. IV-B
    cg_damping: float = 0.1
    line_search_steps: int = 10  # paper Sec. IV-B
    line_search_backtrack: float = 0.8
    critic_lr: float = 5e-4  # paper Sec. IV-B
    critic_epochs: int = 20
    value_normalization: bool = True  # MACPO's reward critic regresses on running-normalised returns
    ppo_lr: float = 3e-4
    ppo_epochs: int = 10
    ppo_clip: float = 0.2
    ppo_minibatches: int = 4
    ppo_max_grad_norm: float = 0.5
    ppo_target_kl: float = 0.01
    ppo_min_log_std: float | None = None  # floor of BL5's log std (None: unbounded)
    # DAgger rounds imitating MPC before the first episode (rl/imitation.py; 0: none), the days each round
    # labels, the full-batch Adam epochs and learning rate of each round's fit
    imitation_rounds: int = 0
    imitation_days: int = 100
    imitation_epochs: int = 1000
    imitation_lr: float = 1e-3
    checkpoint_every_s: float = 120.0  # wall time between resumable training states (and one at the end)
    day_seed_offset: int = 1_000_000

    def day_seed(self, episode: int) -> int:
        """Seed of the B days of a training episode: training never uses seeds below the offset."""
        return self.day_seed_offset * (self.seed + 1) + episode

    def to_dict(self) -> dict[str, Any]:
        data = dataclasses.asdict(self)
        data["hidden_sizes"] = list(self.hidden_sizes)
        return data


_POSITIVE_INT = ("episodes", "n_parallel_days", "cg_iterations", "line_search_steps", "critic_epochs",
                 "ppo_epochs", "ppo_minibatches", "day_seed_offset", "imitation_days", "imitation_epochs")
_POSITIVE_FLOAT = ("obs_clip", "max_kl", "critic_lr", "ppo_lr", "ppo_clip", "ppo_max_grad_norm", "ppo_target_kl",
                   "checkpoint_every_s", "imitation_lr")
# Keys that change neither the trajectory nor the weights: a resumed run may set them anew.
RESUMABLE_CHANGES = ("episodes", "checkpoint_every_s")
_UNIT_INTERVAL = ("gamma", "gae_lambda", "line_search_backtrack")


def _fail(source: str, key: str, value: Any, rule: str) -> None:
    raise TrainConfigError(f"{source}: key '{key}' = {value!r}: {rule}")


# Plausible upper bounds (docs/data_formats.md, "Plausible ranges"): far above any run of this project, low enough that a
# typo fails on load instead of allocating networks or buffers that exhaust memory.
_MAX_INT = {"episodes": 10_000_000, "n_parallel_days": 1_000, "cg_iterations": 1_000, "line_search_steps": 1_000,
            "critic_epochs": 1_000, "ppo_epochs": 1_000, "ppo_minibatches": 10_000, "imitation_rounds": 100,
            "imitation_days": 100_000, "imitation_epochs": 1_000_000}
MAX_HIDDEN_SIZE = 4_096


def train_config_from_dict(data: dict[str, Any], source: str = "<dict>") -> TrainConfig:
    fields = {f.name: f for f in dataclasses.fields(TrainConfig)}
    for key in data:
        if key not in fields:
            _fail(source, key, data[key], f"unknown key; allowed: {', '.join(sorted(fields))}")
        value = data[key]
        if isinstance(value, float) and not math.isfinite(value):
            _fail(source, key, value, "must be finite (no NaN or inf)")
        if key in _MAX_INT and isinstance(value, int) and value > _MAX_INT[key]:
            _fail(source, key, value, f"must be <= {_MAX_INT[key]} (plausible upper bound)")
    values = dict(data)
    if "hidden_sizes" in values:
        sizes = values["hidden_sizes"]
        if not isinstance(sizes, (list, tuple)) or not sizes or \
                not all(isinstance(h, int) and 0 < h <= MAX_HIDDEN_SIZE for h in sizes):
            _fail(source, "hidden_sizes", sizes, f"must be a non-empty list of integers in [1, {MAX_HIDDEN_SIZE}]")
        values["hidden_sizes"] = tuple(sizes)
    for key in _POSITIVE_INT:
        if key in values and (not isinstance(values[key], int) or isinstance(values[key], bool) or values[key] <= 0):
            _fail(source, key, values[key], "must be a positive integer")
    for key in _POSITIVE_FLOAT:
        if key in values and (not isinstance(values[key], (int, float)) or not 0 < values[key] < math.inf):
            _fail(source, key, values[key], "must be a positive finite number")
        elif key in values:
            values[key] = float(values[key])
    for key in _UNIT_INTERVAL:
        if key in values and (not isinstance(values[key], (int, float)) or not 0 < values[key] <= 1):
            _fail(source, key, values[key], "must lie in (0, 1]")
        elif key in values:
            values[key] = float(values[key])
    for key in ("cost_limit", "cg_damping", "log_std_init"):
        if key in values:
            if not isinstance(values[key], (int, float)) or isinstance(values[key], bool):
                _fail(source, key, values[key], "must be a number")
            values[key] = float(values[key])
    for key in ("min_log_std", "ppo_min_log_std"):  # after log_std_init is checked as a number
        if values.get(key) is not None:
            floor = values[key]
            if not isinstance(floor, (int, float)) or isinstance(floor, bool):
                _fail(source, key, floor, "must be a number or null")
            values[key] = float(floor)
            if values[key] > values.get("log_std_init", TrainConfig.log_std_init):
                _fail(source, key, floor, "must not exceed log_std_init")
    if values.get("cost_limit", 0.0) < 0 or values.get("cg_damping", 0.0) < 0:
        key = "cost_limit" if values.get("cost_limit", 0.0) < 0 else "cg_damping"
        _fail(source, key, values[key], "must be >= 0")
    for key in ("bootstrap_final_value", "value_normalization"):
        if key in values and not isinstance(values[key], bool):
            _fail(source, key, values[key], "must be true or false")
    if "algo" in values and values["algo"] not in ALGORITHMS:
        _fail(source, "algo", values["algo"], f"must be one of {ALGORITHMS}")
    if "observation" in values and values["observation"] not in OBSERVATIONS:
        _fail(source, "observation", values["observation"], f"must be one of {OBSERVATIONS}")
    if "days" in values and values["days"] not in TRAINING_DAYS:
        _fail(source, "days", values["days"], f"must be one of {TRAINING_DAYS}")
    if values.get("days") == "user":
        for key in ("user_sessions_csv", "user_profiles_csv"):
            if not values.get(key):
                _fail(source, key, values.get(key), "days: user needs the user's sessions CSV and profiles series")
    if "action_range" in values and values["action_range"] not in ACTION_RANGES:
        _fail(source, "action_range", values["action_range"], f"must be one of {ACTION_RANGES}")
    if "action_reference" in values and values["action_reference"] not in ACTION_REFERENCES:
        _fail(source, "action_reference", values["action_reference"], f"must be one of {ACTION_REFERENCES}")
    if values.get("action_reference", "none") != "none" and values.get("observation", "paper") != "scale_free":
        _fail(source, "action_reference", values["action_reference"],
              "needs observation: scale_free (the rule reads its forecast)")
    if "reward_normalization" in values and values["reward_normalization"] not in REWARD_NORMALIZATIONS:
        _fail(source, "reward_normalization", values["reward_normalization"], f"must be one of {REWARD_NORMALIZATIONS}")
    rounds = values.get("imitation_rounds", 0)
    if not isinstance(rounds, int) or isinstance(rounds, bool) or rounds < 0:
        _fail(source, "imitation_rounds", rounds, "must be a non-negative integer")
    if rounds and values.get("algo", TrainConfig.algo) != "macpo":
        _fail(source, "imitation_rounds", rounds, "imitation fits MACPO's per-agent policies: needs algo: macpo")
    if rounds and values.get("observation", TrainConfig.observation) != "scale_free":
        _fail(source, "imitation_rounds", rounds, "one network learns every EVA's labels: needs observation: scale_free")
    if rounds and values.get("episodes", TrainConfig.episodes) > IMITATION_SEED_START:
        _fail(source, "episodes", values["episodes"],
              f"with imitation_rounds the episodes' day seeds must stay below the imitation's (<= {IMITATION_SEED_START})")
    offset = values.get("day_seed_offset", TrainConfig.day_seed_offset)
    if rounds and rounds * values.get("imitation_days", TrainConfig.imitation_days) > offset - IMITATION_SEED_START:
        _fail(source, "imitation_days", values.get("imitation_days", TrainConfig.imitation_days),
              f"imitation_rounds x imitation_days must be <= day_seed_offset - {IMITATION_SEED_START} "
              f"= {offset - IMITATION_SEED_START} (the imitation's day seeds stay in this seed's block)")
    if "seed" in values and (not isinstance(values["seed"], int) or values["seed"] < 0):
        _fail(source, "seed", values["seed"], "must be a non-negative integer")
    return TrainConfig(**values)


def default_train_config_path() -> Path:
    """config/train_default.yaml from the source tree, else from the installed package share dir."""
    repo_path = Path(__file__).resolve().parents[2] / "config" / DEFAULT_TRAIN_CONFIG_NAME
    if repo_path.is_file():
        return repo_path
    try:
        from ament_index_python.packages import get_package_share_directory

        share_path = Path(get_package_share_directory("v2g_ros")) / "config" / DEFAULT_TRAIN_CONFIG_NAME
        if share_path.is_file():
            return share_path
    except (ImportError, LookupError):
        pass
    raise TrainConfigError(
        f"default config {DEFAULT_TRAIN_CONFIG_NAME} not found in {repo_path.parent} nor in the v2g_ros share dir"
    )


def load_train_config(path: str | Path | None = None, **overrides: Any) -> TrainConfig:
    """Read the YAML (default config/train_default.yaml) and apply non-None overrides."""
    path = Path(path) if path is not None else default_train_config_path()
    data = load_yaml_file(path, TrainConfigError) or {}
    if not isinstance(data, dict):
        raise TrainConfigError(f"{path}: top level must be a mapping of keys to values, got {type(data).__name__}")
    data.update({k: v for k, v in overrides.items() if v is not None})
    return train_config_from_dict(data, source=str(path))

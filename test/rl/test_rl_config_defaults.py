"""TrainConfig's code defaults are config/train_default.yaml's values: one source of defaults."""

import dataclasses

import yaml

from v2g_ros.rl.config import TrainConfig, default_train_config_path, load_train_config


def test_every_yaml_key_is_a_field_and_every_field_default_equals_the_yaml():
    raw = yaml.safe_load(default_train_config_path().read_text())
    fields = {f.name for f in dataclasses.fields(TrainConfig)}
    assert set(raw) == fields, f"YAML only: {sorted(set(raw) - fields)}; code only: {sorted(fields - set(raw))}"
    defaults, shipped = TrainConfig().to_dict(), load_train_config().to_dict()
    differing = {key: (defaults[key], shipped[key]) for key in fields if defaults[key] != shipped[key]}
    assert differing == {}, f"code default != YAML (code, YAML): {differing}"


def test_the_check_sees_a_differing_default():
    shipped = load_train_config()
    assert TrainConfig(max_kl=0.1).to_dict() != shipped.to_dict()
    assert dataclasses.replace(shipped, critic_epochs=5) != TrainConfig()

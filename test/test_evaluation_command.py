"""`v2g evaluate` argument handling: bad input fails with exit code 2 and a message, before any solve."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from v2g_ros.commands import evaluate


def _args(**overrides) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    evaluate.add_arguments(parser)
    args = parser.parse_args([])
    for key, value in overrides.items():
        setattr(args, key, value)
    return args


def test_defaults_follow_the_issue():
    args = _args()
    assert (args.days, args.out, args.config, args.strategies) == (365, "results", None, None)


def test_unknown_strategy_is_rejected(capsys):
    assert evaluate.run(_args(strategies="BL1,BL9")) == 2
    assert "BL9" in capsys.readouterr().out


def test_non_positive_days_are_rejected(capsys):
    assert evaluate.run(_args(days=0)) == 2
    assert "--days = 0" in capsys.readouterr().out


def test_missing_config_file_is_reported(tmp_path, capsys):
    assert evaluate.run(_args(config=str(tmp_path / "missing.yaml"))) == 2
    assert "missing.yaml" in capsys.readouterr().out


def test_non_positive_workers_are_rejected(capsys):
    assert evaluate.run(_args(workers=0)) == 2
    assert "--workers = 0" in capsys.readouterr().out


def test_simulate_and_evaluate_accept_the_same_strategy_names(capsys):
    from v2g_ros.commands import simulate
    from v2g_ros.core.strategies import STRATEGY_ALIASES, STRATEGY_NAMES

    parser = argparse.ArgumentParser()
    simulate.add_arguments(parser)
    for name in STRATEGY_NAMES + tuple(STRATEGY_ALIASES):
        assert parser.parse_args(["--strategy", name]).strategy == name
        # evaluate checks the names before the day count: a known name fails only on --days 0
        assert evaluate.run(_args(strategies=name, days=0)) == 2
        assert "--days = 0" in capsys.readouterr().out


def _small_config_file(tmp_path, n_ev: int, eva_sizes: list[int]):
    import yaml

    from v2g_ros.core.config import default_config_path

    data = yaml.safe_load(default_config_path().read_text())
    data["fleet"].update(n_ev=n_ev, eva_sizes=eva_sizes)
    path = tmp_path / "small.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_evaluate_reports_the_gap_closed_and_the_ratio_to_opt(tmp_path, capsys):
    import pandas as pd

    config = _small_config_file(tmp_path, 16, [4, 4, 4, 4])
    out = tmp_path / "out"
    assert evaluate.run(_args(config=str(config), strategies="zero,uncontrolled,OPT", days=1, workers=1, out=str(out))) == 0
    assert "share of the gap closed" in capsys.readouterr().out
    table = pd.read_csv(out / "gap_closed.csv", index_col=0)
    assert list(table.columns) == ["zero", "BL1", "OPT"]
    g = table.loc["G, share of the gap closed"]
    assert (g["zero"], g["OPT"]) == (0.0, 1.0)
    assert g["BL1"] < 0  # uncontrolled charging costs more than doing nothing on the default day's profiles
    j = table.loc["J = F1 + F2 + F3 (DSO cost)"]
    assert table.loc["J / J_OPT", "BL1"] == j["BL1"] / j["OPT"]
    assert g["BL1"] == (j["zero"] - j["BL1"]) / (j["zero"] - j["OPT"])


def test_the_default_mhvcs_and_bl5_columns_are_the_paper_day_checkpoints(tmp_path):
    import pandas as pd

    from v2g_ros.core.config import load_config
    from v2g_ros.core.env import run_policy_day
    from v2g_ros.core.scenario import sample_scenario
    from v2g_ros.rl.checkpoint import load_policy

    config_path = _small_config_file(tmp_path, 16, [4, 4, 4, 4])
    out = tmp_path / "out"
    assert evaluate.run(_args(config=str(config_path), strategies="MHVCS,BL5", days=1, workers=1, out=str(out))) == 0
    variance = pd.read_csv(out / "table_i.csv", index_col=0).loc["one-day load variance (kW^2)"]
    config = load_config(config_path)
    scenario = sample_scenario(config, config.seed)
    checkpoints = Path(__file__).resolve().parents[1] / "checkpoints"
    for column, name in (("MHVCS", "macpo_default.pt"), ("BL5", "ppo_bl5_default.pt")):
        day = run_policy_day(scenario, load_policy(str(checkpoints / name)), config)
        assert variance[column] == pytest.approx(day.indices["load_variance_kw2"], rel=1e-9)

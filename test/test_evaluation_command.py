"""`v2g evaluate` argument handling: bad input fails with exit code 2 and a message, before any solve."""

from __future__ import annotations

import argparse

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

"""Held-out evaluation: days never used in training, per-day figures equal evaluate_day's, G per day."""

import math

import numpy as np
import pytest

from v2g_ros.core.config import load_config
from v2g_ros.core.evaluation import baseline_strategy, evaluate_day, initial_aging, policy_strategy
from v2g_ros.rl.heldout import (PAPER_DAY_LABEL, DayRow, evaluate_days, heldout_seeds, per_day_table, scenario_days,
                                summarize)


def test_seeds_refuse_training_seeds():
    np.testing.assert_array_equal(heldout_seeds(3, first_seed=5), [5, 6, 7])
    with pytest.raises(ValueError, match="day_seed_offset"):
        heldout_seeds(10, first_seed=999_995)
    with pytest.raises(ValueError, match="at least 1"):
        heldout_seeds(0)


def row(dso_cost, violations=0):
    return DayRow(dso_cost + 1.0, dso_cost, 0.0, 0.0, 0.0, 0.0, violations, 0, 100.0)  # psi f1 = 1 apart


def test_gap_closed_and_ratio_per_day():
    # zero 300, OPT 100: a strategy at 120 closes (300 - 120) / 200 = 0.9 of the gap, ratio 1.2;
    # one at 350 is worse than doing nothing, G = -0.25.
    results = {"d1": {"zero": row(300.0), "OPT": row(100.0), "X": row(120.0)},
               "d2": {"zero": row(300.0), "OPT": row(100.0), "X": row(350.0)}}
    table = per_day_table(results)
    assert table["X"]["d1"]["gap_closed"] == pytest.approx(0.9) and table["X"]["d1"]["ratio_to_opt"] == pytest.approx(1.2)
    assert table["X"]["d2"]["gap_closed"] == pytest.approx(-0.25)
    assert table["OPT"]["d1"]["gap_closed"] == 1.0 and table["zero"]["d2"]["gap_closed"] == 0.0


def test_summary_percentiles_and_the_paper_day_apart():
    gaps = {f"heldout-{i}": g for i, g in enumerate([0.2, 0.5, 0.9, 1.0, -0.1])}
    per_day = {label: {"objective": 10.0 * i, "dso_cost": 1.0, "load_variance_kw2": 2.0, "violations": 0,
                       "departures_short": 0, "gap_closed": g, "ratio_to_opt": 1.0 + i}
               for i, (label, g) in enumerate(gaps.items())}
    per_day[PAPER_DAY_LABEL] = {"objective": 7.0, "dso_cost": 7.0, "load_variance_kw2": 2.0, "violations": 0,
                                "departures_short": 0, "gap_closed": 0.98, "ratio_to_opt": 1.5}
    summary = summarize(per_day)
    assert summary["days"] == 5 and summary["gap_median"] == pytest.approx(0.5)
    assert summary["gap_p5"] == pytest.approx(np.percentile([0.2, 0.5, 0.9, 1.0, -0.1], 5))
    assert summary["gap_min"] == -0.1 and summary["days_worse_than_zero"] == 1
    assert summary["objective_mean"] == pytest.approx(20.0) and summary["ratio_to_opt_median"] == pytest.approx(3.0)
    assert summary["paper_day_gap_closed"] == 0.98 and summary["paper_day_objective"] == 7.0
    undefined = summarize({"heldout-0": {**per_day["heldout-0"], "gap_closed": math.nan}})
    assert undefined["gap_days"] == 0 and undefined["gap_undefined_days"] == 1 and "gap_median" not in undefined


def test_per_day_rows_are_evaluate_days_from_the_initial_aging_state_for_any_worker_count():
    config = load_config()
    params = config.battery_params
    idle = policy_strategy(lambda obs: np.zeros(obs.shape[0]), config)  # a = 0: mid-range of eq. (7)
    strategies = {"BL1": baseline_strategy("BL1", params), "idle": idle}
    days = scenario_days(config, heldout_seeds(2, first_seed=7))
    one = evaluate_days(days, strategies, params, workers=1)
    assert evaluate_days(days, {"BL1": strategies["BL1"]}, params, workers=2)["seed-8"]["BL1"] == one["seed-8"]["BL1"]
    for label, scenario in days:
        for name, strategy in strategies.items():
            state, soh = initial_aging(scenario.fleet.n_ev, params)
            expected, _ = evaluate_day(scenario, name, strategy(scenario), state, soh, params)
            got = one[label][name]
            assert got.objective == pytest.approx(expected.objective_total, rel=1e-12)
            assert got.dso_cost == pytest.approx(expected.dso_cost, rel=1e-12)
            assert got.violations == expected.total_violations

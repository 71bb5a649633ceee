"""Held-out evaluation: seeds never used in training, per-day figures equal evaluate_day's, the gap."""

import numpy as np
import pytest

from v2g_ros.core import battery
from v2g_ros.core.config import load_config
from v2g_ros.core.evaluation import baseline_strategy, evaluate_day, initial_aging, policy_strategy
from v2g_ros.core.scenario import sample_scenario
from v2g_ros.rl.heldout import HeldoutResult, evaluate_heldout, heldout_seeds


def test_seeds_refuse_training_seeds():
    np.testing.assert_array_equal(heldout_seeds(3, first_seed=5), [5, 6, 7])
    with pytest.raises(ValueError, match="day_seed_offset"):
        heldout_seeds(10, first_seed=999_995)
    with pytest.raises(ValueError, match="at least 1"):
        heldout_seeds(0)


def test_gap_to_reference_is_the_ratio_of_mean_costs():
    seeds = np.array([0, 1])

    def result(costs):
        zeros = np.zeros(2)
        return HeldoutResult(seeds, np.array(costs), zeros, zeros, zeros, zeros.astype(int), zeros.astype(int))

    summary = result([110.0, 130.0]).summary(result([100.0, 100.0]))
    assert summary["dso_cost_gap_to_reference_pct"] == pytest.approx(20.0)
    assert summary["default_day_dso_cost"] == 110.0
    with pytest.raises(ValueError, match="other seeds"):
        result([1.0, 1.0]).summary(HeldoutResult(np.array([2, 3]), *([np.zeros(2)] * 4), np.zeros(2, int), np.zeros(2, int)))


def test_per_day_figures_are_evaluate_days_from_the_initial_aging_state():
    config = load_config()
    params = battery.BatteryParams.from_dict(dict(config.battery), source="battery")
    idle = policy_strategy(lambda obs: np.zeros(obs.shape[0]), config)  # a = 0: mid-range of eq. (7)
    strategies = {"BL1": baseline_strategy("BL1", params), "idle": idle}
    results = evaluate_heldout(config, strategies, heldout_seeds(2, first_seed=7), params, sample_scenario)
    for seed_index, seed in enumerate((7, 8)):
        scenario = sample_scenario(config, seed=seed)
        for name, strategy in strategies.items():
            state, soh = initial_aging(scenario.fleet.n_ev, params)
            expected, _ = evaluate_day(scenario, name, strategy(scenario), state, soh, params)
            got = results[name]
            assert got.dso_cost[seed_index] == pytest.approx(expected.dso_cost, rel=1e-12)
            assert got.load_variance_kw2[seed_index] == pytest.approx(expected.load_variance_kw2, rel=1e-12)
            assert got.violations[seed_index] == expected.total_violations
    assert "default_day_dso_cost" not in results["BL1"].summary()  # seed 0 was not evaluated

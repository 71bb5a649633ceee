"""evaluation.py: indices of hand-made days against hand computation, violation counting, year loop."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent / "baselines"))
from baselines_test_scenarios import FailingOnSeed, make_scenario, random_scenario, sample_random_day  # noqa: E402

from v2g_ros.core import battery, objective  # noqa: E402
from v2g_ros.core.baselines import StrategyError  # noqa: E402
from v2g_ros.core.evaluation import (  # noqa: E402
    SOLVER_BLOCK_DAYS,
    StrategyDay,
    baseline_strategy,
    evaluate_day,
    evaluate_year,
    initial_aging,
)

PARAMS = battery.BatteryParams()


def _evaluate(scenario, power, name="test"):
    state, soh = initial_aging(scenario.fleet.n_ev, PARAMS)
    return evaluate_day(scenario, name, StrategyDay(np.asarray(power, dtype=float)), state, soh, PARAMS)


def test_indices_of_a_hand_made_day():
    # One 24 kWh EV, plugged slots 0..3 at SOC 0.5, charging 4 kW in slots 1 and 2 (eta 0.95).
    base = [10.0, 12.0, 8.0, 6.0]
    pv = [5.0, 2.0, 0.0, 0.0]
    tariff = [1.0, 0.5, 0.2, 0.2]
    scenario = make_scenario([0], [4], 0.5, 0.8, 24.0, 6.0, base, pv_kw=pv, tariff=tariff)
    power = [[0.0, 4.0, 4.0, 0.0]]
    indices, _ = _evaluate(scenario, power)
    grid = np.array([5.0, 14.0, 12.0, 6.0])
    np.testing.assert_allclose(indices.grid_load_kw, grid)
    assert indices.load_variance_kw2 == pytest.approx(np.var(grid))
    assert indices.peak_load_kw == 14.0
    assert indices.charging_cost == pytest.approx(0.5 * 4 + 0.2 * 4)
    assert indices.load_fluctuation_cost == pytest.approx(0.01 * np.var(grid))
    # PV absorbed: min(5, 10) + min(2, 16) = 7 kWh, no reverse flow.
    assert indices.renewable_absorbed_kwh == pytest.approx(7.0)
    assert indices.reverse_flow_kwh == 0.0
    assert indices.departure_soc[0] == pytest.approx(0.5 + 2 * 4 * 0.95 / 24)
    # F3 is the day's SOH loss priced by objective.degradation_cost; the EV cost adds F2.
    _, soh_before = initial_aging(1, PARAMS)
    expected_f3 = float(objective.degradation_cost(soh_before, indices.soh_after_pct, 24.0, scenario.costs))
    assert indices.degradation_cost == pytest.approx(expected_f3)
    assert indices.degradation_cost > 0
    assert indices.ev_cost == pytest.approx(indices.charging_cost + expected_f3)
    assert indices.dso_cost == pytest.approx(indices.ev_cost + indices.load_fluctuation_cost)
    assert indices.total_violations == 0


def test_reverse_flow_and_renewable_absorbed_with_surplus():
    # 30 kW of wind against a 10 kW base load in slot 0: 10 kWh absorbed locally, 20 kWh flow back.
    scenario = make_scenario([1], [3], 0.5, 0.5, 24.0, 6.0, [10.0, 10.0, 10.0], wind_kw=[30.0, 0.0, 0.0],
                             tie_line_min_kw=-100.0)
    indices, _ = _evaluate(scenario, [[0.0, 0.0, 0.0]])
    assert indices.renewable_absorbed_kwh == pytest.approx(10.0)
    assert indices.reverse_flow_kwh == pytest.approx(20.0)


def test_every_violation_kind_is_counted():
    # EV 100 (slots 0..2, 10 kWh at SOC 0.5, 6 kW charger): 6 kW in slot 0 overfills (5 + 5.7 kWh >
    # 9 kWh) and exceeds the SOC-based SOP (about 4 kWh of headroom); -9 kW in slot 1 breaks the 6 kW
    # charger and leaves 10.7 - 9 / 0.95 = 1.23 kWh < 2 kWh at boundaries 2 and 3 (departure, short
    # of 8 kWh); 1 kW in slot 3 is drawn while unplugged. 20 + 6 kW > the 24 kW limit in slot 0.
    scenario = make_scenario([0], [3], 0.5, 0.8, 10.0, 6.0, [20.0, 20.0, 20.0, 20.0], transformer_kva=24.0 / 0.8)
    indices, _ = _evaluate(scenario, [[6.0, -9.0, 0.0, 1.0]])
    v = indices.violations
    assert v["soc_above_max"] == 1
    assert v["soc_below_min"] == 2
    assert v["power_over_limit"] == 2
    assert v["power_unplugged"] == 1
    assert v["transformer"] == 1
    assert v["departure_short"] == 1


def test_year_loop_carries_the_cycle_history():
    def sample(config, seed):
        return random_scenario(seed)

    strategies = {"BL3": baseline_strategy("BL3", PARAMS), "BL1": baseline_strategy("BL1", PARAMS)}
    year = evaluate_year(None, strategies, 3, 20, PARAMS, sample)
    for name in strategies:
        curve = year.soh_mean_pct[name]
        assert curve.shape == (4,)
        assert curve[0] == pytest.approx(97.4596, abs=1e-4)
        assert np.all(np.diff(curve) < 0)
    # Chaining evaluate_day by hand over the same days gives the same final SOH.
    state, soh = initial_aging(12, PARAMS)
    for day in range(3):
        scenario = sample(None, 20 + day)
        indices, state = evaluate_day(scenario, "BL1", strategies["BL1"](scenario), state, soh, PARAMS)
        soh = indices.soh_after_pct
    np.testing.assert_allclose(year.soh_final_pct["BL1"], soh)
    assert year.days["BL1"].seed == 20


def test_year_loop_gives_the_same_numbers_with_a_process_pool():
    # Two blocks of days (the pool's unit of work), planned here and by two worker processes.
    n_days = SOLVER_BLOCK_DAYS + 2
    strategies = {"BL2": baseline_strategy("BL2", PARAMS), "OPT": baseline_strategy("OPT", PARAMS)}
    serial = evaluate_year(None, strategies, n_days, 40, PARAMS, sample_random_day, workers=1)
    pooled = evaluate_year(None, strategies, n_days, 40, PARAMS, sample_random_day, workers=2)
    for name in strategies:
        np.testing.assert_array_equal(pooled.soh_mean_pct[name], serial.soh_mean_pct[name])
        np.testing.assert_array_equal(pooled.soh_final_pct[name], serial.soh_final_pct[name])
        np.testing.assert_array_equal(pooled.days[name].power_kw, serial.days[name].power_kw)
        assert pooled.days[name].dso_cost == serial.days[name].dso_cost


def test_a_strategy_failing_in_a_worker_surfaces_as_strategy_error():
    strategies = {"failing": FailingOnSeed(seed=40 + SOLVER_BLOCK_DAYS + 1)}
    with pytest.raises(StrategyError, match=r"'failing', day seed 49: solver returned status 'infeasible'") as caught:
        evaluate_year(None, strategies, SOLVER_BLOCK_DAYS + 2, 40, PARAMS, sample_random_day, workers=2)
    assert (caught.value.strategy, caught.value.seed) == ("failing", 49)


def test_bad_worker_count_is_rejected():
    with pytest.raises(ValueError, match="workers = 0"):
        evaluate_year(None, {}, 1, 0, PARAMS, sample_random_day, workers=0)


@pytest.mark.parametrize("action", [-1.0, 0.0, 0.7])
def test_online_strategy_through_the_env_meets_every_constraint(action):
    """Cross-check of two implementations: the env's safety layer and allocator (CORE SIM, POS) must
    produce schedules that this module's physics and constraint checks accept, whatever the action."""
    from v2g_ros.core.config import load_config
    from v2g_ros.core.evaluation import policy_strategy
    from v2g_ros.core.scenario import sample_scenario

    config = load_config()
    scenario = sample_scenario(config, seed=3)
    strategy = policy_strategy(lambda obs: np.full(obs.shape[0], action), config)
    indices, _ = _evaluate(scenario, strategy(scenario).power_kw, "constant policy")
    assert indices.violations == {kind: 0 for kind in indices.violations}
    assert indices.departure_soc.min() >= scenario.fleet.soc_departure_target.min() - 1e-6


def test_gap_closed_worked_values():
    from v2g_ros.core.evaluation import gap_closed

    # zero costs 300, OPT 160: a strategy at 264 closes 36 of the 140 achievable
    assert gap_closed(300.0, 264.0, 160.0) == pytest.approx(36.0 / 140.0)
    assert gap_closed(300.0, 160.0, 160.0) == 1.0
    assert gap_closed(300.0, 300.0, 160.0) == 0.0
    assert gap_closed(300.0, 370.0, 160.0) == pytest.approx(-0.5)
    assert gap_closed(-50.0, -120.0, -190.0) == pytest.approx(0.5)  # negative costs (V2G revenue) alike
    # no gap (zero already optimal to 1e-6 of the cost) or an optimum no better than zero: undefined
    assert np.isnan(gap_closed(300.0, 250.0, 300.0 - 1e-5))
    assert np.isnan(gap_closed(300.0, 250.0, 310.0))

"""MPC: the expected-arrival statistics, bounds after the safety layer, J between OPT and zero, and
with nothing left to arrive its first-slot plan equal to OPT's."""

from __future__ import annotations

import dataclasses
import pickle

import numpy as np
import pytest
from baselines_test_scenarios import make_scenario

from v2g_ros.core import evaluation, strategies
from v2g_ros.core.baselines import solve_strategy
from v2g_ros.core.baselines.mpc import MpcPlanner, MpcStrategy, expected_arrivals, fleet_statistics
from v2g_ros.core.config import load_config
from v2g_ros.core.scenario import TimeAxis, sample_scenario

PHI_MINUS_1 = 0.15865525393145707  # standard normal CDF at -1
PHI_MINUS_3 = 0.0013498980316301035
PHI_2 = 0.9772498680518208


def small_config(n_ev: int, eva_sizes: tuple[int, ...]):
    config = load_config()
    return dataclasses.replace(config, fleet=dataclasses.replace(config.fleet, n_ev=n_ev, eva_sizes=eva_sizes))


def test_statistics_of_the_default_fleet_on_the_paper_day():
    stats = fleet_statistics(load_config().fleet, TimeAxis())
    # arrival ~ N(18, 1) clipped to [15, 21], rounded up to slots from 15:00: slot 0 holds the atom at 15:00
    assert stats.arrival_slot_pmf[0] == pytest.approx(PHI_MINUS_3)
    assert stats.arrival_slot_pmf[:4].sum() == pytest.approx(0.5)  # arrived by 18:00
    assert stats.arrival_slot_pmf[6] == pytest.approx(1.0 - PHI_2)  # (20:00, 21:00] and the atom at 21:00
    assert stats.arrival_slot_pmf[7:].sum() == 0.0
    # departure ~ N(8, 1) clipped to [6, 10] next morning, rounded down: slot 15 = 06:00
    assert stats.departure_slot_cdf[14] == 0.0
    assert stats.departure_slot_cdf[15] == pytest.approx(PHI_MINUS_1)  # left before 07:00
    assert stats.departure_slot_cdf[18] == pytest.approx(PHI_2)  # left before 10:00
    assert stats.departure_slot_cdf[19] == 1.0  # the atom at 10:00 leaves at slot 19
    assert stats.soc_arrival_mean == pytest.approx(0.5)  # symmetric clipping
    assert stats.soc_target_mean == pytest.approx(0.8)


def test_statistics_without_spread_are_point_masses():
    from v2g_ros.core.config import ClippedNormal

    fleet = load_config().fleet
    fleet = dataclasses.replace(fleet, arrival_hour=ClippedNormal(18.0, 0.0, 15.0, 21.0),
                                departure_hour=ClippedNormal(8.0, 0.0, 6.0, 10.0))
    stats = fleet_statistics(fleet, TimeAxis())
    assert stats.arrival_slot_pmf[3] == 1.0 and stats.arrival_slot_pmf.sum() == 1.0  # 18:00 is slot 3
    assert (stats.departure_slot_cdf[16], stats.departure_slot_cdf[17]) == (0.0, 1.0)  # 08:00 is slot 17


def test_expected_arrivals_are_the_ones_still_to_come():
    stats = fleet_statistics(load_config().fleet, TimeAxis())
    arrived = np.array([70.0, 127.0, 0.0, 130.0])  # EVA 3 saw more EVs than enrolled: none expected
    count = expected_arrivals(stats, arrived, k=3)
    assert count.shape == (4, 20)
    assert count[:, :4].sum() == 0.0  # nothing expected at or before the slot being decided
    np.testing.assert_allclose(count.sum(axis=1), [58.0, 0.0, 127.0, 0.0])
    # P(arrival slot 4 | later than 3) = P(18 < hour <= 19) / P(hour > 18)
    assert count[0, 4] == pytest.approx(58.0 * (0.5 - PHI_MINUS_1) / 0.5)


@pytest.fixture(scope="module")
def small_day():
    config = small_config(40, (10, 10, 10, 10))
    return config, sample_scenario(config, 0)


@pytest.fixture(scope="module")
def small_day_results(small_day):
    config, scenario = small_day
    results = {}
    for name in ("zero", "OPT", "MPC"):
        day = strategies.strategy_by_name(name, config, config.battery_params)(scenario)
        state, soh = evaluation.initial_aging(scenario.fleet.n_ev, config.battery_params)
        results[name] = evaluation.evaluate_day(scenario, name, day, state, soh, config.battery_params)[0]
    return results


def test_mpc_keeps_every_bound_and_meets_every_target(small_day, small_day_results):
    config, scenario = small_day
    mpc = small_day_results["MPC"]
    assert mpc.violations == dict.fromkeys(evaluation.VIOLATION_KINDS, 0)
    np.testing.assert_array_less(scenario.fleet.soc_departure_target - 1e-6, mpc.departure_soc)
    assert mpc.peak_load_kw <= config.grid.transformer_limit_kw + 1e-6


def test_mpc_cost_lies_between_the_optimum_and_doing_nothing(small_day_results):
    j = {name: day.dso_cost for name, day in small_day_results.items()}
    # measured on this day: zero 2703.2, OPT 1750.7, MPC 1775.6 (G = 0.974)
    assert j["OPT"] < j["MPC"] < j["zero"]
    g = evaluation.gap_closed(j["zero"], j["MPC"], j["OPT"])
    assert 0.9 < g < 1.0


def test_with_every_ev_plugged_from_the_start_the_first_slot_plan_is_the_optimum():
    rng = np.random.default_rng(5)
    n_ev, n_slots = 8, 10
    hours = np.arange(n_slots)
    base = 40.0 + 20.0 * np.exp(-0.5 * ((hours - 6.0) / 1.5) ** 2)  # a valley first, the peak later
    scenario = make_scenario(np.zeros(n_ev), rng.integers(6, n_slots + 1, n_ev), rng.uniform(0.3, 0.6, n_ev), 0.8, 24.0,
                             6.0, base, tariff=np.where(hours < 4, 0.3, 1.0), transformer_kva=(base.max() + 36.0) / 0.8)
    config = small_config(n_ev, (n_ev // 2, n_ev // 2))  # make_scenario puts EV n in EVA n % 2: all enrolled EVs are here
    optimum = solve_strategy("OPT", scenario, config.battery_params)
    assert optimum.sop_iterations == 1
    planner = MpcPlanner(scenario, config.fleet, config.battery_params, optimum.degradation_price_per_kwh)
    energy = scenario.fleet.soc_arrival * scenario.fleet.capacity_kwh
    proposal = planner.propose_kw(0, np.ones(n_ev, dtype=bool), energy, np.zeros(0))
    planned_fleet_kw = planner.last_plan_kw.sum(axis=0)  # the plugged EVs' rows (and empty padding rows)
    assert planner.last_block_rows == 0  # no arrival blocks: nobody is left to come
    np.testing.assert_allclose(planned_fleet_kw, optimum.power_kw.sum(axis=0), atol=1e-3)
    assert proposal.sum() == pytest.approx(optimum.power_kw[:, 0].sum(), abs=1e-3)
    assert optimum.power_kw[:, 0].sum() > 10.0  # the first slot charges into the valley


def test_strategies_survive_the_trip_to_a_worker_process(small_day):
    config, _ = small_day
    for name in ("zero", "MPC"):
        strategy = strategies.strategy_by_name(name, config, config.battery_params)
        assert pickle.loads(pickle.dumps(strategy)) == strategy
    assert isinstance(strategies.strategy_by_name("MPC", config, config.battery_params), MpcStrategy)


def test_the_compiled_problems_kept_are_bounded_and_the_newest_stay(monkeypatch):
    from v2g_ros.core.baselines import optimisation
    from v2g_ros.core.baselines.mpc import MPC_SPEC

    monkeypatch.setattr(optimisation, "_PROBLEM_CACHE", optimisation.OrderedDict())
    monkeypatch.setattr(optimisation, "MAX_CACHED_PROBLEMS", 2)
    scenario = sample_scenario(small_config(8, (2, 2, 2, 2)), 0)

    def compile_for(headroom):  # one problem per SOP headroom fraction, as MPC compiles per day
        return optimisation.compiled_problem(MPC_SPEC, scenario, (np.full(2, headroom), np.full(2, headroom)),
                                             n_fixed_slots=15)

    first, second = compile_for(0.9), compile_for(0.8)
    assert compile_for(0.9) is first  # a hit makes the first the most recently used
    compile_for(0.7)  # the third drops the least recently used: the second
    assert len(optimisation._PROBLEM_CACHE) == 2
    assert compile_for(0.9) is first and compile_for(0.8) is not second

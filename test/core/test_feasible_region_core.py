"""EVA aggregate feasible region (eq. 5) and the trajectory checker (eqs. 5-7)."""

import numpy as np
import pytest

from v2g_ros.core.feasible_region import check_eva_trajectory, eva_feasible_region
from v2g_ros.core.scenario import Fleet
from v2g_ros.core.time_axis import TimeAxis


def two_ev_fleet():
    # EV 0: slots 0-2, 10 kWh of 20, target 14, 4 kW; EV 1: slots 1-3, 12 of 20, target 12, 4 kW. eta = 1.
    ones = np.ones(2)
    return Fleet(ev_id=np.arange(2), eva_index=np.zeros(2, dtype=np.int64), arrival_slot=np.array([0, 1]),
                 departure_slot=np.array([3, 4]), soc_arrival=np.array([0.5, 0.6]), soc_departure_target=np.array([0.7, 0.6]),
                 capacity_kwh=ones * 20, p_charge_max_kw=ones * 4, p_discharge_max_kw=ones * 4, soc_min=ones * 0.2,
                 soc_max=ones * 0.9)


def test_hand_computed_bounds():
    region = eva_feasible_region(two_ev_fleet(), TimeAxis(n_slots=4), 1, 1.0, 1.0)
    # k1 = 1, k2 = 0: EV 0 may change by [-4, 4] in slot 0 (envelope at 1: [max(4, 14 - 8, 10 - 4), 14] = [6, 14]
    # minus e at 0 = 10 -> [-4, 4]); EV 1 is not plugged yet (0). Sum: [-4, 4].
    assert region.delta_low_kwh[0, 1, 0] == pytest.approx(-4.0) and region.delta_high_kwh[0, 1, 0] == pytest.approx(4.0)
    # k1 = 3, k2 = 0 (EV 0's whole session): EV 0 from 10 to [14, 18] -> [4, 8]; EV 1 from 12 at boundary 1
    # to boundary 3: envelope at 3 = [max(4, 12 - 4, 12 - 8), min(18, 12 + 8)] = [8, 18]; power window slots 1, 2:
    # [-8, 8]; low = max(8 - 12, -8) = -4, high = min(18 - 12, 8) = 6. Sum: [0, 14].
    assert region.delta_low_kwh[0, 3, 0] == pytest.approx(0.0) and region.delta_high_kwh[0, 3, 0] == pytest.approx(14.0)
    np.testing.assert_allclose(region.power_high_kw[0], [4, 8, 8, 4])


def test_checker_flags_eq5_eq6_and_eq7():
    region = eva_feasible_region(two_ev_fleet(), TimeAxis(n_slots=4), 1, 1.0, 1.0)
    good = np.array([[4.0, 0.0, 0.0, 0.0]])
    assert check_eva_trajectory(good, region, 1.0) == []
    # Discharging 4 kWh in slot 0 and nothing after leaves E^3 - E^0 = -4 below eq. 5's low bound 0.
    drained = check_eva_trajectory(np.array([[-4.0, 0.0, 0.0, 0.0]]), region, 1.0)
    assert [(v.constraint, v.k1, v.k2) for v in drained if v.k2 == 0 and v.k1 == 3] == [("eq5", 3, 0)]
    too_much = np.array([[5.0, 0.0, 0.0, 0.0]])
    kinds = {v.constraint for v in check_eva_trajectory(too_much, region, 1.0, grid_load_kw=np.array([10, 0, 0, 0.0]),
                                                         grid_max_kw=8.0)}
    assert kinds == {"eq5", "eq7", "eq6"}


def test_per_ev_feasible_trajectories_satisfy_eq5():
    from v2g_ros.core.config import load_config
    from v2g_ros.core.env import V2GVecEnv
    from v2g_ros.core.scenario import sample_scenario
    from test_env_core import flat_profiles

    config = load_config()
    scenario = sample_scenario(config, 4, profiles=flat_profiles(config.time))
    env = V2GVecEnv(config, scenarios=[scenario])
    env.reset()
    rng = np.random.default_rng(0)
    for _ in range(env.n_slots):
        env.step(rng.uniform(-1, 1, (1, 4)))
    region = eva_feasible_region(scenario.fleet, scenario.time, 4, scenario.eta_charge, scenario.eta_discharge)
    assert check_eva_trajectory(env.eva_battery_power_kw[0], region, 1.0, tolerance=1e-6) == []

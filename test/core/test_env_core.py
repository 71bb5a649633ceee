"""V2GVecEnv: shapes, determinism, time limit, zero post-safety violations, every EV leaves >= target."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from v2g_ros.core.config import load_config
from v2g_ros.core.env import OBS_DIM, EnvError, V2GVecEnv, run_policy_day
from v2g_ros.core.envelopes import unreachable_targets
from v2g_ros.core.scenario import Fleet, Scenario, sample_scenario
from v2g_ros.core.time_axis import Profiles


def flat_profiles(time, level_kw=2000.0):
    k = np.arange(time.n_slots)
    base = level_kw + 400.0 * np.sin(k / time.n_slots * 2 * np.pi)
    return Profiles(base_load_kw=base, pv_kw=np.where((k > 0) & (k < 4), 150.0, 0.0), wind_kw=np.full(time.n_slots, 80.0),
                    tariff_per_kwh=np.where(k < 7, 1.0, 0.3), history_grid_load_kw=np.full(24, level_kw))


@pytest.fixture(scope="module")
def config():
    return load_config()


def days(config, seeds):
    return [sample_scenario(config, s, profiles=flat_profiles(config.time)) for s in seeds]


def run_random_day(config, seeds, action_seed, low=-1.0, high=1.0):
    env = V2GVecEnv(config, scenarios=days(config, seeds))
    obs = env.reset()
    rng = np.random.default_rng(action_seed)
    outputs = []
    for _ in range(env.n_slots):
        out = env.step(rng.uniform(low, high, (env.n_days, env.n_agents)))
        outputs.append(out)
    return env, obs, outputs


def test_shapes_and_time_limit(config):
    env, obs, outputs = run_random_day(config, [1, 2, 3], 0)
    assert obs.shape == (3, 4, OBS_DIM) and obs.dtype == np.float32
    assert env.global_state().shape == (3, env.global_state_dim)
    for k, (o, reward, cost, done, info) in enumerate(outputs):
        assert o.shape == (3, 4, OBS_DIM) and reward.shape == (3,) and cost.shape == (3, 4)
        assert set(np.unique(cost)) <= {0.0, 1.0}
        assert done.tolist() == [k == env.n_slots - 1] * 3
        assert info["applied_power_kw"].shape == (3, 4) and info["raw_violation"].dtype == bool
    last = outputs[-1][4]
    for key in ("F1", "F2", "F3", "load_variance_kw2", "paper_reward"):
        assert last[key].shape == (3,) and np.all(np.isfinite(last[key]))
    with pytest.raises(EnvError, match="after the day ended"):
        env.step(np.zeros((3, 4)))


def test_rewards_sum_to_minus_objective_over_scale(config):
    env, _, outputs = run_random_day(config, [4, 5], 1)
    total_reward = sum(out[1] for out in outputs)
    info = outputs[-1][4]
    np.testing.assert_allclose(total_reward, -(info["F1"] + info["F2"] + info["F3"]) / config.reward.scale, rtol=1e-9)


def test_random_and_wild_actions_keep_every_ev_feasible(config):
    for low, high in [(-1.0, 1.0), (-5.0, 5.0)]:
        env, _, outputs = run_random_day(config, [6, 7], 2, low, high)
        soc = env.energy_trajectory / env.capacity_kwh[:, :, None]
        boundary = np.arange(env.n_slots + 1)[None, None, :]
        present = (boundary >= env.arrival_slot[:, :, None]) & (boundary <= env.departure_slot[:, :, None])
        assert np.all(soc[present] >= 0.2 - 1e-9) and np.all(soc[present] <= 0.9 + 1e-9)
        assert outputs[-1][4]["departure_short_count"].tolist() == [0, 0]
        limit = config.grid.transformer_limit_kw
        for out in outputs:
            info = out[4]
            ok = ~info["grid_infeasible"]
            assert np.all(info["grid_load_kw"][ok] <= limit + 1e-6) and np.all(info["grid_load_kw"][ok] >= -1e-6)
            np.testing.assert_allclose(info["tracking_error_kw"], 0.0, atol=1e-6)
        unplugged = ~((np.arange(env.n_slots)[None, None] >= env.arrival_slot[:, :, None])
                      & (np.arange(env.n_slots)[None, None] < env.departure_slot[:, :, None]))
        assert np.all(env.ev_power_kw[unplugged] == 0.0)


def test_nan_actions_are_costed_and_never_propagate(config):
    env = V2GVecEnv(config, scenarios=days(config, [8]))
    env.reset()
    obs, reward, cost, done, info = env.step(np.full((1, 4), np.nan))
    assert np.all(cost == 1.0) and np.all(np.isfinite(obs)) and np.all(np.isfinite(reward))
    assert np.all(np.isfinite(info["applied_power_kw"]))


def test_same_seed_same_days_and_reset_seed(config, monkeypatch):
    import v2g_ros.core.scenario as scenario_module

    monkeypatch.setattr(scenario_module, "scenario_profiles", lambda cfg: flat_profiles(cfg.time))
    first = V2GVecEnv(config, n_days=2, seed=11)
    second = V2GVecEnv(config, n_days=2, seed=11)
    obs_a, obs_b = first.reset(), second.reset()
    np.testing.assert_array_equal(obs_a, obs_b)
    np.testing.assert_array_equal(first.arrival_slot, second.arrival_slot)
    assert not np.array_equal(first.arrival_slot[0], first.arrival_slot[1])
    actions = np.random.default_rng(0).uniform(-1, 1, (2, 4))
    np.testing.assert_array_equal(first.step(actions)[1], second.step(actions)[1])
    first.reset(seed=5)
    again = first.arrival_slot.copy()
    first.reset(seed=5)
    np.testing.assert_array_equal(first.arrival_slot, again)


def test_observation_contents_at_start(config):
    env = V2GVecEnv(config, scenarios=days(config, [9]))
    obs = env.reset()[0]
    profiles = env.scenarios[0].profiles
    np.testing.assert_allclose(obs[0, :23], profiles.history_grid_load_kw[1:])
    assert obs[0, 23] == pytest.approx(profiles.net_exogenous_kw()[0])
    assert obs[0, 26] == pytest.approx(profiles.tariff_per_kwh[0]) and obs[0, 27] == 0.0
    fleet = env.scenarios[0].fleet
    plugged0 = (fleet.arrival_slot == 0) & (fleet.eva_index == 0)
    assert obs[0, 24] == pytest.approx((fleet.soc_arrival * fleet.capacity_kwh)[plugged0].sum(), rel=1e-6)
    assert obs[0, 25] == pytest.approx(np.var(obs[0, :24]), rel=1e-5)


def test_run_policy_day_returns_the_schedule(config):
    scenario = days(config, [10])[0]
    result = run_policy_day(scenario, lambda obs: np.zeros(obs.shape[0]), config)
    assert result.ev_power_kw.shape == (scenario.fleet.n_ev, 20) and result.eva_power_kw.shape == (4, 20)
    np.testing.assert_allclose(result.ev_power_kw.sum(axis=0), result.eva_power_kw.sum(axis=0), atol=1e-6)
    assert result.indices["departure_short_count"] == 0
    assert np.isfinite(result.indices["F3"]) and result.indices["F3"] >= 0


def test_sampled_days_with_the_default_profiles(config):
    env = V2GVecEnv(config, n_days=2, seed=0)
    env.reset()
    infeasible = []
    for _ in range(env.n_slots):
        *_, info = env.step(np.ones((2, 4)))  # everyone charges flat out: the safety layer must hold 3200 kW
        infeasible.append(info["grid_infeasible"])
    load = env.load_history[:, 24:]
    assert not np.any(infeasible)
    assert np.all(load <= config.grid.transformer_limit_kw + 1e-6)
    assert info["departure_short_count"].tolist() == [0, 0]
    assert np.all(info["F3"] > 0)


def test_env_indices_match_the_shared_evaluation(config):
    from v2g_ros.core import evaluation

    scenario = days(config, [12])[0]
    rng = np.random.default_rng(4)
    result = run_policy_day(scenario, lambda obs: rng.uniform(-1, 1, obs.shape[0]), config)
    state, soh_before = evaluation.initial_aging(scenario.fleet.n_ev, config.battery_params)
    day = evaluation.StrategyDay(result.ev_power_kw, [], result.indices["tracking_error_kw"])
    indices, _ = evaluation.evaluate_day(scenario, "env", day, state, soh_before, config.battery_params)
    assert indices.total_violations == 0
    assert indices.load_variance_kw2 == pytest.approx(result.indices["load_variance_kw2"], rel=1e-9)
    assert indices.charging_cost == pytest.approx(result.indices["F2"], rel=1e-9)
    assert indices.degradation_cost == pytest.approx(result.indices["F3"], rel=1e-9)
    np.testing.assert_allclose(indices.energy_kwh, result.energy_kwh, atol=1e-9)


def test_draining_the_fleet_all_night_cannot_overload_the_morning(config):
    """The grid-aware lower envelope keeps enough energy that the 06:00-08:00 catch-up fits 3200 kW."""
    env = V2GVecEnv(config, n_days=4, seed=21)
    env.reset()
    for _ in range(env.n_slots):
        *_, info = env.step(-np.ones((4, 4)))
        assert not info["grid_infeasible"].any()
        assert np.all(info["grid_load_kw"] <= config.grid.transformer_limit_kw + 1e-6)
    assert info["departure_short_count"].tolist() == [0, 0, 0, 0]
    assert np.all(info["F2"] < 0)  # V2G discharging still earns


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.integers(0, 2**32 - 1), st.sampled_from(["uniform", "drain", "wild"]))
def test_random_fleets_under_any_actions_stay_feasible(config, seed, kind):
    rng = np.random.default_rng(seed)
    n, time = int(rng.integers(4, 60)), config.time
    arrival = rng.integers(0, 10, n)
    departure = np.minimum(arrival + rng.integers(1, 20, n), time.n_slots)
    full = np.ones(n)
    fleet = Fleet(ev_id=np.arange(n), eva_index=rng.integers(0, 4, n), arrival_slot=arrival, departure_slot=departure,
                  soc_arrival=rng.uniform(0.2, 0.8, n), soc_departure_target=rng.uniform(0.4, 0.9, n),
                  capacity_kwh=rng.uniform(20, 80, n), p_charge_max_kw=rng.uniform(3, 11, n),
                  p_discharge_max_kw=rng.uniform(0, 11, n), soc_min=full * 0.2, soc_max=full * 0.9)
    profiles = flat_profiles(time, level_kw=float(rng.uniform(500, 3000)))
    scenario = Scenario(time, fleet, profiles, config.grid, config.costs, 4, config.eta_charge, config.eta_discharge, seed)
    env = V2GVecEnv(config, scenarios=[scenario])
    env.reset()
    for _ in range(time.n_slots):
        actions = {"uniform": rng.uniform(-1, 1, (1, 4)), "drain": -np.ones((1, 4)),
                   "wild": rng.choice([np.nan, -50.0, 50.0], (1, 4))}[kind]
        *_, info = env.step(actions)
        assert np.all(np.isfinite(info["applied_power_kw"]))
    soc = env.energy_trajectory[0] / fleet.capacity_kwh[:, None]
    boundary = np.arange(time.n_slots + 1)[None, :]
    present = (boundary >= arrival[:, None]) & (boundary <= departure[:, None])
    assert np.all(soc[present] >= 0.2 - 1e-9) and np.all(soc[present] <= 0.9 + 1e-9)
    reachable = ~np.isin(fleet.ev_id, [u.ev_id for u in unreachable_targets(fleet, time, config.eta_charge)])
    leave = env.energy_trajectory[0, np.arange(n), departure]
    target = fleet.soc_departure_target * fleet.capacity_kwh
    assert np.all(leave[reachable] >= target[reachable] - 1e-6)


def test_feasible_action_range_maps_onto_the_safety_interval(config):
    env = V2GVecEnv(config, scenarios=days(config, [3, 4]), action_range="feasible")
    env.reset()
    for _ in range(6):  # into the evening, EVs plugged in
        env.step(np.zeros((2, env.n_agents)))
    np.testing.assert_allclose(env.action_to_power_kw(np.full((2, env.n_agents), -1.0)), env.eva_low_kw)
    np.testing.assert_allclose(env.action_to_power_kw(np.ones((2, env.n_agents))), env.eva_high_kw)
    midpoint = env.action_to_power_kw(np.zeros((2, env.n_agents)))
    np.testing.assert_allclose(midpoint, 0.5 * (env.eva_low_kw + env.eva_high_kw))
    _, _, cost, _, info = env.step(np.full((2, env.n_agents), -1.0))
    assert not info["outside_eva_interval"].any()  # only eq. (6) could still cut
    with pytest.raises(EnvError, match="action_range = 'box'"):
        V2GVecEnv(config, action_range="box")


@pytest.mark.parametrize("reference", ["flat_load", "deadline_flat"])
def test_a_reference_makes_an_action_a_correction_to_the_rule(config, reference):
    from v2g_ros.core.observation import deadline_flat_power, flat_load_power

    env = V2GVecEnv(config, scenarios=days(config, [3, 4]), observation_kind="scale_free", action_range="feasible",
                    action_reference=reference)
    obs = env.reset()
    for _ in range(6):  # into the evening, EVs plugged in
        obs, *_ = env.step(np.zeros((2, env.n_agents)))
    # action 0 asks for the rule's power, within the feasible interval (the observation is float32)
    rule = (flat_load_power(obs) if reference == "flat_load" else
            deadline_flat_power(obs, env._deadline_inputs()))
    rule_kw = np.clip(rule * config.grid.transformer_limit_kw, env.eva_low_kw, env.eva_high_kw)
    np.testing.assert_allclose(env.action_to_power_kw(np.zeros((2, env.n_agents))), rule_kw, rtol=1e-5, atol=1e-3)
    # a correction moves it along the interval; beyond the ends it saturates
    np.testing.assert_allclose(env.action_to_power_kw(np.full((2, env.n_agents), 2.0)), env.eva_high_kw)
    np.testing.assert_allclose(env.action_to_power_kw(np.full((2, env.n_agents), -2.0)), env.eva_low_kw)
    with pytest.raises(EnvError, match=f"action_reference = '{reference}' reads the scale-free observation"):
        V2GVecEnv(config, action_reference=reference)


def test_zero_day_reward_scale_makes_doing_nothing_return_minus_one(config):
    env = V2GVecEnv(config, scenarios=days(config, [3, 4]), reward_scale="zero_day")
    env.reset()
    total = np.zeros(2)
    for _ in range(env.n_slots):
        _, reward, _, _, info = env.step_power_kw(np.zeros((2, env.n_agents)))
        total += reward
    np.testing.assert_allclose(total, -1.0, rtol=1e-12)
    np.testing.assert_allclose(env.reward_scale, np.abs(info["objective_total"]), rtol=1e-12)

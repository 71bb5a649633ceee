"""The agent side of training over topics without ROS: GraphRollout's global state, reward and cost
from ledger-shaped inputs equal core env.py's for a day with random actions, and ExplorationPolicy
draws exactly the actions and log-probs of `v2g train`'s MACPO.act with its generator."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from v2g_ros.training.rollout import ExplorationPolicy, GraphRollout
from v2g_ros.core.config import load_config
from v2g_ros.core.days import build_day
from v2g_ros.core.env import V2GVecEnv
from v2g_ros.rl.config import TrainConfig
from v2g_ros.rl.macpo import MACPO
from v2g_ros.rl.normalizer import RunningNormalizer

SEED = 5


def ledger_of(env: V2GVecEnv, eva_id: int, k: int) -> dict[str, np.ndarray]:
    """EVA eva_id's ledger of slot k as the allocator publishes it (the EvState columns the rollout reads)."""
    index = np.flatnonzero(env.eva_index == eva_id)
    in_day = k < env.n_slots
    zeros = np.zeros(index.size)
    return {
        "ev_id": env.scenarios[0].fleet.ev_id[index],
        "energy_kwh": env.energy_kwh[0, index].copy(),
        "e_min_kwh": env.e_min[0, index, k + 1] if in_day else zeros,
        "e_max_kwh": env.e_max[0, index, k + 1] if in_day else zeros,
        "p_charge_max_kw": env.p_charge_kw[0, index].copy() if in_day else zeros,
        "p_discharge_max_kw": env.p_discharge_kw[0, index].copy() if in_day else zeros,
        "plugged_in": env.plugged[0, index].copy() if in_day else zeros.astype(bool),
        "available": np.ones(index.size, dtype=bool),
    }


def test_bag_rollout_global_state_reward_and_cost_equal_the_environment():
    config = load_config()
    day = build_day(config, SEED)
    env = V2GVecEnv(config, scenarios=[day.scenario])
    env.reset()
    rollout = GraphRollout(day, config.reward.scale)
    rng = np.random.default_rng(0)
    expected_states, expected_rewards, expected_costs = [], [], []
    for k in range(env.n_slots):
        expected_states.append(env.global_state()[0])
        for g in range(env.n_agents):
            rollout.add_ledger(g, k, ledger_of(env, g, k))
        rollout.add_window(k, env._load_window()[0])
        actions = rng.uniform(-1.3, 1.3, size=(1, env.n_agents))  # some outside [-1, 1]: projected, cost 1
        for g, power in enumerate(env.action_to_power_kw(actions)[0]):
            rollout.add_proposal(g, k, power)
        _, reward, cost, _, info = env.step(actions)
        expected_rewards.append(reward[0])
        expected_costs.append(cost[0])
    expected_states.append(env.global_state()[0])
    for g in range(env.n_agents):
        rollout.add_ledger(g, env.n_slots, ledger_of(env, g, env.n_slots))
    rollout.add_window(env.n_slots, env._load_window()[0])
    assert rollout.reward(env.n_slots - 1) is None  # the last reward needs the day's F3 (DsoIndices)
    rollout.add_day_indices(float(info["F3"][0]))

    states = np.array([rollout.global_state(k) for k in range(env.n_slots + 1)])
    np.testing.assert_allclose(states, np.array(expected_states), rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose([rollout.reward(k) for k in range(env.n_slots)], expected_rewards, rtol=1e-9,
                               atol=1e-12)
    costs = np.array([[rollout.cost(k, g) for g in range(env.n_agents)] for k in range(env.n_slots)])
    np.testing.assert_array_equal(costs, np.array(expected_costs))
    assert costs.sum() > 0  # the case is not trivial: some proposals were violations


@pytest.mark.parametrize("n_graphs, graph_index", [(1, 0), (3, 2)])
def test_bag_rollout_exploration_draws_the_in_process_actions(n_graphs, graph_index):
    cfg = TrainConfig(seed=7, hidden_sizes=(8, 8))
    n_agents, obs_dim, n_slots, days = 3, 28, 4, 2
    torch.manual_seed(cfg.seed)
    algorithm = MACPO(n_agents, obs_dim, 10, cfg)
    zeros = RunningNormalizer.zeros((n_agents, obs_dim), clip=cfg.obs_clip)
    checkpoint = {"algo": "macpo", "n_agents": n_agents, "obs_dim": obs_dim, "config": cfg.to_dict(),
                  "policies": algorithm.policy_state(), "metadata": {"version": 4},
                  "obs_normalizer": {"mean": torch.as_tensor(zeros.mean), "var": torch.as_tensor(zeros.var),
                                     "count": zeros.count, "clip": zeros.clip}}
    generator = torch.Generator().manual_seed(cfg.seed)
    raw = np.random.default_rng(1).normal(10.0, 3.0, size=(days, n_slots, n_graphs, n_agents, obs_dim))
    raw = raw.astype(np.float32)
    expected = []
    for d in range(days):  # run_episode's acting with this version on B = n_graphs days at once
        normalizer = RunningNormalizer.zeros((n_agents, obs_dim), clip=cfg.obs_clip)  # the version's statistics
        for k in range(n_slots):
            normalizer.update(raw[d, k])
            expected.append(algorithm.act(normalizer.normalize(raw[d, k]), generator))
    stream = torch.Generator().manual_seed(cfg.seed)  # the shared noise stream, block by block
    noise = torch.stack([torch.randn((n_graphs, 1), generator=stream) for _ in range(days * n_slots * n_agents)])
    noise = noise.reshape(days, n_slots, n_agents, n_graphs)
    for agent in range(n_agents):
        for d in range(days):
            policy = ExplorationPolicy(checkpoint, agent, n_graphs, graph_index)
            assert policy.version == 4
            policy.start_day(cfg.seed, d, n_slots)
            for k in range(n_slots):
                obs = raw[d, k, graph_index, agent]
                action, log_prob = policy.act(obs)
                # the sample is mean + std * this agent's element of the stream
                normalized = policy.normalizer.normalize(np.tile(obs, (1, n_agents, 1)))[:, agent]
                with torch.no_grad():
                    dist = policy.policy.distribution(torch.as_tensor(normalized))
                drawn = (action - float(dist.mean[0, 0])) / float(dist.stddev[0, 0])
                assert drawn == pytest.approx(float(noise[d, k, agent, graph_index]), rel=1e-5)
                if n_graphs == 1:  # one graph: the in-day normaliser, hence the action, is the in-process one
                    actions, log_probs = expected[d * n_slots + k]
                    assert action == float(actions[0, agent]) and log_prob == float(log_probs[0, agent])

"""The exploration floor min_log_std: the config rule, and that neither update moves log sigma below it."""

import numpy as np
import pytest
import torch

from v2g_ros.rl.buffer import EpisodeBatch
from v2g_ros.rl.config import TrainConfig, TrainConfigError, train_config_from_dict
from v2g_ros.rl.macpo import MACPO
from v2g_ros.rl.networks import GaussianPolicy
from v2g_ros.rl.ppo import PPO

FLOOR = -0.625  # exact in float32, so the clamp lands on it exactly


def shrinking_batch(n_agents: int, seed: int = 0) -> EpisodeBatch:
    """Actions at the policy mean (~0) with high reward, far from it with low reward: every update
    wants a smaller std, so only the floor stops log sigma from falling."""
    rng = np.random.default_rng(seed)
    k, b = 10, 8
    actions = rng.normal(size=(k, b, n_agents)) * 0.6
    rewards = -np.abs(actions).sum(axis=-1)
    return EpisodeBatch(
        obs=rng.normal(size=(k, b, n_agents, 5)).astype(np.float32),
        global_state=rng.normal(size=(k + 1, b, 3)).astype(np.float32),
        actions=actions.astype(np.float32),
        log_probs=(-0.5 * (actions / 0.6) ** 2 - np.log(0.6 * np.sqrt(2 * np.pi))).astype(np.float32),
        rewards=rewards,
        costs=np.zeros((k, b, n_agents)),
    )


def test_projection_clamps_only_below_the_floor():
    policy = GaussianPolicy(3, 1, (4,), log_std_init=-0.5, min_log_std=FLOOR)
    with torch.no_grad():
        policy.log_std.fill_(-2.0)
    policy.project_log_std_()
    assert float(policy.log_std.detach()) == pytest.approx(FLOOR)
    with torch.no_grad():
        policy.log_std.fill_(0.3)
    policy.project_log_std_()
    assert float(policy.log_std.detach()) == pytest.approx(0.3)


def test_policy_rejects_an_initial_std_below_the_floor():
    with pytest.raises(ValueError, match="below min_log_std"):
        GaussianPolicy(3, 1, (4,), log_std_init=-2.0, min_log_std=FLOOR)


@pytest.mark.parametrize("algorithm_class, n_agents", [(MACPO, 2), (PPO, 2)])
def test_updates_keep_log_std_at_or_above_the_floor(algorithm_class, n_agents):
    torch.manual_seed(0)
    config = TrainConfig(hidden_sizes=(8,), max_kl=0.5, log_std_init=-0.5, min_log_std=FLOOR, ppo_min_log_std=FLOOR,
                         ppo_target_kl=10.0)
    model = algorithm_class(n_agents, 5, 3, config)
    policies = model.policies if isinstance(model, MACPO) else [model.policy]
    rng = np.random.default_rng(0)
    batch = shrinking_batch(n_agents)
    if isinstance(model, PPO):  # PPO's batch holds the one fleet policy's samples
        batch = EpisodeBatch(batch.obs[:, :, :1], batch.global_state, batch.actions[:, :, :1],
                             batch.log_probs[:, :, :1], batch.rewards, batch.costs)
    for _ in range(15):
        model.update(batch, rng)
    stds = [float(policy.log_std.detach()) for policy in policies]
    assert min(stds) >= FLOOR - 1e-12
    assert min(stds) == pytest.approx(FLOOR)  # the pressure to shrink was real: the floor binds


def test_config_rejects_a_floor_above_the_initial_std():
    with pytest.raises(TrainConfigError, match="min_log_std.*must not exceed log_std_init"):
        train_config_from_dict({"log_std_init": -0.5, "min_log_std": -0.1})
    assert train_config_from_dict({"min_log_std": None}).min_log_std is None
    assert train_config_from_dict({"min_log_std": -3}).min_log_std == -3.0
    with pytest.raises(TrainConfigError, match="ppo_min_log_std.*must be a number or null"):
        train_config_from_dict({"ppo_min_log_std": "low"})


def test_each_algorithm_takes_its_own_floor():
    config = TrainConfig(hidden_sizes=(8,), min_log_std=FLOOR, ppo_min_log_std=None)
    assert all(policy.min_log_std == FLOOR for policy in MACPO(2, 5, 3, config).policies)
    assert PPO(2, 5, 3, config).policy.min_log_std is None

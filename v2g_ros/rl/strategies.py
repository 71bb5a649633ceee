"""The learned policies as evaluation strategies (core evaluation's Strategy protocol)."""

from __future__ import annotations

from v2g_ros.core.evaluation import Strategy, policy_strategy
from v2g_ros.rl.checkpoint import load_policy


def learned_strategy(policy_path, config) -> Strategy:
    """MHVCS (MACPO) or BL5 (PPO) from a policy checkpoint (v2g_ros.rl.checkpoint.load_policy)."""
    return policy_strategy(load_policy(policy_path), config)

"""Strategies by name: one registry for `v2g simulate`, `v2g evaluate` and the held-out evaluation.

  zero     every EVA asks 0 kW through the environment (the safety layer still charges what the EVs
           need to reach their targets): doing nothing (evaluation.ZeroStrategy);
  BL1-BL4  the offline baselines, OPT the perfect-foresight optimum (v2g_ros.core.baselines);
  MPC      online re-planning every slot with expected arrivals (v2g_ros.core.baselines.mpc);
  FLAT     the flat-load rule online through the environment: each EVA asks for its share of the
           power that makes the rest of the day's forecast load flat (evaluation.FlatLoadRule), the
           reference a flat_load policy corrects;
  FLAT_DEADLINE  that rule leaning with the tariff and raised so EVs leaving early get their need
           first (evaluation.DeadlineFlatRule), the reference a deadline_flat policy corrects.
Learned policies (MHVCS, BL5) come from checkpoints: v2g_ros.rl.strategies.learned_strategy.
"""

from __future__ import annotations

from v2g_ros.core import battery
from v2g_ros.core.baselines import BASELINE_SCHEDULES
from v2g_ros.core.baselines.mpc import MpcStrategy
from v2g_ros.core.evaluation import BaselineStrategy, DeadlineFlatRule, FlatLoadRule, Strategy, ZeroStrategy, policy_strategy

STRATEGY_NAMES = ("zero", "BL1", "BL2", "BL3", "BL4", "OPT", "MPC", "FLAT", "FLAT_DEADLINE")
STRATEGY_ALIASES = {"uncontrolled": "BL1"}


def canonical_strategy_name(name: str) -> str:
    """The registry name of `name` (an alias such as "uncontrolled" maps to BL1)."""
    return STRATEGY_ALIASES.get(name, name)


def strategy_by_name(name: str, config, battery_params: battery.BatteryParams) -> Strategy:
    """A picklable strategy of the registry (STRATEGY_NAMES or an alias)."""
    name = canonical_strategy_name(name)
    if name == "zero":
        return ZeroStrategy(config)
    if name == "MPC":
        return MpcStrategy(config, battery_params)
    if name == "FLAT":
        return policy_strategy(FlatLoadRule(), config)
    if name == "FLAT_DEADLINE":
        return policy_strategy(DeadlineFlatRule(), config)
    if name in BASELINE_SCHEDULES:
        return BaselineStrategy(name, battery_params)
    raise KeyError(f"unknown strategy {name!r}; known: {', '.join(STRATEGY_NAMES)}")

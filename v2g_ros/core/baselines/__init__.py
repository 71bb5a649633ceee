"""Offline strategies of the paper's comparison (Sec. IV-C) and the perfect-foresight optimum.

Every entry of BASELINE_SCHEDULES maps a name to `schedule(scenario, battery_params=None) ->
BaselineSolution` whose power_kw (N, K) is the grid-side power of every EV (positive = charging):
  BL1  uncontrolled: full power from arrival until full (may overload the transformer);
  BL2  charge only into the valleys of the grid load (min sigma^2), until full;
  BL3  charge/discharge minimising sigma^2, aging ignored, until full;
  BL4  charge/discharge minimising the TOU charging cost F2, aging ignored, to the departure target;
  OPT  the centralised problem of eqs. (1)-(7), every EV's day known, F3 by a convex surrogate.
"""

from __future__ import annotations

from v2g_ros.core import battery
from v2g_ros.core.baselines.optimisation import (
    STRATEGY_SPECS,
    BaselineSolution,
    degradation_cost_per_discharged_kwh,
    reset_solver_history,
    solve_strategy,
    surrogate_objective,
)
from v2g_ros.core.baselines.requirements import StrategyError, UnreachableTarget
from v2g_ros.core.baselines.uncontrolled import schedule_uncontrolled
from v2g_ros.core.scenario import Scenario


def schedule_bl1(scenario: Scenario, battery_params: battery.BatteryParams | None = None) -> BaselineSolution:
    return BaselineSolution("BL1", schedule_uncontrolled(scenario, battery_params), float("nan"), "not optimised", 0.0)


def _optimised(name: str):
    def schedule(scenario: Scenario, battery_params: battery.BatteryParams | None = None) -> BaselineSolution:
        return solve_strategy(name, scenario, battery_params)

    schedule.__name__ = f"schedule_{name.lower()}"
    schedule.__doc__ = f"{name}: see v2g_ros.core.baselines.optimisation."
    return schedule


BASELINE_SCHEDULES = {"BL1": schedule_bl1, **{name: _optimised(name) for name in STRATEGY_SPECS}}

__all__ = [
    "BASELINE_SCHEDULES",
    "BaselineSolution",
    "StrategyError",
    "UnreachableTarget",
    "degradation_cost_per_discharged_kwh",
    "reset_solver_history",
    "solve_strategy",
    "surrogate_objective",
]

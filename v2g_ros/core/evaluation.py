"""Evaluation of any day's schedule through the shared physics, and the paper's indices (Tables I, II).

A schedule is a grid-side power per EV and slot, (N, K) kW. evaluate_day runs it through
battery.apply_power_kwh (SOC, eq. 21 with efficiency), checks every constraint (SOC bounds and the
departure target of eq. 5's envelopes, SOP of Appendix B capped by the charger, the transformer and
tie-line bounds of eq. 6), prices it with objective.py (F1 eq. 2 via sigma^2 eq. 12, F2 eq. 3, F3
eq. 4 from the SOH the battery model gives for the day) and reports:
  - load variance sigma^2 (kW^2), peak grid load (kW), transformer overload (kWh above S cos phi);
  - renewable energy absorbed: sum_k min(RES^k, max(P_base^k + P_EVA^k, 0)) dt, the PV and wind
    energy consumed inside the feeder; the rest flows back through the transformer (reverse_flow_kwh);
  - the DSO cost decomposition of Table II: charging F2, degradation F3 (the day's SOH loss priced),
    load fluctuation alpha sigma^2, DSO = their sum; EV cost (Table I) = charging + degradation;
  - every EV's departure SOC (min, mean), constraint violations per kind, tracking error (online);
  - the objective of eqs. (1)-(4), objective_total = the DSO cost + psi f1, and the energy delivered
    to the EVs (battery side, departure minus arrival energy).
The share of the gap closed, gap_closed: G = (J_zero - J_X) / (J_zero - J_OPT) on J = the DSO cost
(Table II's F1 + F2 + F3: F1 without the psi f1 term).

Strategies by name (STRATEGY_NAMES, one registry for `v2g simulate` and `v2g evaluate`):
  zero     every EVA asks 0 kW through the environment (the safety layer still charges what the EVs
           need to reach their targets): doing nothing;
  BL1-BL4  the offline baselines, OPT the perfect-foresight optimum (v2g_ros.core.baselines);
  MPC      online re-planning every slot with expected arrivals (v2g_ros.core.baselines.mpc);
  FLAT     the flat-load rule online through the environment (FlatLoadRule).

The one-year SOH (Table I, Fig. 7): the same EV population (sample_scenario keeps ids and EVAs) through
n_days sampled days, sample_scenario(config, seed + day). Reading of the paper's "one year": between
two days the EV drives; it leaves at its departure SOC and arrives next day at that day's sampled
arrival SOC. Each day's SOC trajectory handed to battery.age_over_trajectory is the plugged window
(NaN outside it); AgingState carries the rainflow residue, whose last point is yesterday's departure
SOC, so the driving discharge enters the cycle count as the step to today's arrival SOC.
Capacity fade is not fed back into the schedules (the scenario's capacity stays the configured one).

So a strategy's plan for day d depends on that day's scenario only, never on the aging state: the
year loop plans the days in blocks of SOLVER_BLOCK_DAYS, optionally over a process pool (`workers`),
and applies the physics and the SOH chain afterwards in day order in the calling process. Each block
starts the solvers afresh (baselines.reset_solver_history), so the results are the same for any
number of workers.
"""

from __future__ import annotations

import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from typing import Callable, Iterator

import numpy as np

from v2g_ros.core import battery, objective
from v2g_ros.core.baselines import BASELINE_SCHEDULES, StrategyError, UnreachableTarget, reset_solver_history
from v2g_ros.core.baselines.requirements import grid_side_power_limits_kw
from v2g_ros.core.baselines.uncontrolled import reachable_departure_energy_kwh
from v2g_ros.core.scenario import Scenario

ENERGY_TOLERANCE_KWH = 1e-3
POWER_TOLERANCE_KW = 1e-3
# Days planned in one go, starting from fresh solvers: the unit of work of the process pool. 8 days
# (~25 s of solving at 509 EVs) keep the 2-core pool balanced over 365 days (46 blocks) while the
# fresh solver setup (~0.5 s per block) stays small.
SOLVER_BLOCK_DAYS = 8

VIOLATION_KINDS = ("soc_below_min", "soc_above_max", "departure_short", "power_over_limit",
                   "power_unplugged", "transformer", "tie_line")


@dataclass
class StrategyDay:
    """What a strategy produces for one day."""

    power_kw: np.ndarray  # (N, K)
    unreachable: list[UnreachableTarget] = field(default_factory=list)
    tracking_error_kw: float = float("nan")  # mean |EVA setpoint - delivered| for online strategies
    solve_time_s: float = 0.0
    cmdp_cost_count: float = float("nan")  # online only: agent-steps the safety layer projected


Strategy = Callable[[Scenario], StrategyDay]


@dataclass
class DayIndices:
    strategy: str
    seed: int | None
    power_kw: np.ndarray  # (N, K)
    energy_kwh: np.ndarray  # (N, K+1)
    soc: np.ndarray  # (N, K+1)
    grid_load_kw: np.ndarray  # (K,) P^k
    sop_charge_kw: np.ndarray  # (N, K) grid-side min(charger, battery SOP) at each slot's starting SOC
    sop_discharge_kw: np.ndarray  # (N, K)
    load_variance_kw2: float
    peak_load_kw: float
    overload_kwh: float
    renewable_absorbed_kwh: float
    reverse_flow_kwh: float
    charging_cost: float
    degradation_cost: float
    load_fluctuation_cost: float
    mean_net_load_kw: float
    mean_net_load_cost: float  # psi f1
    ev_energy_delivered_kwh: float  # battery side: sum over EVs of departure minus arrival energy
    departure_soc: np.ndarray  # (N,)
    violations: dict[str, int]
    soh_after_pct: np.ndarray  # (N,)
    tracking_error_kw: float = float("nan")
    unreachable: list[UnreachableTarget] = field(default_factory=list)
    solve_time_s: float = 0.0

    @property
    def ev_cost(self) -> float:
        return self.charging_cost + self.degradation_cost

    @property
    def dso_cost(self) -> float:
        return self.charging_cost + self.degradation_cost + self.load_fluctuation_cost

    @property
    def objective_total(self) -> float:
        """J = F1 + F2 + F3 of eqs. (1)-(4), F1 = alpha sigma^2 + psi f1."""
        return self.load_fluctuation_cost + self.mean_net_load_cost + self.charging_cost + self.degradation_cost

    @property
    def total_violations(self) -> int:
        return int(sum(self.violations.values()))


def initial_aging(n_ev: int, params: battery.BatteryParams) -> tuple[battery.AgingState, np.ndarray]:
    """The fleet's aging state at the start of the evaluation (paper: w = 50) and its SOH (%)."""
    state = battery.initial_aging_state(n_ev, params)
    soh = battery.saxena_soh_pct(state.soc_average, state.soc_swing, state.equivalent_full_cycles)
    return state, np.asarray(soh, dtype=float)


def day_soc_trajectory(scenario: Scenario, soc: np.ndarray) -> np.ndarray:
    """(N, K+1) SOC for the aging model: the plugged window's boundaries, NaN outside it.

    age_over_trajectory skips NaN and carries the last SOC in the rainflow residue, so the driving
    between days shows as the step from yesterday's departure SOC to today's arrival SOC.
    """
    fleet = scenario.fleet
    boundary = np.arange(soc.shape[1])[None, :]
    window = (boundary >= fleet.arrival_slot[:, None]) & (boundary <= fleet.departure_slot[:, None])
    # A schedule that over- or under-fills is counted as a violation; the aging model needs [0, 1].
    return np.where(window, np.clip(soc, 0.0, 1.0), np.nan)


def evaluate_day(
    scenario: Scenario,
    strategy: str,
    day: StrategyDay,
    aging_state: battery.AgingState,
    soh_before_pct: np.ndarray,
    battery_params: battery.BatteryParams,
) -> tuple[DayIndices, battery.AgingState]:
    """Run one day's schedule through the physics; return its indices and the aging state after it."""
    fleet = scenario.fleet
    n_slots, dt_h = scenario.time.n_slots, scenario.time.slot_hours
    power = np.asarray(day.power_kw, dtype=float)
    if power.shape != (fleet.n_ev, n_slots):
        raise StrategyError(strategy, scenario.seed, f"schedule shape {power.shape} != (N, K) = {(fleet.n_ev, n_slots)}")
    if not np.all(np.isfinite(power)):
        raise StrategyError(strategy, scenario.seed, "schedule contains NaN or infinite power")
    capacity = fleet.capacity_kwh
    energy = np.empty((fleet.n_ev, n_slots + 1))
    energy[:, 0] = fleet.soc_arrival * capacity
    sop_charge = np.empty((fleet.n_ev, n_slots))
    sop_discharge = np.empty((fleet.n_ev, n_slots))
    for k in range(n_slots):
        sop_charge[:, k], sop_discharge[:, k] = grid_side_power_limits_kw(scenario, energy[:, k] / capacity, battery_params)
        energy[:, k + 1] = battery.apply_power_kwh(energy[:, k], power[:, k], dt_h, scenario.eta_charge, scenario.eta_discharge)
    soc = energy / capacity[:, None]

    violations = constraint_violations(scenario, power, energy, sop_charge, sop_discharge, battery_params)
    fleet_power = power.sum(axis=0)
    grid = np.asarray(objective.grid_load_kw(scenario.profiles, fleet_power), dtype=float)
    variance = float(objective.load_variance_kw2(grid))

    soh_after, new_state = battery.age_over_trajectory(
        day_soc_trajectory(scenario, soc), aging_state, battery_params, dt_h
    )
    soh_after = np.asarray(soh_after, dtype=float)
    degradation = float(np.sum(objective.degradation_cost(soh_before_pct, soh_after, capacity, scenario.costs)))
    mean_net_load = float(objective.mean_net_load_kw(scenario.profiles, fleet_power))
    rows = np.arange(fleet.n_ev)
    indices = DayIndices(
        strategy=strategy,
        seed=scenario.seed,
        power_kw=power,
        energy_kwh=energy,
        soc=soc,
        grid_load_kw=grid,
        sop_charge_kw=sop_charge,
        sop_discharge_kw=sop_discharge,
        load_variance_kw2=variance,
        peak_load_kw=float(grid.max()),
        overload_kwh=float(np.maximum(grid - scenario.grid.transformer_limit_kw, 0.0).sum() * dt_h),
        renewable_absorbed_kwh=objective.renewable_absorbed_kwh(scenario.profiles, fleet_power, dt_h),
        reverse_flow_kwh=float(np.maximum(-grid, 0.0).sum() * dt_h),
        charging_cost=float(objective.charging_cost(scenario.profiles.tariff_per_kwh, fleet_power, dt_h)),
        degradation_cost=degradation,
        load_fluctuation_cost=scenario.costs.alpha_per_kw2 * variance,
        mean_net_load_kw=mean_net_load,
        mean_net_load_cost=scenario.costs.psi_per_kw * mean_net_load,
        ev_energy_delivered_kwh=float(np.sum(energy[rows, fleet.departure_slot] - energy[rows, fleet.arrival_slot])),
        departure_soc=soc[rows, fleet.departure_slot],
        violations=violations,
        soh_after_pct=soh_after,
        tracking_error_kw=day.tracking_error_kw,
        unreachable=list(day.unreachable),
        solve_time_s=day.solve_time_s,
    )
    return indices, new_state


def constraint_violations(
    scenario: Scenario,
    power_kw: np.ndarray,
    energy_kwh: np.ndarray,
    power_charge_limit_kw: np.ndarray,
    power_discharge_limit_kw: np.ndarray,
    battery_params: battery.BatteryParams,
) -> dict[str, int]:
    """Count the violated constraints of a day, per kind (EV-boundaries, EV-slots, EVs or slots).

    SOC bounds apply at the boundaries arrival..departure; an EV arriving outside [soc_min, soc_max]
    is only held to not moving further out. The departure requirement is the target capped by what
    the EV can reach at full power (unreachable targets are reported separately, not counted here).
    """
    fleet = scenario.fleet
    n_slots = scenario.time.n_slots
    capacity = fleet.capacity_kwh
    arrival = fleet.soc_arrival * capacity
    boundary = np.arange(n_slots + 1)[None, :]
    in_window = (boundary >= fleet.arrival_slot[:, None]) & (boundary <= fleet.departure_slot[:, None])
    low = np.minimum(fleet.soc_min * capacity, arrival)[:, None]
    high = np.maximum(fleet.soc_max * capacity, arrival)[:, None]
    required = np.minimum(fleet.soc_departure_target * capacity, reachable_departure_energy_kwh(scenario, battery_params))
    departure_energy = energy_kwh[np.arange(fleet.n_ev), fleet.departure_slot]
    plugged = fleet.plugged_mask(n_slots)
    grid = objective.grid_load_kw(scenario.profiles, power_kw.sum(axis=0))
    return {
        "soc_below_min": int(np.sum(in_window & (energy_kwh < low - ENERGY_TOLERANCE_KWH))),
        "soc_above_max": int(np.sum(in_window & (energy_kwh > high + ENERGY_TOLERANCE_KWH))),
        "departure_short": int(np.sum(departure_energy < required - ENERGY_TOLERANCE_KWH)),
        "power_over_limit": int(np.sum(plugged & ((power_kw > power_charge_limit_kw + POWER_TOLERANCE_KW)
                                                  | (-power_kw > power_discharge_limit_kw + POWER_TOLERANCE_KW)))),
        "power_unplugged": int(np.sum(~plugged & (np.abs(power_kw) > POWER_TOLERANCE_KW))),
        "transformer": int(np.sum(grid > scenario.grid.transformer_limit_kw + POWER_TOLERANCE_KW)),
        "tie_line": int(np.sum(grid < scenario.grid.tie_line_min_kw - POWER_TOLERANCE_KW)),
    }


@dataclass(frozen=True)
class BaselineStrategy:
    """BL1-BL4 or OPT as a strategy; a picklable object so a process pool can send it to its workers."""

    name: str
    battery_params: battery.BatteryParams

    def __call__(self, scenario: Scenario) -> StrategyDay:
        solution = BASELINE_SCHEDULES[self.name](scenario, self.battery_params)
        return StrategyDay(solution.power_kw, solution.unreachable, float("nan"), solution.solve_time_s)


def run_power_day(scenario: Scenario, config, propose_kw: Callable[[object, int], np.ndarray]) -> StrategyDay:
    """An online strategy's day: at each slot k, propose_kw(env, k) -> (n_agents,) EVA powers (kW) go
    through the environment's safety layer and allocator (V2GVecEnv.step_power_kw)."""
    from v2g_ros.core.env import V2GVecEnv, day_result

    env = V2GVecEnv(config, scenarios=[scenario])
    env.reset()
    info = {}
    for k in range(env.n_slots):
        *_, info = env.step_power_kw(np.asarray(propose_kw(env, k), dtype=float).reshape(1, env.n_agents))
    result = day_result(env, info)
    return StrategyDay(np.asarray(result.ev_power_kw, dtype=float), [], result.indices["tracking_error_kw"],
                       cmdp_cost_count=result.indices["violation_steps"])


def _zero_power(env, k: int) -> np.ndarray:
    return np.zeros(env.n_agents)


@dataclass(frozen=True)
class ZeroStrategy:
    """Doing nothing: every EVA asks 0 kW (not a = 0, the middle of eq. 7's range); picklable."""

    config: object

    def __call__(self, scenario: Scenario) -> StrategyDay:
        return run_power_day(scenario, self.config, _zero_power)


class FlatLoadRule:
    """The flat-load rule as a policy: every action 0 on the flat_load reference, so each EVA asks for
    its share of the power that would make the remaining slots' load flat (observation.flat_load_power)."""

    observation_kind = "scale_free"
    action_range = "feasible"
    action_reference = "flat_load"

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return np.zeros(np.shape(obs)[-2])


class DeadlineFlatRule(FlatLoadRule):
    """The deadline-aware flat-load rule as a policy: the flat level raised so the EVs leaving before
    the day's end get their need before they leave (observation.deadline_flat_power)."""

    action_reference = "deadline_flat"


# A gap J_zero - J_OPT below this fraction of the costs is solver noise: nothing to close.
GAP_TOLERANCE_FRACTION = 1e-6


def gap_closed(j_zero: float, j_strategy: float, j_opt: float) -> float:
    """G = (J_zero - J_X) / (J_zero - J_OPT): 1 = optimal, 0 = no better than zero, < 0 = worse.

    J is a day's F1 + F2 + F3 as Table II's DSO cost (DayIndices.dso_cost: load fluctuation alpha
    sigma^2 + charging + degradation).

    NaN when J_zero - J_OPT <= GAP_TOLERANCE_FRACTION * max(|J_zero|, |J_OPT|, 1): doing nothing is
    already optimal on that day (or the optimum, which prices F3 by a surrogate, is no better than
    zero on the true F3), so there is no gap whose share could be closed.
    """
    gap = j_zero - j_opt
    if gap <= GAP_TOLERANCE_FRACTION * max(abs(j_zero), abs(j_opt), 1.0):
        return float("nan")
    return (j_zero - j_strategy) / gap


def baseline_strategy(name: str, battery_params: battery.BatteryParams) -> Strategy:
    """A registry entry for BL1-BL4 or OPT."""
    if name not in BASELINE_SCHEDULES:
        raise KeyError(f"unknown baseline {name!r}; known: {sorted(BASELINE_SCHEDULES)}")
    return BaselineStrategy(name, battery_params)


@dataclass(frozen=True)
class PolicyStrategy:
    """An online strategy: policy_fn(obs (n_agents, 28)) -> actions, run through env.run_policy_day.

    The environment's safety layer and allocator produce the per-EV power; evaluate_day re-runs it
    through the same physics as the baselines, so every column is measured the same way. Picklable
    (for the process pool) when policy_fn is, as checkpoint policies are.
    """

    policy_fn: Callable[[np.ndarray], np.ndarray]
    config: object

    def __call__(self, scenario: Scenario) -> StrategyDay:
        from v2g_ros.core import env

        result = env.run_policy_day(scenario, self.policy_fn, self.config)
        return StrategyDay(np.asarray(result.ev_power_kw, dtype=float), [], result.indices["tracking_error_kw"],
                           cmdp_cost_count=result.indices["violation_steps"])


def policy_strategy(policy_fn: Callable[[np.ndarray], np.ndarray], config) -> Strategy:
    """An online strategy from any policy function (see PolicyStrategy)."""
    return PolicyStrategy(policy_fn, config)


@dataclass
class YearResult:
    """Per strategy: the first day's indices (the one-day columns) and the fleet-mean SOH per day."""

    days: dict[str, DayIndices]
    soh_mean_pct: dict[str, np.ndarray]  # (n_days + 1,) including the initial SOH
    soh_final_pct: dict[str, np.ndarray]  # (N,) after the last day
    unreachable_days: dict[str, int]  # days with at least one unreachable target
    n_days: int
    seed: int


def default_workers() -> int:
    """Worker processes for the year loop: one per CPU core this process may use (2 on the lab machine)."""
    return max(len(os.sched_getaffinity(0)), 1)


@dataclass(frozen=True)
class DayPlanner:
    """Plans blocks of days: samples each day once and runs every strategy on it (no aging state needed)."""

    config: object
    strategies: dict[str, Strategy]
    seed: int
    sample_scenario: Callable[..., Scenario]

    def __call__(self, day_indices: range) -> list[tuple[Scenario, dict[str, StrategyDay]]]:
        reset_solver_history()
        planned = []
        for day_index in day_indices:
            scenario = self.sample_scenario(self.config, seed=self.seed + day_index)
            planned.append((scenario, {name: strategy(scenario) for name, strategy in self.strategies.items()}))
        return planned


_WORKER_PLANNER: DayPlanner | None = None


def _install_planner(planner: DayPlanner) -> None:
    global _WORKER_PLANNER
    _WORKER_PLANNER = planner


def _plan_block_in_worker(day_indices: range) -> list[tuple[Scenario, dict[str, StrategyDay]]]:
    return _WORKER_PLANNER(day_indices)


def planned_days(planner: DayPlanner, n_days: int, workers: int) -> Iterator[tuple[Scenario, dict[str, StrategyDay]]]:
    """Every day's scenario and plans in day order, planned in blocks by `workers` processes (1: here)."""
    blocks = [range(start, min(start + SOLVER_BLOCK_DAYS, n_days)) for start in range(0, n_days, SOLVER_BLOCK_DAYS)]
    workers = min(workers, len(blocks))
    if workers <= 1:
        for block in blocks:
            yield from planner(block)
        return
    # spawn, not fork: the parent may hold threads (a progress display) and torch's thread pool.
    with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                             initializer=_install_planner, initargs=(planner,)) as pool:
        for block in pool.map(_plan_block_in_worker, blocks):
            yield from block


def evaluate_year(
    config,
    strategies: dict[str, Strategy],
    n_days: int,
    seed: int,
    battery_params: battery.BatteryParams,
    sample_scenario: Callable[..., Scenario],
    progress: Callable[[int], None] | None = None,
    workers: int = 1,
) -> YearResult:
    """Run every strategy over the same n_days sampled days, carrying each strategy's aging state.

    workers > 1 plans blocks of days in that many processes (strategies, config and sample_scenario
    must then be picklable: module-level functions, BaselineStrategy, PolicyStrategy of a checkpoint
    policy); the aging chain is applied here in day order either way.
    """
    if n_days < 1:
        raise ValueError(f"n_days = {n_days}: must be at least 1")
    if workers < 1:
        raise ValueError(f"workers = {workers}: must be at least 1")
    states: dict[str, battery.AgingState] = {}
    soh: dict[str, np.ndarray] = {}
    first_days: dict[str, DayIndices] = {}
    soh_mean = {name: np.empty(n_days + 1) for name in strategies}
    unreachable_days = {name: 0 for name in strategies}
    planner = DayPlanner(config, strategies, seed, sample_scenario)
    for day_index, (scenario, plans) in enumerate(planned_days(planner, n_days, workers)):
        for name, day in plans.items():
            if name not in states:
                states[name], soh[name] = initial_aging(scenario.fleet.n_ev, battery_params)
                soh_mean[name][0] = soh[name].mean()
            indices, states[name] = evaluate_day(
                scenario, name, day, states[name], soh[name], battery_params
            )
            if indices.unreachable:
                unreachable_days[name] += 1
            soh[name] = indices.soh_after_pct
            soh_mean[name][day_index + 1] = soh[name].mean()
            if day_index == 0:
                first_days[name] = indices
        if progress is not None:
            progress(day_index)
    return YearResult(first_days, soh_mean, dict(soh), unreachable_days, n_days, seed)

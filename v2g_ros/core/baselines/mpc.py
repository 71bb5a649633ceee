"""MPC: the online competitor a practitioner would deploy, re-planning the rest of the day every slot.

At slot k the controller knows
  - the day-ahead profiles of every slot (base load, PV, wind, tariff: the scenario's profiles);
  - the EVs plugged in now: their energy (from the environment), and what their users entered at
    plug-in (departure slot, target SOC) and their chargers' limits;
  - the realised grid load of slots 0..k-1 and how many EVs of each EVA have plugged in so far.
It does not know future arrivals one by one. It expects them from the session statistics of the
day's fleet (day_fleet_statistics: the clipped normals of arrival hour, departure hour and arrival
SOC and the target range sample_fleet draws from, the mean capacity and charger: those of the day
distribution when the day came from it, else config.fleet's) for each EVA's enrolled population
minus the EVs already arrived: expected arrivals, never the day's own.

Expected arrivals are rows of their own, one "block" per (EVA, arrival slot a > k) of expected
count c = remaining_g P(a | not arrived by k) P(departure > a). A block is the sum of its EVs: charger
caps c s(t) p_max where s(t) = P(still plugged in slot t | arrived at a), arrival energy c E[SOC_arr] Q,
and at boundary j the delivered energy D_j bounded by c Q [f_j (E[target] - E[SOC_arr]) + (1 - f_j)
(soc_min - E[SOC_arr])] <= D_j <= c Q (soc_max - E[SOC_arr]), f_j the share departed by j (each departed
EV took its target, each present one is above soc_min). So the plan reserves valley capacity for them.

Each slot solves OPT's problem (v2g_ros.core.baselines.optimisation.FleetProblem, kind "optimum":
alpha sigma^2 + psi f1 + F2 + F3~ with the same surrogate price, tie-break and netting check) over the
whole day: slots before k are fixed at their realised load (constants of sigma^2, loose eq. (6) bounds
there), the EVs plugged now start from their current energy with OPT's requirements from there on
(requirements.energy_limits of a day that begins at k), the exact SOP at the current SOC caps slot k.
Only slot k's per-EVA total of the plugged EVs is applied, through the environment's safety layer and
allocator (V2GVecEnv.step_power_kw), as an agent in the graph proposes its EVA power.

Each slot's problem holds the plugged EVs and the expected blocks as rows and the slots from k on
(the slots before, fixed, are constants of sigma^2), its sizes rounded up (ROW_BUCKET rows,
HORIZON_BUCKET_SLOTS slots) so that a few compiled problems (cvxpy Parameters, DPP) serve every slot
and day of a fleet. So every row takes one SOP headroom fraction (optimisation.sop_headroom_fractions:
the smallest of the day's EVs and the statistics' EV), conservative for the slots after k. Each is
solved by Clarabel (OSQP, warm-started slot to slot, stalled on these
problems: the per-EV split is decided by the tie-break alone).
Surrogate price of F3: degradation_cost_per_discharged_kwh of a fleet drawn from the same statistics
(CALIBRATION_SEED), once per day: no knowledge of the day's EVs.

Time at 509 EVs (`.venv/bin/python bench/bench_mpc.py`, BENCHMARKS.md): 11.4 s for the default day
including the compiles, 10.0 s for the next day, nearly all of it in the 20 solves, on the 2-core
machine while shared (load average ~9; 6-15 s a day between its quieter and busier moments). The
compiled problems of a 509-EV fleet (about a dozen) hold ~0.35 GB.
"""

from __future__ import annotations

import dataclasses
import warnings
from dataclasses import dataclass
from types import SimpleNamespace

import cvxpy as cp
import numpy as np
from scipy.special import ndtr

from v2g_ros.core import battery
from v2g_ros.core.baselines.optimisation import (
    PlanData,
    StrategySpec,
    compiled_problem,
    degradation_cost_per_discharged_kwh,
    sop_headroom_fractions,
)
from v2g_ros.core.baselines.requirements import StrategyError, energy_limits, grid_side_power_limits_kw, power_caps_kw
from v2g_ros.core.baselines.uncontrolled import reachable_departure_energy_kwh
from v2g_ros.core.scenario import Fleet, Scenario, TimeAxis, sample_fleet

MPC_SPEC = StrategySpec("MPC", "optimum", allow_discharge=True, departure_rule="target", solver=cp.CLARABEL)
# Problem sizes are rounded up to these steps (rows, slots): one compiled problem serves many slots.
ROW_BUCKET = 64
HORIZON_BUCKET_SLOTS = 5
# Seed of the fleet drawn from the config's statistics to price the F3 surrogate (evaluation days use
# config.seed + d for small d; this one is far from them).
CALIBRATION_SEED = 2**31 - 1


@dataclass(frozen=True)
class FleetStatistics:
    """What the MPC expects of an EV that has not plugged in yet, on one day's time axis."""

    arrival_slot_pmf: np.ndarray  # (K + 1,) P(arrival slot = a); a = K: not within the day
    departure_slot_cdf: np.ndarray  # (K + 1,) P(departure slot <= j), j = 0..K
    soc_arrival_mean: float
    soc_target_mean: float
    capacity_kwh: float
    p_charge_max_kw: float
    p_discharge_max_kw: float
    soc_min: float
    soc_max: float
    enrolled_per_eva: np.ndarray  # (G,) EVs of each EVA's population


def _clipped_normal_cdf(dist, x: np.ndarray, strict: bool = False) -> np.ndarray:
    """P(X <= x) (P(X < x) when strict) for X = N(mean, std^2) clipped to [low, high] (atoms at the ends)."""
    x = np.asarray(x, dtype=float)
    if dist.std > 0:
        inner = ndtr((x - dist.mean) / dist.std)
    else:  # a point mass at the mean
        inner = ((x > dist.mean) if strict else (x >= dist.mean)).astype(float)
    below_low = x <= dist.low if strict else x < dist.low
    above_high = x > dist.high if strict else x >= dist.high
    return np.where(below_low, 0.0, np.where(above_high, 1.0, inner))


def _clipped_normal_mean(dist) -> float:
    """E[clip(N(mean, std^2), low, high)]."""
    if dist.std == 0:
        return float(np.clip(dist.mean, dist.low, dist.high))
    alpha, beta = (dist.low - dist.mean) / dist.std, (dist.high - dist.mean) / dist.std

    def phi(z):
        return np.exp(-0.5 * z * z) / np.sqrt(2.0 * np.pi)

    return float(dist.low * ndtr(alpha) + dist.high * (1.0 - ndtr(beta)) + dist.mean * (ndtr(beta) - ndtr(alpha))
                 + dist.std * (phi(alpha) - phi(beta)))


def fleet_statistics(fleet_config, time_axis: TimeAxis) -> FleetStatistics:
    """The session distributions of config.fleet on the day's slots, rounded as sample_fleet rounds them.

    Arrival slot = ceil(hours after start_hour / dt) (arrival_slot_from_hours): P(slot <= a) = P(hour <=
    start + a dt). Departure slot = floor((hour + 24 - start) / dt): P(slot <= j) = P(hour < start - 24 + (j + 1) dt).
    """
    n_slots, dt_h, start = time_axis.n_slots, time_axis.slot_hours, time_axis.start_hour
    slots = np.arange(n_slots)
    arrival_cdf = np.append(_clipped_normal_cdf(fleet_config.arrival_hour, start + slots * dt_h), 1.0)
    departure_cdf = np.append(_clipped_normal_cdf(fleet_config.departure_hour, start - 24.0 + (slots + 1) * dt_h,
                                                  strict=True), 1.0)
    target = fleet_config.soc_departure_target
    return FleetStatistics(
        arrival_slot_pmf=np.diff(arrival_cdf, prepend=0.0),
        departure_slot_cdf=departure_cdf,
        soc_arrival_mean=_clipped_normal_mean(fleet_config.soc_arrival),
        soc_target_mean=0.5 * (target.low + target.high),
        capacity_kwh=float(fleet_config.capacity_kwh),
        p_charge_max_kw=float(fleet_config.p_charge_max_kw),
        p_discharge_max_kw=float(fleet_config.p_discharge_max_kw),
        soc_min=float(fleet_config.soc_min),
        soc_max=float(fleet_config.soc_max),
        enrolled_per_eva=np.asarray(fleet_config.eva_sizes, dtype=float),
    )


def expected_arrivals(stats: FleetStatistics, arrived_per_eva: np.ndarray, k: int) -> np.ndarray:
    """(G, K) expected number of EVs of each EVA plugging in at slot a > k (and staying at least one slot)."""
    pmf = stats.arrival_slot_pmf
    n_slots = pmf.size - 1
    remaining = np.maximum(stats.enrolled_per_eva - arrived_per_eva, 0.0)
    later = pmf[k + 1:].sum()  # includes the EVs that may not come within the day
    share = np.zeros(n_slots)
    if later > 0:
        share[k + 1:] = pmf[k + 1:n_slots] / later * (1.0 - stats.departure_slot_cdf[k + 1:n_slots])
    return remaining[:, None] * share[None, :]


@dataclass
class BlockRows:
    """The rows of expected arrival blocks, (G K,) and (G K, K), in PlanData's terms."""

    start_energy_kwh: np.ndarray
    min_energy_kwh: np.ndarray
    max_energy_kwh: np.ndarray
    charge_cap_kw: np.ndarray
    discharge_cap_kw: np.ndarray
    delta_low_kwh: np.ndarray
    delta_high_kwh: np.ndarray


def block_rows(stats: FleetStatistics, count: np.ndarray, eta_charge: float, dt_h: float) -> BlockRows:
    """Row g K + a: the block of count[g, a] EVs of EVA g expected to plug in at slot a (see module doc)."""
    n_eva, n_slots = count.shape
    departure_cdf = stats.departure_slot_cdf
    arrival = np.arange(n_slots)[:, None]
    slot = np.arange(n_slots)[None, :]
    present = 1.0 - departure_cdf[arrival]  # P(departure > a): only those plug in
    with np.errstate(invalid="ignore", divide="ignore"):
        staying = np.where((slot >= arrival) & (present > 0), (1.0 - departure_cdf[slot]) / present, 0.0)
        departed = np.where((slot + 1 > arrival) & (present > 0),
                            (departure_cdf[slot + 1] - departure_cdf[arrival]) / present, 0.0)
    capacity = count.reshape(-1)[:, None] * stats.capacity_kwh  # (G K, 1) kWh of the block
    staying = np.tile(staying, (n_eva, 1))
    departed = np.tile(departed, (n_eva, 1))
    arrival_soc = stats.soc_arrival_mean
    charge_cap = capacity / stats.capacity_kwh * staying * stats.p_charge_max_kw
    low = capacity * (departed * (stats.soc_target_mean - arrival_soc) + (1.0 - departed) * (stats.soc_min - arrival_soc))
    # Never more than the block can take in at full power since its arrival (a short stay, a late block).
    low = np.minimum(low, np.cumsum(charge_cap, axis=1) * eta_charge * dt_h)
    return BlockRows(
        start_energy_kwh=capacity[:, 0] * arrival_soc,
        min_energy_kwh=capacity[:, 0] * stats.soc_min,
        max_energy_kwh=capacity[:, 0] * stats.soc_max,
        charge_cap_kw=charge_cap,
        discharge_cap_kw=capacity / stats.capacity_kwh * staying * stats.p_discharge_max_kw,
        delta_low_kwh=low,
        delta_high_kwh=np.broadcast_to(capacity * (stats.soc_max - arrival_soc), low.shape).copy(),
    )


def _representative_scenario(scenario: Scenario, stats: FleetStatistics, n_rows: int) -> Scenario:
    """n_rows copies of the statistics' EV on the day's axis (for the blocks' SOP headroom fractions)."""

    def full(value):
        return np.full(n_rows, float(value))

    fleet = Fleet(ev_id=np.arange(n_rows), eva_index=np.zeros(n_rows, dtype=np.int64),
                  arrival_slot=np.zeros(n_rows, dtype=np.int64),
                  departure_slot=np.full(n_rows, scenario.time.n_slots), soc_arrival=full(stats.soc_arrival_mean),
                  soc_departure_target=full(stats.soc_target_mean), capacity_kwh=full(stats.capacity_kwh),
                  p_charge_max_kw=full(stats.p_charge_max_kw), p_discharge_max_kw=full(stats.p_discharge_max_kw),
                  soc_min=full(stats.soc_min), soc_max=full(stats.soc_max))
    return dataclasses.replace(scenario, fleet=fleet)


def known_ev_scenario(scenario: Scenario, k: int, plugged: np.ndarray, energy_kwh: np.ndarray) -> Scenario:
    """The day as it looks at slot k for the EVs plugged in now: each arrives at k with its current
    energy and keeps its departure and target; every other EV has no window and no requirement."""
    fleet = scenario.fleet
    n_slots = scenario.time.n_slots
    middle_soc = 0.5 * (fleet.soc_min + fleet.soc_max)
    known = dataclasses.replace(
        fleet,
        arrival_slot=np.where(plugged, k, n_slots),
        departure_slot=np.where(plugged, fleet.departure_slot, n_slots),
        soc_arrival=np.where(plugged, energy_kwh / fleet.capacity_kwh, middle_soc),
        soc_departure_target=np.where(plugged, fleet.soc_departure_target, 0.0),
    )
    return dataclasses.replace(scenario, fleet=known)


def _bucket(value: int, step: int, most: int | None = None) -> int:
    """value rounded up to a multiple of step (at least step), capped at most."""
    rounded = max(-(-value // step), 1) * step
    return rounded if most is None else min(rounded, most)


class MpcPlanner:
    """The slot-by-slot planner of one day (state: the arrivals seen so far, the solve time)."""

    def __init__(self, scenario: Scenario, fleet_config, battery_params: battery.BatteryParams,
                 degradation_price: float | None = None):
        self.scenario = scenario
        self.battery_params = battery_params
        self.stats = fleet_statistics(fleet_config, scenario.time)
        if degradation_price is None:
            calibration = dataclasses.replace(scenario, fleet=_calibration_fleet(fleet_config, scenario))
            degradation_price = degradation_cost_per_discharged_kwh(calibration, battery_params)
        self.degradation_price = degradation_price
        # One SOP headroom fraction for every row (the smallest of the day's EVs and the statistics'
        # EV): a row's plan then does not depend on which EV it holds, and the compiled problems only
        # on their size. Slot k itself is capped by each EV's exact SOP.
        real = sop_headroom_fractions(scenario, battery_params)
        block = sop_headroom_fractions(_representative_scenario(scenario, self.stats, 1), battery_params)
        self.rho = tuple(float(min(r.min(initial=1.0), b.min())) for r, b in zip(real, block))
        self.arrived = np.zeros(scenario.fleet.n_ev, dtype=bool)
        self.solve_time_s = 0.0
        # Slots whose plan with the expected arrivals was infeasible (re-planned for the plugged EVs
        # alone) and slots no plan was found for (0 kW proposed: the safety layer keeps every EV on track).
        self.slots_without_expected_arrivals = 0
        self.slots_without_plan = 0

    def problem(self, n_rows: int, k: int):
        """The compiled problem for at least n_rows rows from slot k on (sizes in buckets: few compiles per fleet)."""
        n_slots = self.scenario.time.n_slots
        rows = _bucket(n_rows, ROW_BUCKET)
        horizon = _bucket(n_slots - k, HORIZON_BUCKET_SLOTS, n_slots)
        rho = tuple(np.full(rows, value) for value in self.rho)
        return compiled_problem(MPC_SPEC, self.scenario, rho, n_fixed_slots=n_slots - horizon), rows, n_slots - horizon

    def propose_for_env(self, env, k: int) -> np.ndarray:
        """(G,) EVA powers for slot k of the environment's (one) day: its plugged EVs, their energy and the fleet's
        realised powers so far (core.env.V2GVecEnv)."""
        realised_fleet_kw = env.eva_power_kw[0, :, :k].sum(axis=0)
        return self.propose_kw(k, env.plugged[0], env.energy_kwh[0], realised_fleet_kw)

    def propose_kw(self, k: int, plugged: np.ndarray, energy_kwh: np.ndarray, realised_fleet_kw: np.ndarray) -> np.ndarray:
        """(G,) EVA powers for slot k: plugged (N,) and energy_kwh (N,) now, realised_fleet_kw (k,) so far.

        When the expected arrivals make the plan infeasible (more expected energy than the night's
        headroom), the slot is planned for the plugged EVs alone; when that fails too, 0 kW."""
        try:
            return self._plan_kw(k, plugged, energy_kwh, realised_fleet_kw, expect_arrivals=True)
        except StrategyError:
            self.slots_without_expected_arrivals += 1
        try:
            return self._plan_kw(k, plugged, energy_kwh, realised_fleet_kw, expect_arrivals=False)
        except StrategyError:
            self.slots_without_plan += 1
            return np.zeros(self.stats.enrolled_per_eva.size)

    def _plan_kw(self, k: int, plugged: np.ndarray, energy_kwh: np.ndarray, realised_fleet_kw: np.ndarray,
                 expect_arrivals: bool) -> np.ndarray:
        scenario, stats = self.scenario, self.stats
        fleet = scenario.fleet
        n_eva = stats.enrolled_per_eva.size
        self.arrived |= plugged
        if not plugged.any():  # nothing to control in this slot
            return np.zeros(n_eva)
        known = known_ev_scenario(scenario, k, plugged, energy_kwh)
        charge_cap, discharge_cap = power_caps_kw(known)
        sop_charge, sop_discharge = grid_side_power_limits_kw(known, known.fleet.soc_arrival, self.battery_params)
        charge_cap[:, k] = np.where(plugged, sop_charge, 0.0)
        discharge_cap[:, k] = np.where(plugged, sop_discharge, 0.0)
        with warnings.catch_warnings():  # a target out of reach from here: the environment charges flat out anyway
            warnings.simplefilter("ignore", UserWarning)
            limits = energy_limits(known, reachable_departure_energy_kwh(known, self.battery_params), "target", "MPC",
                                   charge_cap, discharge_cap)
        arrived_per_eva = np.bincount(fleet.eva_index[self.arrived], minlength=n_eva).astype(float)
        count = expected_arrivals(stats, arrived_per_eva, k)
        if not expect_arrivals:
            count = np.zeros_like(count)
        blocks = block_rows(stats, count, scenario.eta_charge, scenario.time.slot_hours)
        # Rows: the plugged EVs, the expected blocks, empty rows up to the problem's size; slots from
        # `first` on (those before k and after `first` are realised: zero caps, their load fixed).
        real, expected = np.flatnonzero(plugged), np.flatnonzero(count.reshape(-1) > 0)
        problem, n_rows, first = self.problem(real.size + expected.size, k)

        def rows(real_values, block_values):
            stacked = np.concatenate([real_values[real], block_values[expected]])
            padded = np.zeros((n_rows,) + stacked.shape[1:])
            padded[:stacked.shape[0]] = stacked
            return padded[:, first:] if padded.ndim == 2 else padded

        realised = np.zeros(scenario.time.n_slots)
        realised[:k] = realised_fleet_kw
        net_load = scenario.profiles.net_exogenous_kw() + realised
        # Realised slots are constants: their eq. (6) bounds are widened to what happened.
        past = np.arange(scenario.time.n_slots) < k
        plan = PlanData(
            start_energy_kwh=rows(limits.arrival_energy_kwh, blocks.start_energy_kwh),
            min_energy_kwh=rows(known.fleet.soc_min * fleet.capacity_kwh, blocks.min_energy_kwh),
            max_energy_kwh=rows(known.fleet.soc_max * fleet.capacity_kwh, blocks.max_energy_kwh),
            charge_cap_kw=rows(charge_cap, blocks.charge_cap_kw),
            discharge_cap_kw=rows(discharge_cap, blocks.discharge_cap_kw),
            delta_low_kwh=rows(limits.delta_low_kwh, blocks.delta_low_kwh),
            delta_high_kwh=rows(limits.delta_high_kwh, blocks.delta_high_kwh),
            net_exogenous_kw=net_load[first:],
            grid_min_kw=np.where(past, np.minimum(net_load, scenario.grid.tie_line_min_kw),
                                 scenario.grid.tie_line_min_kw)[first:],
            grid_max_kw=np.where(past, np.maximum(net_load, scenario.grid.transformer_limit_kw),
                                 scenario.grid.transformer_limit_kw)[first:],
            tariff_per_kwh=scenario.profiles.tariff_per_kwh[first:],
            psi_per_kw=scenario.costs.psi_per_kw,
            alpha_per_kw2=scenario.costs.alpha_per_kw2,
            degradation_price=self.degradation_price,
            fixed_load_kw=net_load[:first],
        )
        power, _, _, elapsed, _ = problem.solve_plan(plan, scenario.seed)
        self.solve_time_s += elapsed
        self.last_plan_kw, self.last_block_rows = power, expected.size  # rows: plugged EVs, blocks, padding
        return np.bincount(fleet.eva_index[real], weights=power[:real.size, k - first], minlength=n_eva)


def day_fleet_statistics(scenario: Scenario, fleet_config):
    """The session statistics an aggregator knows of the day's fleet: the day distribution's own
    (scenario.profiles.source["fleet"]: the clipped normals of arrival, departure and arrival SOC, the
    target range, the mean capacity and charger, the share without V2G) when the day came from it,
    else config.fleet's; the enrolled population per EVA is the day's (its contracts), never its sessions."""
    from v2g_ros.core.config import ClippedNormal, UniformRange

    enrolled = tuple(int(n) for n in np.bincount(scenario.fleet.eva_index, minlength=scenario.n_eva))
    drawn = scenario.profiles.source.get("fleet") if isinstance(scenario.profiles.source, dict) else None
    if not drawn:
        return dataclasses.replace(fleet_config, eva_sizes=enrolled, n_ev=scenario.fleet.n_ev)
    charger_kw = float(drawn["charger_kw_mean"])
    return dataclasses.replace(
        fleet_config, n_ev=scenario.fleet.n_ev, eva_sizes=enrolled, capacity_kwh=float(drawn["capacity_kwh_mean"]),
        p_charge_max_kw=charger_kw, p_discharge_max_kw=charger_kw * (1.0 - float(drawn["no_v2g_share"])),
        arrival_hour=ClippedNormal(**drawn["arrival_hour"]), departure_hour=ClippedNormal(**drawn["departure_hour"]),
        soc_arrival=ClippedNormal(**drawn["soc_arrival"]), soc_departure_target=UniformRange(**drawn["soc_departure_target"]))


def _calibration_fleet(fleet_config, scenario: Scenario) -> Fleet:
    """A fleet drawn from the config's statistics on the day's axis (for the F3 surrogate's price)."""
    return sample_fleet(SimpleNamespace(fleet=fleet_config, time=scenario.time), CALIBRATION_SEED)


@dataclass(frozen=True)
class MpcStrategy:
    """MPC as an evaluation strategy (picklable: config and battery parameters only).

    degradation_price: the F3 surrogate's $ per discharged kWh; None = calibrated from the statistics.
    """

    config: object
    battery_params: battery.BatteryParams
    degradation_price: float | None = None

    def __call__(self, scenario: Scenario):
        from v2g_ros.core.evaluation import run_power_day

        planner = MpcPlanner(scenario, day_fleet_statistics(scenario, self.config.fleet), self.battery_params,
                             self.degradation_price)

        day = run_power_day(scenario, self.config, planner.propose_for_env)
        day.solve_time_s = planner.solve_time_s
        return day

"""BL2-BL4 and the perfect-foresight optimum as convex programs over the whole fleet's day (cvxpy).

One (N, K) variable per direction: grid-side charge p_ch >= 0 and discharge p_dis >= 0, p = p_ch - p_dis,
so the battery energy stays linear: e[n, k+1] = e[n, k] + (eta_c p_ch - p_dis / eta_d) dt (the
efficiency convention of v2g_ros.core.scenario). Both are capped by the charger and are zero outside
the plugged window; the battery SOP (Appendix B) enters as a linear constraint for its SOC-based part
(sop_headroom_fractions) and as a post-solve check with re-solves for the rest (solve_strategy).
Constraints, for every strategy:
  - SOC bounds while plugged in and the departure requirement (v2g_ros.core.baselines.requirements);
  - eq. (6): tie_line_min <= P^k <= S cos(phi), P^k = P_base - P_pv - P_wt + sum_n p (eq. 11).
Objectives:
  BL2  min sigma^2 (eq. 12), charge only, until full      (QP, Clarabel)
  BL3  min sigma^2, charge and discharge, until full      (QP, Clarabel)
  BL4  min F2 = sum_k c^k P_EVA^k dt (eq. 3), to target  (LP, HiGHS)
  OPT  min F1 + F2 + F3~ (eqs. 1-4), to target            (QP, Clarabel), where F3~ is a convex
       surrogate of the SOH term: a linear price on the discharged (grid-side) energy, calibrated by
       finite differences of the battery model (degradation_cost_per_discharged_kwh). The true F3 of
       the solution is computed afterwards through the battery model by v2g_ros.core.evaluation.
Split p = p_ch - p_dis: charging and discharging in the same slot would "burn" energy. A tie-breaking
price on throughput (about 1e-5 of the day's objective) makes the solvers pick, among (near-)optimal
schedules, one without pointless cycling. Every solution is checked: netting a remaining overlap
changes an EV's energy by overlap * (1/eta_d - eta_c) dt per slot. Above ENERGY_TOLERANCE_KWH the
optimum really wanted to burn energy (a variance objective can, when EVs are full in a valley); the
day is re-solved with the tie-break raised tenfold, up to 1e-2 of the objective (TIE_BREAK_FRACTIONS,
the fraction used is reported), then StrategyError.

Each problem is compiled once per (strategy, fleet size) with cvxpy Parameters (DPP) and re-solved per
day with new values (v2g_ros.core.baselines.requirements builds them). A problem's rows are EVs; the
MPC (v2g_ros.core.baselines.mpc) adds rows for blocks of expected EVs and fills PlanData itself. Re-solves reuse the solver's
workspace (cvxpy warm_start: Clarabel updates its data in place, HiGHS starts from the last solution);
that leaves a trace of the previous days in the result at the solvers' tolerance (~1e-4 kW per EV on
the default day). reset_solver_history() makes the next solve of every problem start from scratch:
the evaluation calls it at the start of each block of days, so a day's schedule depends only on the
days before it in its block, whichever process solves the block.
"""

from __future__ import annotations

import time
from collections import OrderedDict
from dataclasses import dataclass, field

import cvxpy as cp
import numpy as np

from v2g_ros.core import battery, objective
from v2g_ros.core.baselines.requirements import (
    StrategyError,
    UnreachableTarget,
    energy_limits,
    grid_side_power_limits_kw,
    power_caps_kw,
)
from v2g_ros.core.baselines.uncontrolled import reachable_departure_energy_kwh, simulate_full_power_charging
from v2g_ros.core.scenario import Scenario

# Tolerances of the post-solve checks: interior-point solutions meet constraints to ~1e-8 relative.
ENERGY_TOLERANCE_KWH = 1e-3
POWER_TOLERANCE_KW = 1e-3
# Tie-breaking throughput price: the day's energy need at it costs this fraction of the day's objective
# (estimated before solving). The first is below anything that matters yet above the solvers'
# tolerances; the next ones are tried only when a day's optimum really wants to "burn" energy.
TIE_BREAK_FRACTIONS = (1e-5, 1e-4, 1e-3, 1e-2)
# Variance objectives are in (kW / VARIANCE_SCALE_KW)^2: O(1-10) on the default day.
VARIANCE_SCALE_KW = 100.0
# SOC swing of the extra discharge/recharge cycle that prices the degradation surrogate.
CALIBRATION_SWING_SOC = 0.2
# Per-solver options: HiGHS's interior point (with crossover to a vertex) is ~10x faster than its dual
# simplex here.
SOLVER_OPTIONS = {cp.HIGHS: {"highs_options": {"solver": "ipm"}}}


@dataclass(frozen=True)
class StrategySpec:
    name: str
    kind: str  # "variance", "cost" or "optimum"
    allow_discharge: bool
    departure_rule: str  # see requirements.DEPARTURE_RULES
    solver: str


STRATEGY_SPECS = {
    "BL2": StrategySpec("BL2", "variance", allow_discharge=False, departure_rule="full", solver=cp.CLARABEL),
    "BL3": StrategySpec("BL3", "variance", allow_discharge=True, departure_rule="full", solver=cp.CLARABEL),
    "BL4": StrategySpec("BL4", "cost", allow_discharge=True, departure_rule="target", solver=cp.HIGHS),
    "OPT": StrategySpec("OPT", "optimum", allow_discharge=True, departure_rule="target", solver=cp.CLARABEL),
}


@dataclass
class BaselineSolution:
    strategy: str
    power_kw: np.ndarray  # (N, K) grid-side, positive = charging
    objective_value: float  # in the problem's own units (see FleetProblem)
    solver_status: str
    solve_time_s: float
    unreachable: list[UnreachableTarget] = field(default_factory=list)
    sop_iterations: int = 1
    degradation_price_per_kwh: float = float("nan")  # OPT only: the surrogate's $ per discharged kWh
    tie_break_fraction: float = float("nan")  # throughput tie-break used, as a fraction of the objective


@dataclass
class PlanData:
    """The numbers of one solve, per row (an EV, or a block of expected EVs) and slot.

    Energies are relative to start_energy_kwh, each row's energy at boundary 0 of the plan (the
    arrival energy for the offline strategies); delta_* bound the energy change at boundaries 1..K.
    """

    start_energy_kwh: np.ndarray  # (R,)
    min_energy_kwh: np.ndarray  # (R,) soc_min Q: floor of the discharge SOP headroom
    max_energy_kwh: np.ndarray  # (R,) soc_max Q: ceiling of the charge SOP headroom
    charge_cap_kw: np.ndarray  # (R, K)
    discharge_cap_kw: np.ndarray  # (R, K)
    delta_low_kwh: np.ndarray  # (R, K)
    delta_high_kwh: np.ndarray  # (R, K)
    net_exogenous_kw: np.ndarray  # (K,) the grid load without the rows' power
    grid_min_kw: np.ndarray  # (K,) eq. (6) per slot
    grid_max_kw: np.ndarray  # (K,)
    tariff_per_kwh: np.ndarray  # (K,)
    psi_per_kw: float
    alpha_per_kw2: float
    degradation_price: float = 0.0
    fixed_load_kw: np.ndarray = field(default_factory=lambda: np.zeros(0))  # grid load of the day's slots before the plan's

    @classmethod
    def of_day(cls, scenario: Scenario, charge_cap_kw: np.ndarray, discharge_cap_kw: np.ndarray,
               delta_low_kwh: np.ndarray, delta_high_kwh: np.ndarray, degradation_price: float = 0.0) -> "PlanData":
        """The whole day from the arrivals on: the offline strategies' plan."""
        fleet, n_slots = scenario.fleet, scenario.time.n_slots
        return cls(
            start_energy_kwh=fleet.soc_arrival * fleet.capacity_kwh,
            min_energy_kwh=fleet.soc_min * fleet.capacity_kwh,
            max_energy_kwh=fleet.soc_max * fleet.capacity_kwh,
            charge_cap_kw=charge_cap_kw, discharge_cap_kw=discharge_cap_kw,
            delta_low_kwh=delta_low_kwh, delta_high_kwh=delta_high_kwh,
            net_exogenous_kw=scenario.profiles.net_exogenous_kw(),
            grid_min_kw=np.full(n_slots, scenario.grid.tie_line_min_kw),
            grid_max_kw=np.full(n_slots, scenario.grid.transformer_limit_kw),
            tariff_per_kwh=scenario.profiles.tariff_per_kwh,
            psi_per_kw=scenario.costs.psi_per_kw, alpha_per_kw2=scenario.costs.alpha_per_kw2,
            degradation_price=degradation_price,
        )


class FleetProblem:
    """A compiled cvxpy problem of one strategy for R rows (EVs) and K slots; `solve` sets a day's parameters.

    n_fixed_slots > 0 (the MPC, late in the day): the day has n_fixed_slots more slots before the
    plan's K, whose grid load (PlanData.fixed_load_kw) enters sigma^2 and f1's mean as constants.
    """

    def __init__(self, spec: StrategySpec, n_ev: int, n_slots: int, eta_charge: float, eta_discharge: float,
                 dt_h: float, load_scale_kw: float, alpha_per_kw2: float,
                 headroom_fraction: tuple[np.ndarray, np.ndarray], n_fixed_slots: int = 0):
        self.spec = spec
        self.shape = (n_ev, n_slots)
        self.eta_charge, self.eta_discharge, self.dt_h = eta_charge, eta_discharge, dt_h
        shape = self.shape
        self.charge = cp.Variable(shape, nonneg=True, name="p_charge_kw")
        self.charge_cap = cp.Parameter(shape, nonneg=True, name="charge_cap_kw")
        self.delta_low = cp.Parameter(shape, name="delta_low_kwh")
        self.delta_high = cp.Parameter(shape, name="delta_high_kwh")
        self.net_exogenous = cp.Parameter(n_slots, name="net_exogenous_kw")
        self.grid_min = cp.Parameter(n_slots, name="grid_min_kw")
        self.grid_max = cp.Parameter(n_slots, name="grid_max_kw")
        energy_rate = eta_charge * self.charge
        net_power = self.charge
        constraints = [self.charge <= self.charge_cap]
        if spec.allow_discharge:
            self.discharge = cp.Variable(shape, nonneg=True, name="p_discharge_kw")
            self.discharge_cap = cp.Parameter(shape, nonneg=True, name="discharge_cap_kw")
            energy_rate = energy_rate - self.discharge / eta_discharge
            net_power = net_power - self.discharge
            constraints.append(self.discharge <= self.discharge_cap)
            self.discharge_rho_headroom = cp.Parameter(shape, name="discharge_rho_headroom_kwh")
        else:
            self.discharge = None
        delta_energy = cp.cumsum(energy_rate, axis=1) * dt_h
        # Energy at the start of each slot relative to arrival: 0 for slot 0, then delta_energy.
        delta_start = cp.hstack([np.zeros((n_ev, 1)), delta_energy[:, :-1]]) if n_slots > 1 else np.zeros((n_ev, 1))
        # SOC-based SOP (Appendix B) as a linear inner bound: the battery-side energy of a slot is at
        # most rho times the headroom to soc_max (charging) / soc_min (discharging) at its start.
        # rho depends only on the fleet's packs (capacity, SOC bounds, battery params), fixed for a
        # config: a constant of the compiled problem (an (N, K) Parameter times a variable would make
        # cvxpy build a tensor quadratic in N K).
        self.charge_rho, self.discharge_rho = (np.broadcast_to(rho[:, None], shape).copy() for rho in headroom_fraction)
        self.charge_rho_headroom = cp.Parameter(shape, name="charge_rho_headroom_kwh")
        constraints.append(eta_charge * dt_h * self.charge
                           <= self.charge_rho_headroom - cp.multiply(self.charge_rho, delta_start))
        if spec.allow_discharge:
            constraints.append(dt_h / eta_discharge * self.discharge
                               <= self.discharge_rho_headroom + cp.multiply(self.discharge_rho, delta_start))
        # The fleet's power per slot as its own variable: objectives on it stay K-sized (a quadratic of
        # sum_n p directly would hand the solver a dense (N K)^2 Hessian).
        # Likewise the fleet's charge and discharge per slot: the priced sums over every EV (throughput,
        # discharged energy) then touch 2 K variables, not 2 N K (a dense row slows the factorisation).
        self.fleet_power = cp.Variable(n_slots, name="fleet_power_kw")
        fleet_charge = cp.Variable(n_slots, name="fleet_charge_kw")
        constraints.append(fleet_charge == cp.sum(self.charge, axis=0))
        fleet_throughput = fleet_charge
        if spec.allow_discharge:
            fleet_discharge = cp.Variable(n_slots, name="fleet_discharge_kw")
            constraints.append(fleet_discharge == cp.sum(self.discharge, axis=0))
            constraints.append(self.fleet_power == fleet_charge - fleet_discharge)
            fleet_throughput = fleet_charge + fleet_discharge
        else:
            constraints.append(self.fleet_power == fleet_charge)
        grid = self.net_exogenous + self.fleet_power
        constraints += [
            delta_energy >= self.delta_low,
            delta_energy <= self.delta_high,
            grid >= self.grid_min,
            grid <= self.grid_max,
        ]
        # Variance in (kW / load_scale)^2 keeps the QP well scaled; objective_value undoes it. The
        # centred load is a variable of its own so the quadratic term holds no Parameter.
        day_slots = n_fixed_slots + n_slots
        if n_fixed_slots:
            self.fixed_load = cp.Parameter(n_fixed_slots, name="fixed_load_kw")
            day_grid = cp.hstack([self.fixed_load, grid])
        else:
            self.fixed_load, day_grid = None, grid
        centred = cp.Variable(day_slots, name="centred_grid_load")
        constraints.append(centred == (day_grid - cp.sum(day_grid) / day_slots) / load_scale_kw)
        variance_scaled = cp.sum_squares(centred) / day_slots
        self.variance_unit = load_scale_kw ** 2
        self.tie_break_price = cp.Parameter(nonneg=True, name="tie_break_per_kwh")
        tie_break = self.tie_break_price * dt_h * cp.sum(fleet_throughput)
        quadratic = 0.0
        linear = tie_break
        if spec.kind == "variance":
            quadratic = variance_scaled
            expression = variance_scaled
        elif spec.kind == "cost":
            self.tariff = cp.Parameter(n_slots, name="tariff_per_kwh")
            expression = dt_h * (self.tariff @ self.fleet_power)
            linear = linear + expression
        elif spec.kind == "optimum":
            self.tariff = cp.Parameter(n_slots, name="tariff_per_kwh")
            self.psi = cp.Parameter(name="psi_per_kw")
            self.degradation_price = cp.Parameter(nonneg=True, name="degradation_per_kwh")
            # alpha multiplies an expression holding the net-load Parameter, so DPP needs it constant:
            # it is part of the cache key. alpha * sigma^2 in dollars = alpha * unit * scaled variance.
            quadratic = alpha_per_kw2 * self.variance_unit * variance_scaled
            priced = (
                self.psi * cp.sum(self.fleet_power) / day_slots
                + dt_h * (self.tariff @ self.fleet_power)
                + self.degradation_price * dt_h * cp.sum(fleet_discharge)
            )
            expression = quadratic + priced
            linear = linear + priced
        else:
            raise ValueError(f"unknown strategy kind {spec.kind!r}")
        self.objective_expression = expression
        # Parameters only in constraints: the objective's parameterised linear part is a scalar
        # variable pinned by an equality (cvxpy maps objective Parameters through a dense matrix of
        # all parameter entries x all variables: GiBs at 509 EVs, hundreds of GiB at 5,000).
        linear_cost = cp.Variable(name="parameterised_linear_cost")
        constraints.append(linear_cost == linear)
        self.problem = cp.Problem(cp.Minimize(quadratic + linear_cost), constraints)
        if not self.problem.is_dcp(dpp=True):
            raise AssertionError(f"{spec.name}: the formulation is not DPP")
        self.next_solve_fresh = True  # the first solve builds the solver's workspace anyway

    def solve(self, scenario: Scenario, charge_cap_kw: np.ndarray, discharge_cap_kw: np.ndarray,
              delta_low_kwh: np.ndarray, delta_high_kwh: np.ndarray, degradation_price: float = 0.0
              ) -> tuple[np.ndarray, float, str, float, float]:
        """Solve one day: (power_kw (N, K), objective value, status, solve time s, tie-break fraction used)."""
        plan = PlanData.of_day(scenario, charge_cap_kw, discharge_cap_kw, delta_low_kwh, delta_high_kwh, degradation_price)
        return self.solve_plan(plan, scenario.seed)

    def solve_plan(self, plan: PlanData, seed: int | None) -> tuple[np.ndarray, float, str, float, float]:
        """Solve with the numbers of `plan`: (power_kw (R, K), objective value, status, solve time s, tie-break fraction)."""
        start = plan.start_energy_kwh[:, None]
        self.charge_cap.value = plan.charge_cap_kw
        self.charge_rho_headroom.value = self.charge_rho * np.maximum(plan.max_energy_kwh[:, None] - start, 0.0)
        if self.discharge is not None:
            self.discharge_cap.value = plan.discharge_cap_kw
            self.discharge_rho_headroom.value = self.discharge_rho * np.maximum(start - plan.min_energy_kwh[:, None], 0.0)
        self.delta_low.value = plan.delta_low_kwh
        self.delta_high.value = plan.delta_high_kwh
        self.net_exogenous.value = plan.net_exogenous_kw
        self.grid_min.value = plan.grid_min_kw
        self.grid_max.value = plan.grid_max_kw
        if self.fixed_load is not None:
            self.fixed_load.value = plan.fixed_load_kw
        if self.spec.kind in ("cost", "optimum"):
            self.tariff.value = plan.tariff_per_kwh
        if self.spec.kind == "optimum":
            self.psi.value = plan.psi_per_kw
            self.degradation_price.value = plan.degradation_price
        elapsed = 0.0
        for fraction in TIE_BREAK_FRACTIONS:
            self.tie_break_price.value = fraction * self._tie_break_unit(plan)
            started = time.perf_counter()
            try:
                self.problem.solve(solver=self.spec.solver, warm_start=not self.next_solve_fresh,
                                   **SOLVER_OPTIONS.get(self.spec.solver, {}))
                self.next_solve_fresh = False
            except cp.error.SolverError as error:
                raise StrategyError(self.spec.name, seed, f"solver {self.spec.solver} failed: {error}") from error
            elapsed += time.perf_counter() - started
            status = self.problem.status
            if status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
                raise StrategyError(
                    self.spec.name, seed,
                    f"solver {self.spec.solver} returned status {status!r} (an infeasible day: check the "
                    f"transformer limit {float(np.max(plan.grid_max_kw))} kW, the tie-line minimum "
                    f"{float(np.min(plan.grid_min_kw))} kW and the EVs' departure requirements)",
                )
            charge = np.asarray(self.charge.value)
            discharge = np.asarray(self.discharge.value) if self.discharge is not None else np.zeros_like(charge)
            # Netting p = p_ch - p_dis leaves each slot's energy higher by overlap * (1/eta_d - eta_c) dt
            # than the optimiser's: harmless while the sum stays under the energy tolerance.
            overlap_kw = np.minimum(charge, discharge)
            netting_kwh = (float(np.max(overlap_kw.sum(axis=1), initial=0.0))
                           * (1.0 / self.eta_discharge - self.eta_charge) * self.dt_h)
            if netting_kwh <= ENERGY_TOLERANCE_KWH:
                break
        else:
            raise StrategyError(
                self.spec.name, seed,
                f"the solution charges and discharges one EV in the same slot (up to {overlap_kw.max():.4f} kW, "
                f"{netting_kwh:.4f} kWh over the day) even with a throughput price of {fraction:g} of the "
                "objective: the net-power battery model cannot represent it",
            )
        value = float(self.objective_expression.value)
        if self.spec.kind == "variance":
            value *= self.variance_unit
        return charge - discharge, value, status, elapsed, fraction


    def _tie_break_unit(self, plan: PlanData) -> float:
        """An estimate of the day's objective per kWh of the rows' energy need (objective units)."""
        need_kwh = float(np.sum(np.maximum(plan.max_energy_kwh - plan.start_energy_kwh, 0.0))) + 1e-9
        variance_estimate = float(np.var(plan.net_exogenous_kw)) / self.variance_unit
        cost_estimate = float(np.mean(np.abs(plan.tariff_per_kwh))) * need_kwh
        if self.spec.kind == "variance":
            estimate = variance_estimate
        elif self.spec.kind == "cost":
            estimate = cost_estimate
        else:
            estimate = plan.alpha_per_kw2 * variance_estimate * self.variance_unit + cost_estimate
        estimate = estimate if estimate > 0 else 1.0
        return estimate / need_kwh


# The compiled problems, the least recently used dropped beyond MAX_CACHED_PROBLEMS: MPC compiles about a dozen
# per day for the day's SOP headroom (~0.35 GB at 509 EVs), so a process planning day after day of new fleets
# (DAgger's labels, held-out days) would otherwise grow by that each day; one year of one fleet needs a few.
_PROBLEM_CACHE: OrderedDict[tuple, FleetProblem] = OrderedDict()
MAX_CACHED_PROBLEMS = 32


def reset_solver_history() -> None:
    """Make the next solve of every compiled problem build a new solver workspace (no trace of earlier days)."""
    for problem in _PROBLEM_CACHE.values():
        problem.next_solve_fresh = True


def fleet_problem(spec: StrategySpec, scenario: Scenario, battery_params: battery.BatteryParams) -> FleetProblem:
    """The compiled problem for this strategy and the scenario's fleet (cached: DPP re-solves per day)."""
    return compiled_problem(spec, scenario, sop_headroom_fractions(scenario, battery_params))


def compiled_problem(spec: StrategySpec, scenario: Scenario, rho: tuple[np.ndarray, np.ndarray],
                     n_fixed_slots: int = 0) -> FleetProblem:
    """The compiled problem for one row per entry of rho (the rows' SOP headroom fractions) over the
    scenario's last K - n_fixed_slots slots, with its efficiencies and alpha (cached: DPP re-solves)."""
    n_rows = rho[0].shape[0]
    n_slots = scenario.time.n_slots - n_fixed_slots
    key = (spec.name, n_rows, n_slots, n_fixed_slots, scenario.eta_charge, scenario.eta_discharge,
           scenario.time.slot_hours, scenario.costs.alpha_per_kw2, rho[0].tobytes(), rho[1].tobytes())
    if key in _PROBLEM_CACHE:
        _PROBLEM_CACHE.move_to_end(key)
        return _PROBLEM_CACHE[key]
    _PROBLEM_CACHE[key] = FleetProblem(
        spec, n_rows, n_slots, scenario.eta_charge, scenario.eta_discharge, scenario.time.slot_hours,
        VARIANCE_SCALE_KW, scenario.costs.alpha_per_kw2, rho, n_fixed_slots,
    )
    if len(_PROBLEM_CACHE) > MAX_CACHED_PROBLEMS:
        _PROBLEM_CACHE.popitem(last=False)
    return _PROBLEM_CACHE[key]


def simulate_energy_kwh(scenario: Scenario, power_kw: np.ndarray) -> np.ndarray:
    """(N, K+1) energy boundaries of a schedule through battery.apply_power_kwh."""
    fleet = scenario.fleet
    energy = np.empty((fleet.n_ev, scenario.time.n_slots + 1))
    energy[:, 0] = fleet.soc_arrival * fleet.capacity_kwh
    for k in range(scenario.time.n_slots):
        energy[:, k + 1] = battery.apply_power_kwh(
            energy[:, k], power_kw[:, k], scenario.time.slot_hours, scenario.eta_charge, scenario.eta_discharge
        )
    return energy


def sop_caps_kw(scenario: Scenario, energy_kwh: np.ndarray, battery_params: battery.BatteryParams
                ) -> tuple[np.ndarray, np.ndarray]:
    """(N, K) grid-side charger-and-SOP limits at the SOC at the start of each slot, both >= 0."""
    return grid_side_power_limits_kw(scenario, energy_kwh[:, :-1] / scenario.fleet.capacity_kwh[:, None], battery_params)


def sop_headroom_fractions(scenario: Scenario, battery_params: battery.BatteryParams, n_points: int = 200
                           ) -> tuple[np.ndarray, np.ndarray]:
    """(N,) charge and discharge rho: the battery SOP's SOC-based part as a fraction of the energy headroom.

    For SOC s on a grid over [soc_min, soc_max], wherever the grid-side SOP is below the charger
    limit, rho = battery-side energy the SOP allows in one slot / headroom (soc_max - s or s - soc_min,
    times capacity). The minimum over s, capped at 1, makes "slot energy <= rho * headroom" a linear
    constraint that implies the SOP wherever its SOC-based limit is the binding one.
    """
    fleet = scenario.fleet
    dt_h = scenario.time.slot_hours
    fraction = np.linspace(0.0, 1.0, n_points + 2)[1:-1][None, :]
    soc = fleet.soc_min[:, None] + (fleet.soc_max - fleet.soc_min)[:, None] * fraction
    capacity = fleet.capacity_kwh[:, None]
    charge_kw, discharge_kw = grid_side_power_limits_kw(scenario, soc, battery_params)
    charge_ratio = scenario.eta_charge * charge_kw * dt_h / ((fleet.soc_max[:, None] - soc) * capacity)
    discharge_ratio = discharge_kw * dt_h / scenario.eta_discharge / ((soc - fleet.soc_min[:, None]) * capacity)
    charge_binding = charge_kw < fleet.p_charge_max_kw[:, None] - POWER_TOLERANCE_KW
    discharge_binding = discharge_kw < fleet.p_discharge_max_kw[:, None] - POWER_TOLERANCE_KW
    charge_rho = np.min(np.where(charge_binding, charge_ratio, 1.0), axis=1, initial=1.0)
    discharge_rho = np.min(np.where(discharge_binding, discharge_ratio, 1.0), axis=1, initial=1.0)
    return np.clip(charge_rho, 0.0, 1.0), np.clip(discharge_rho, 0.0, 1.0)


def degradation_cost_per_discharged_kwh(
    scenario: Scenario, battery_params: battery.BatteryParams | None = None, swing_soc: float = CALIBRATION_SWING_SOC
) -> float:
    """Marginal F3 (eq. 4) per grid-side kWh discharged, from the battery model by finite difference.

    Base: every EV's BL1 SOC trajectory. Perturbed: the same followed by one extra discharge of
    `swing_soc` and the recharge back (a V2G evening cycle). The fleet's F3 difference over the
    grid-side energy discharged, eta_d * swing_soc * Q, is the price of the optimum's surrogate.
    """
    params = battery_params if battery_params is not None else battery.BatteryParams()
    fleet = scenario.fleet
    _, energy = simulate_full_power_charging(scenario, params)
    soc = energy / fleet.capacity_kwh[:, None]
    last = soc[:, -1:]
    dip = np.maximum(last - swing_soc, fleet.soc_min[:, None])
    base = np.hstack([soc, last, last])
    perturbed = np.hstack([soc, dip, last])
    state = battery.initial_aging_state(fleet.n_ev, params)
    before = battery.saxena_soh_pct(state.soc_average, state.soc_swing, state.equivalent_full_cycles)
    dt_h = scenario.time.slot_hours
    soh_base, _ = battery.age_over_trajectory(base, state, params, dt_h)
    soh_perturbed, _ = battery.age_over_trajectory(perturbed, state, params, dt_h)
    extra_cost = float(
        np.sum(objective.degradation_cost(before, soh_perturbed, fleet.capacity_kwh, scenario.costs))
        - np.sum(objective.degradation_cost(before, soh_base, fleet.capacity_kwh, scenario.costs))
    )
    discharged_kwh = float(np.sum((last[:, 0] - dip[:, 0]) * fleet.capacity_kwh) * scenario.eta_discharge)
    return max(extra_cost / discharged_kwh, 0.0) if discharged_kwh > 0 else 0.0


def solve_strategy(
    name: str,
    scenario: Scenario,
    battery_params: battery.BatteryParams | None = None,
    degradation_price: float | None = None,
    max_sop_iterations: int = 4,
) -> BaselineSolution:
    """Solve one optimisation strategy (BL2, BL3, BL4, OPT) for one day.

    SOP (Appendix B) depends on SOC, which makes it non-convex as a constraint: the schedule is first
    solved with the charger caps, its trajectory checked against the SOP at each slot's starting SOC,
    and any slot that exceeds it re-solved with the cap lowered to that SOP (at most
    `max_sop_iterations` solves, then StrategyError).
    """
    if name not in STRATEGY_SPECS:
        raise KeyError(f"unknown optimisation strategy {name!r}; known: {sorted(STRATEGY_SPECS)}")
    spec = STRATEGY_SPECS[name]
    params = battery_params if battery_params is not None else battery.BatteryParams()
    if spec.kind == "optimum" and degradation_price is None:
        degradation_price = degradation_cost_per_discharged_kwh(scenario, params)
    reachable = reachable_departure_energy_kwh(scenario, params)
    charge_cap, discharge_cap = power_caps_kw(scenario)
    if not spec.allow_discharge:
        discharge_cap = np.zeros_like(discharge_cap)
    limits = energy_limits(scenario, reachable, spec.departure_rule, name, charge_cap, discharge_cap)
    problem = fleet_problem(spec, scenario, params)
    total_time = 0.0
    for iteration in range(1, max_sop_iterations + 1):
        power, value, status, elapsed, tie_break_fraction = problem.solve(
            scenario, charge_cap, discharge_cap, limits.delta_low_kwh, limits.delta_high_kwh, degradation_price or 0.0
        )
        total_time += elapsed
        energy = simulate_energy_kwh(scenario, power)
        sop_charge, sop_discharge = sop_caps_kw(scenario, energy, params)
        over_charge = power > sop_charge + POWER_TOLERANCE_KW
        over_discharge = -power > sop_discharge + POWER_TOLERANCE_KW
        if not (over_charge.any() or over_discharge.any()):
            price = degradation_price if degradation_price is not None else float("nan")
            return BaselineSolution(name, power, value, status, total_time, limits.unreachable, iteration, price,
                                    tie_break_fraction)
        charge_cap = np.where(over_charge, np.minimum(charge_cap, sop_charge), charge_cap)
        discharge_cap = np.where(over_discharge, np.minimum(discharge_cap, sop_discharge), discharge_cap)
    raise StrategyError(
        name, scenario.seed,
        f"the schedule still exceeds the battery SOP after {max_sop_iterations} re-solves "
        f"({int(over_charge.sum() + over_discharge.sum())} EV-slots)",
    )


def surrogate_objective(scenario: Scenario, power_kw: np.ndarray, degradation_price: float) -> float:
    """The optimum's objective, F1 + F2 + F3~ ($), of any schedule: for comparing strategies with OPT."""
    dt_h = scenario.time.slot_hours
    fleet_power = power_kw.sum(axis=0)
    grid = objective.grid_load_kw(scenario.profiles, fleet_power)
    f1 = objective.mean_net_load_kw(scenario.profiles, fleet_power)
    discharged_kwh = float(np.maximum(-power_kw, 0.0).sum() * dt_h)
    return float(
        scenario.costs.alpha_per_kw2 * objective.load_variance_kw2(grid)
        + scenario.costs.psi_per_kw * f1
        + objective.charging_cost(scenario.profiles.tariff_per_kwh, fleet_power, dt_h)
        + degradation_price * discharged_kwh
    )

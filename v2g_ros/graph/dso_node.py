"""dso_grid: owns simulated time and the grid model (eqs. 6, 11-13) and closes every slot.

Per slot k (docs/graph.md, "Lockstep"):
A. wait (slot_timeout_s) for every EVA's ledger EvStateArray(k) and, for k >= 1, its EvaState(k-1);
   close slot k-1: P^{k-1} = P_base - P_pv - P_wt + sum of the EVAs' delivered powers (core
   objective.grid_load_kw); at k = K publish DsoIndices (core objective.objective_terms) and
   GridState(PHASE_DAY_END);
B. publish GridState(k, PHASE_OPEN) with the last 24 grid loads; wait (slot_timeout_s) for every
   EVA's EvaSetpoint(k); project the proposals jointly onto the feasible set (core
   safety.project_eva_power: each EVA's interval from its ledger, and the shared transformer limit
   of eq. 6, which no single EVA can enforce) and publish GridState(k, PHASE_OPEN) again with
   eva_power_budget_kw = the projected powers and, per EVA, the setpoint it projected, whose it was
   (the agent's or its allocator's hold, whichever came first) and the violation flag: the single
   record each allocator reports in its EvaState(k). A missing proposal is NaN: the projection
   replaces it by the EVA's zero-power point (reported as the setpoint, sender "") and counts a
   violation.
Faults (docs/graph.md, "Faults"): the EVs a ledger marks unavailable, and every EV of an EVA whose
ledger is missing, are counted at their worst case (graph/feeder_meter.py): reserved out of the
projection's headroom and added to the slot's grid load. An EVA whose reports missed a phase's
timeout is lost: later phases close without waiting for it (its interval is [0, 0], its missing
setpoint no violation) until an authentic ledger of it comes again (of any slot: a lagging
allocator catching up is waited for again).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
from rclpy.node import Node
from v2g_interfaces.msg import DsoIndices, EvaSetpoint, EvaState, EvStateArray, GridState, NodeDiagnostics

from v2g_ros.core import objective
from v2g_ros.core.days import DayModel
from v2g_ros.core.time_axis import HISTORY_SLOTS
from v2g_ros.graph import slot_steps, topics
from v2g_ros.graph.feeder_meter import LostEvMeter
from v2g_ros.graph.lockstep import Diagnostics, SlotCollector, timer_state
from v2g_ros.graph.messages import diagnostics_message, ledger_arrays, now_ns
from v2g_ros.graph.signing import Trust
from v2g_ros.graph.validation import Rejection, validate_eva_setpoint, validate_eva_state

WALL_CLOCKS = ("lockstep", "wall")


class DsoGridNode(Node):
    def __init__(self, day: DayModel, slot_timeout_s: float, startup_timeout_s: float,
                 result_path: str = "", day_index: int = 0, slot_period_s: float = 0.0, clock: str = "lockstep",
                 time_scale: float = 1.0, trust: Trust | None = None, **node_options):
        super().__init__("dso_grid", **node_options)
        self.day, self.day_index = day, day_index
        self.trust = trust or Trust(None)
        # clock "wall": slot k opens at the opening of slot 0 + k dt / time_scale (real chargers run in
        # real time); a slot whose reports come late opens late, and the timeouts decide the rest.
        if clock not in WALL_CLOCKS:
            raise ValueError(f"dso_grid parameter clock: {clock!r} is not one of {', '.join(WALL_CLOCKS)}")
        self.wall_slot_s = day.dt_h * 3600.0 / time_scale if clock == "wall" else 0.0
        self.day_opened_at: float | None = None
        self.opened_after_s: list[float] = []  # each slot's opening, s after slot 0's (the day's result)
        self.waited_for_clock_s: list[float] = []  # each slot's wait for the wall clock (0 in lockstep)
        # Pacing only (0: as fast as the graph answers): a slot opens no sooner than this after the
        # previous opening, as a DSO on the clock would; what happens in a slot never depends on it.
        self.slot_period_s = slot_period_s
        self.last_opened_at: float | None = None
        self.slot_timeout_s, self.result_path = slot_timeout_s, result_path
        self.name = self.get_fully_qualified_name()
        fleet = day.scenario.fleet
        n_eva = day.n_eva
        self.hw_low = {g: -float(fleet.p_discharge_max_kw[fleet.eva_index == g].sum()) for g in range(n_eva)}
        self.hw_high = {g: float(fleet.p_charge_max_kw[fleet.eva_index == g].sum()) for g in range(n_eva)}
        self.diagnostics = Diagnostics(["slot_timeouts", "missing_eva_reports", "missing_setpoints",
                                        "violations"])
        self.timeslot = 0
        self.phase = "collect"  # collect (A), pace (waiting out slot_period_s), propose (B)
        self.ledgers = SlotCollector(range(n_eva))
        self.closings = SlotCollector(range(n_eva))
        self.proposals = SlotCollector(range(n_eva))
        self.ledgers.open(0)
        self.closings.open(-1)
        self.latest_ledger: dict[int, dict] = {}
        self.eva_power_kw = np.zeros((n_eva, day.n_slots))
        self.violations = np.zeros((n_eva, day.n_slots), dtype=bool)
        self.grid_load_kw = np.full(day.n_slots, np.nan)
        self.timed_out_slots: list[int] = []
        self.unavailable = [0] * n_eva  # most EVs an EVA reported unavailable in one slot
        self.meter = LostEvMeter(day)
        self.lost_evas: set[int] = set()  # missed a phase's timeout; not waited for until they report again
        self.lost_eva_slots = 0
        self.finished = False
        self.indices: dict | None = None

        lock = topics.LOCKSTEP_QOS
        self.grid_pub = self.create_publisher(GridState, topics.GRID_STATE, lock)
        self.indices_pub = self.create_publisher(DsoIndices, topics.DSO_INDICES, lock)
        self.day_end_publishers = (self.indices_pub,)  # graph.run keeps spinning until these are acknowledged
        self.diag_pub = self.create_publisher(NodeDiagnostics, topics.DIAGNOSTICS, topics.ROUND_WRITER_QOS)
        reader = topics.LOCKSTEP_READER_QOS
        for g in range(n_eva):
            # Each callback knows the EVA of its topic: a message claiming another EVA is rejected.
            self.create_subscription(EvStateArray, topics.eva_ledger(g), lambda m, g=g: self.on_ledger(m, g), reader)
            self.create_subscription(EvaState, topics.eva_state(g), lambda m, g=g: self.on_eva_state(m, g), reader)
            self.create_subscription(EvaSetpoint, topics.eva_setpoint(g), lambda m, g=g: self.on_setpoint(m, g), reader)
        # The first slot waits for every process to start (torch import, discovery): a longer timeout.
        self.timer = self.create_timer(startup_timeout_s, self.on_timeout)
        self.pace_timer = self.create_timer(max(slot_period_s, 1e-3), self.on_pace)
        self.pace_timer.cancel()

    # ---- phase A -----------------------------------------------------------------------------
    def reject(self, rejection: Rejection, msg) -> None:
        if self.diagnostics.count(rejection):
            self.get_logger().warning(f"slot {self.timeslot}: rejected {type(msg).__name__} from {msg.sender!r} "
                                      f"(timeslot {msg.timeslot}): {rejection.value}; further ones only counted")

    def on_ledger(self, msg: EvStateArray, eva_id: int) -> None:
        rejection = (Rejection.WRONG_EVA if msg.eva_id != eva_id else
                     Rejection.UNKNOWN_SENDER if msg.sender != topics.allocator_name(eva_id) else None)
        rejection = rejection or self.trust.check(msg, msg.sender, self.diagnostics)
        if rejection is None:
            # An authentic ledger, also of a slot already closed: the allocator is back (a link that
            # came up again) and catching up, so it is waited for again and the timeouts decide.
            self.lost_evas.discard(msg.eva_id)
        rejection = rejection or self.ledgers.offer(msg.eva_id, msg.timeslot, msg)
        if rejection is not None:
            self.reject(rejection, msg)
            return
        self.latest_ledger[msg.eva_id] = ledger_arrays(msg)
        self.try_close()

    def on_eva_state(self, msg: EvaState, eva_id: int) -> None:
        rejection = (Rejection.WRONG_EVA if msg.eva_id != eva_id else
                     Rejection.UNKNOWN_SENDER if msg.sender != topics.allocator_name(eva_id) else None)
        rejection = rejection or validate_eva_state(msg, self.day.n_eva, self.hw_low, self.hw_high)
        rejection = rejection or self.trust.check(msg, msg.sender, self.diagnostics)
        rejection = rejection or self.closings.offer(msg.eva_id, msg.timeslot, msg)
        if rejection is not None:
            self.reject(rejection, msg)
            return
        self.unavailable[msg.eva_id] = max(self.unavailable[msg.eva_id], msg.n_unavailable)
        self.try_close()

    def try_close(self, timed_out: bool = False) -> None:
        if self.phase != "collect":
            return
        if not timed_out and not (self.all_in(self.ledgers) and (self.timeslot == 0 or self.all_in(self.closings))):
            return
        k = self.timeslot
        self.ledgers.close()
        self.closings.close()
        if timed_out:
            missing = sorted(set(self.ledgers.missing()) | set(self.closings.missing() if k else []))
            self.diagnostics.count("slot_timeouts")
            self.diagnostics.count("missing_eva_reports", len(missing))
            self.timed_out_slots.append(k)
            self.lost_evas.update(missing)
            self.get_logger().warning(f"slot {k}: no report from EVAs {missing} in time; closing without them "
                                      "(not waited for until they report again)")
        if k >= 1:
            for g, msg in self.closings.received.items():
                self.eva_power_kw[g, k - 1] = msg.power_kw
            self.grid_load_kw[k - 1] = objective.grid_load_kw(
                self.day.scenario.profiles, self.eva_power_kw.sum(axis=0) + self.meter.unmetered_kw)[k - 1]
        if k >= self.day.n_slots:
            self.end_day()
            return
        wait_s = 0.0 if self.last_opened_at is None else self.last_opened_at + self.slot_period_s - time.monotonic()
        clock_wait_s = 0.0
        if self.day_opened_at is not None and self.wall_slot_s:
            clock_wait_s = max(0.0, self.day_opened_at + k * self.wall_slot_s - time.monotonic())
        self.waited_for_clock_s.append(clock_wait_s)
        wait_s = max(wait_s, clock_wait_s)
        if wait_s > 0.0:
            self.phase = "pace"
            self.timer.cancel()
            self.pace_timer.timer_period_ns = int(wait_s * 1e9)
            self.pace_timer.reset()
            return
        self.open_slot(k)

    def on_pace(self) -> None:
        self.pace_timer.cancel()
        if self.phase == "pace":
            self.open_slot(self.timeslot)

    def open_slot(self, k: int) -> None:
        self.phase = "propose"
        self.last_opened_at = time.monotonic()
        if k == 0:
            self.day_opened_at = self.last_opened_at
        self.opened_after_s.append(self.last_opened_at - self.day_opened_at)
        self.proposals.open(k)
        self.publish_grid(k, GridState.PHASE_OPEN, [])
        self.publish_diagnostics(k)
        self.restart_timer()

    # ---- phase B -----------------------------------------------------------------------------
    def on_setpoint(self, msg: EvaSetpoint, eva_id: int) -> None:
        rejection = (Rejection.UNKNOWN_SENDER
                     if msg.sender not in (topics.agent_name(eva_id), topics.allocator_name(eva_id)) else None)
        rejection = rejection or validate_eva_setpoint(msg, eva_id, self.hw_low[eva_id], self.hw_high[eva_id])
        rejection = rejection or self.trust.check(msg, msg.sender, self.diagnostics)
        rejection = rejection or self.proposals.offer(msg.eva_id, msg.timeslot, msg)
        if rejection is not None:
            self.reject(rejection, msg)
            return
        if self.all_in(self.proposals):
            self.project()

    def all_in(self, collector: SlotCollector) -> bool:
        """Every EVA not lost has replied for the collector's slot."""
        return set(collector.missing()) <= self.lost_evas

    def project(self, timed_out: bool = False) -> None:
        if self.phase != "propose":
            return
        k, n_eva = self.timeslot, self.day.n_eva
        self.proposals.close()
        if timed_out:
            self.diagnostics.count("slot_timeouts")
            self.diagnostics.count("missing_setpoints", len(self.proposals.missing()))
            self.timed_out_slots.append(k)
        proposed = np.full(n_eva, np.nan)
        proposed[sorted(self.lost_evas - self.proposals.received.keys())] = 0.0  # [0, 0]: nothing to violate
        self.lost_eva_slots += len(self.lost_evas)
        senders = [""] * n_eva
        for g, msg in self.proposals.received.items():
            proposed[g], senders[g] = msg.power_kw, msg.sender
        low, high = np.zeros(n_eva), np.zeros(n_eva)
        lost_evs = []
        for g in range(n_eva):
            ledger = self.latest_ledger.get(g)
            if ledger is not None and g in self.ledgers.received:
                aggregate = slot_steps.eva_aggregate(self.day, ledger)
                low[g], high[g] = aggregate.feasible_low_kw, aggregate.feasible_high_kw
                self.meter.observe(ledger)
                lost_evs += ledger["ev_id"][~ledger["available"].astype(bool)].tolist()
            else:  # no ledger of this slot: none of the EVA's EVs is metered
                lost_evs += self.day.scenario.fleet.ev_id[self.day.ev_index_of_eva(g)].tolist()
        reserved_kw = self.meter.reserve(k, lost_evs)
        projection = slot_steps.project_eva_power(self.day, k, proposed, low, high, reserved_kw)
        violation = projection.raw_violation[0]
        self.violations[:, k] = violation
        self.diagnostics.count("violations", int(violation.sum()))
        # A missing proposal stands as the EVA's zero-power point (core safety.project_eva_power).
        self.publish_grid(k, GridState.PHASE_OPEN, projection.power_kw[0].tolist(),
                          projection.judged_kw[0].tolist(), senders, violation.tolist())
        self.timeslot = k + 1
        self.phase = "collect"
        self.ledgers.open(k + 1)
        self.closings.open(k)
        self.restart_timer()

    def restart_timer(self) -> None:
        """Restart the phase wait; the startup period gives way to the slot period."""
        self.timer.cancel()
        self.timer.timer_period_ns = int(self.slot_timeout_s * 1e9)
        self.timer.reset()

    def on_timeout(self) -> None:
        self.timer.cancel()
        if self.finished:
            return
        if self.phase == "collect":
            self.try_close(timed_out=True)
        else:
            self.project(timed_out=True)

    def describe(self) -> str:
        """The lockstep state in one line (run.py prints it on SIGUSR2, for stall reports)."""
        return (f"slot {self.timeslot} phase {self.phase}; ledgers missing {self.ledgers.missing()}, "
                f"closings missing {self.closings.missing()}, setpoints missing {self.proposals.missing()}; "
                f"timer {timer_state(self.timer)}; finished {self.finished}")

    # ---- publishing --------------------------------------------------------------------------
    def history_kw(self, k: int) -> np.ndarray:
        """P^{k-23..k}, oldest first, as the agents observe it (core env.py, observation item 1): the 23
        realised loads before slot k and, for slot k, the exogenous load P_base - P_pv - P_wt."""
        realised = np.concatenate([self.day.scenario.profiles.history_grid_load_kw, self.grid_load_kw[:k]])
        if k >= self.day.n_slots:
            return realised[-HISTORY_SLOTS:]
        exogenous = self.day.scenario.profiles.net_exogenous_kw()[k]
        return np.concatenate([realised[-(HISTORY_SLOTS - 1):], [exogenous]])

    def publish_grid(self, k: int, phase: int, budget: list[float], setpoint: list[float] = (),
                     sender: list[str] = (), violation: list[bool] = ()) -> None:
        """GridState(k); the per-EVA arrays are empty unless this is the slot's budget."""
        profiles, grid = self.day.scenario.profiles, self.day.scenario.grid
        slot = min(k, self.day.n_slots - 1)
        msg = GridState()
        msg.timeslot, msg.stamp_ns, msg.sender, msg.day, msg.phase = k, now_ns(), self.name, self.day_index, phase
        msg.grid_load_history_kw = self.history_kw(k).tolist()
        msg.base_load_kw = float(profiles.base_load_kw[slot])
        msg.pv_kw = float(profiles.pv_kw[slot])
        msg.wind_kw = float(profiles.wind_kw[slot])
        msg.tariff_per_kwh = float(profiles.tariff_per_kwh[slot])
        msg.load_variance_kw2 = float(objective.load_variance_kw2(self.grid_load_kw[:k])) if k else 0.0
        msg.transformer_headroom_kw = float(grid.transformer_limit_kw - profiles.net_exogenous_kw()[slot])
        msg.eva_power_budget_kw = budget
        msg.eva_setpoint_kw, msg.eva_setpoint_sender, msg.eva_violation = list(setpoint), list(sender), list(violation)
        self.trust.sign(msg)
        self.grid_pub.publish(msg)

    def publish_diagnostics(self, timeslot: int) -> None:
        rejected = self.diagnostics.rejected_total
        self.diag_pub.publish(diagnostics_message(
            timeslot, self.name, bool(rejected or self.timed_out_slots),
            f"{len(self.timed_out_slots)} slot phases timed out, {rejected} messages rejected", self.diagnostics))

    def end_day(self) -> None:
        day = self.day
        fleet = day.scenario.fleet
        soh_after = day.initial_soh_pct.copy()
        for g, ledger in self.latest_ledger.items():
            index = day.ev_index_of_eva(g)
            position = {int(e): n for n, e in enumerate(fleet.ev_id[index])}
            # Only EVs still reporting count: an unavailable EV's last SOH is not its end-of-day SOH.
            for ev_id, soh, available in zip(ledger["ev_id"], ledger["soh_pct"], ledger["available"]):
                if available and int(ev_id) in position and soh > 0:
                    soh_after[index[position[int(ev_id)]]] = soh
        unmetered_kw = self.meter.unmetered_kw
        terms = objective.objective_terms(day.scenario.profiles, self.eva_power_kw, day.initial_soh_pct,
                                          soh_after, fleet.capacity_kwh, fleet.eva_index, day.scenario.costs,
                                          day.dt_h, unmetered_kw)
        load = terms.grid_load_kw
        limit = day.scenario.grid.transformer_limit_kw
        msg = DsoIndices()
        msg.timeslot, msg.stamp_ns, msg.sender, msg.day = day.n_slots, now_ns(), self.name, self.day_index
        msg.load_variance_kw2 = float(terms.sigma2)
        msg.mean_net_load_kw = float(terms.f1)
        msg.f1_grid_cost = float(terms.F1)
        msg.f2_charging_cost = float(terms.F2)
        msg.f3_degradation_cost = float(terms.F3)
        msg.total_cost = float(terms.total)
        msg.peak_load_kw = float(load.max())
        msg.overload_kwh = float(np.sum(np.maximum(load - limit, 0.0)) * day.dt_h)
        msg.renewable_absorbed_kwh = objective.renewable_absorbed_kwh(
            day.scenario.profiles, self.eva_power_kw.sum(axis=0) + unmetered_kw, day.dt_h)
        msg.violations = int(self.violations.sum())
        msg.eva_charging_cost = [float(v) for v in terms.F2_per_eva]
        msg.eva_degradation_cost = [float(v) for v in terms.F3_per_eva]
        msg.eva_energy_kwh = [float(v) for v in self.eva_power_kw.sum(axis=1) * day.dt_h]
        msg.eva_violations = [int(v) for v in self.violations.sum(axis=1)]
        self.trust.sign(msg)
        self.indices_pub.publish(msg)
        self.publish_grid(day.n_slots, GridState.PHASE_DAY_END, [])
        self.indices = {
            "load_variance_kw2": msg.load_variance_kw2, "mean_net_load_kw": msg.mean_net_load_kw,
            "F1": msg.f1_grid_cost, "F2": msg.f2_charging_cost, "F3": msg.f3_degradation_cost,
            "total_cost": msg.total_cost, "peak_load_kw": msg.peak_load_kw, "overload_kwh": msg.overload_kwh,
            "renewable_absorbed_kwh": msg.renewable_absorbed_kwh,
            "violations": msg.violations, "eva_charging_cost": list(msg.eva_charging_cost),
            "eva_degradation_cost": list(msg.eva_degradation_cost), "eva_energy_kwh": list(msg.eva_energy_kwh),
            "eva_violations": list(msg.eva_violations), "timed_out_slots": self.timed_out_slots,
            "eva_unavailable_evs": self.unavailable, "slot_opened_after_s": self.opened_after_s,
            "slot_waited_for_clock_s": self.waited_for_clock_s,
            # The uncertainty of the feeder count (graph/feeder_meter.py): lost EVs at their worst case.
            "lost_ev_slots": self.meter.lost_ev_slots, "unmetered_energy_kwh": self.meter.unmetered_energy_kwh,
            "unmetered_kw": unmetered_kw.tolist(), "lost_eva_slots": self.lost_eva_slots,
            "eva_power_kw": self.eva_power_kw.tolist(), "grid_load_kw": load.tolist(),
            "counters": dict(zip(*self.diagnostics.as_lists())), "seed": int(day.scenario.seed or 0),
        }
        if self.result_path:
            Path(self.result_path).parent.mkdir(parents=True, exist_ok=True)
            Path(self.result_path).write_text(json.dumps(self.indices, indent=1))
        self.get_logger().info(f"day done: sigma2 {terms.sigma2:.1f} kW^2, F1 {terms.F1:.2f}, F2 {terms.F2:.2f}, "
                               f"F3 {terms.F3:.2f}, total {terms.total:.2f}")
        self.finished = True

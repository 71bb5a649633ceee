"""ocpp_gateway: chargers behind the EV contract (docs/chargers.md, docs/graph.md "The EV contract").

Each configured EV of an EVA is an OcppEvNode, an ev_battery EvBatteryNode (same name, topics,
setpoint checks, PoS proposals and votes on its true limits) whose battery is its charger: the EV's
station (ocpp central.CentralSystem, in an asyncio thread) reports the connector, the transaction
and its meter values, and the node turns a committed setpoint into the slot's SetChargingProfile
instead of applying it to a model. Per slot k of an EV:
- in a transaction: the setpoint, clipped to the EV's SOP and SOC headroom, goes out as a
  TxProfile (clipped to charging on 2.0.1 / 1.6); the first plausible meter report after it closes slot k:
  the power applied is the energy registers' step over the slot, the energy at boundary k+1 the
  reported SoC x capacity (without SoC: the battery model's step on that power, counted as
  soc_from_model). A rejected profile is counted and the EV counted at what it drew.
- not in a transaction: the slot is idle; the gateway tells the station the slot's end (DataTransfer
  SlotEnd, the simulator's clock) and closes the slot at its answer, or at the transaction that
  starts with it.
The EV's arrival is the slot its transaction starts in, its departure the charger's (NotifyEVChargingNeeds
departureTime) or, without one, the day's (counted as departure_from_day). Its contract (mapping.needs_contract)
is the day's for that EV, without discharge on a charge-only version (2.0.1, 1.6: mapping.contract_for_version,
from the transaction's start), narrowed by what the charger's NotifyEVChargingNeeds told: its energy amount
sets the departure target, on 2.1 its V2X limits cap the SOP limits and its min / max energy the
envelope; the envelope is core envelopes' on those values plus the day's grid-aware raise of its lower
bound. A 1.6 charger tells no needs, and no SoC at StartTransaction (the plug-in energy is the model's).
What the EV state took from the day for want of the charger's word is in its defaults_used bits.
A station that is not connected leaves its EV silent: the allocator marks it unavailable. An EV the
allocator left out (its link was lost, or it answered late) whose station is connected catches up at
the next setpoint array without it: the slots it missed run through the slot clock (no profile, no
power) and it reports for the boundary the allocator then collects.
"""

from __future__ import annotations

import asyncio
import math
import queue
import threading
import time
from dataclasses import dataclass, replace
from types import SimpleNamespace

import numpy as np
from v2g_interfaces.msg import EvState

from v2g_ros.core.days import DayModel
from v2g_ros.core.envelopes import energy_envelopes_kwh
from v2g_ros.graph import slot_steps
from v2g_ros.graph.ev_nodes import EvBatteryNode, EvHostNode, SharedSlotData
from v2g_ros.graph.signing import Trust
from v2g_ros.graph.lockstep import Diagnostics
from v2g_ros.graph.ocpp import central, mapping

EVENT_POLL_S = 0.005  # how often the ROS side takes the stations' events
GATEWAY_COUNTERS = ("setpoints_applied", "profiles_sent", "profiles_accepted", "profiles_rejected",
                    "setpoints_clipped_to_charging", "stations_connected", "stations_lost", "stations_resumed",
                    "stations_refused", "stations_unauthorised", "transactions_started", "transactions_ended",
                    "departure_from_day", "soc_from_model", "meter_reports_outside_slot", *mapping.METER_REJECTIONS)


@dataclass
class Pending:
    """The slot an EV's station is closing: a profile sent (charging) or the slot clock (idle)."""

    timeslot: int
    kind: str  # "profile" | "clock"
    sent_at: float
    start: mapping.MeterSample | None = None
    sent_kw: float = 0.0


class OcppEvNode(EvBatteryNode):
    """One EV behind an OCPP station (see the module docstring)."""

    def __init__(self, day: DayModel, fleet_index: int, diagnostics: Diagnostics, shared: SharedSlotData,
                 gateway: "OcppGateway", station_id: str, trust: Trust | None = None, **node_options):
        self.gateway, self.station_id = gateway, station_id
        self.connected = False
        self.version = ""
        self.transaction_id: str | None = None
        self.last_sample: mapping.MeterSample | None = None
        self.pending: Pending | None = None
        self.published_slot = -1
        self.departure_given = False
        self.needs: dict = {}  # the charger's last NotifyEVChargingNeeds in this transaction (central._needs_values)
        self.energy_from_model = False  # the current boundary's energy is the battery model's (no SoC read)
        self.plug_in_energy_kwh = 0.0
        self.catch_up_to = -1  # the boundary a lost EV catches up to (-1: none)
        super().__init__(day, fleet_index, diagnostics, False, shared, trust=trust, **node_options)
        self.profile_id = self.ev_id + 1
        self.day_envelope_kwh = (self.battery.e_min_kwh[0].copy(), self.battery.e_max_kwh[0].copy())

    def log_first(self, counter: str, text: str) -> None:
        if self.diagnostics.count(counter):
            self.get_logger().warning(f"{self.station_id}: {text}; further ones only counted ({counter})")

    # ---- the EV contract -----------------------------------------------------------------------
    def publish_state(self) -> None:
        """The state of the current boundary, once, and only while the station is connected."""
        if self.connected and self.published_slot != self.battery.timeslot:
            self.published_slot = self.battery.timeslot
            super().publish_state()

    def state_message(self) -> EvState:
        msg = super().state_message()
        if self.transaction_id is not None and msg.plugged_in:
            given = self.needs
            msg.defaults_used = ((0 if self.departure_given else EvState.DEFAULT_DEPARTURE)
                                 | (EvState.DEFAULT_SOC if self.energy_from_model else 0)
                                 | (0 if "energy_kwh" in given else EvState.DEFAULT_TARGET)
                                 | (0 if {"max_charge_kw", "max_discharge_kw"} <= set(given)
                                    else EvState.DEFAULT_POWER_LIMITS))
        return msg

    def apply_setpoint(self, power_kw: float) -> None:
        k = self.battery.timeslot
        if not self.connected or self.pending is not None or self.published_slot != k:
            return  # silent (the allocator has it unavailable) or the slot is already on its way
        self.diagnostics.count("setpoints_applied")
        if self.transaction_id is None or not self.battery.plugged()[0]:
            self.pending = Pending(k, "clock", time.monotonic())
            self.gateway.submit(self, self.gateway.central.slot_end(self.station_id, k), "clock")
            return
        clipped = float(self.battery.clip(np.array([power_kw]))[0])
        sent = mapping.applied_for_version(clipped, self.version)
        if sent != clipped:
            self.diagnostics.count("setpoints_clipped_to_charging")
        self.pending = Pending(k, "profile", time.monotonic(), start=self.last_sample, sent_kw=sent)
        self.diagnostics.count("profiles_sent")
        self.gateway.submit(self, self.gateway.central.set_profile(
            self.station_id, sent, self.profile_id, self.transaction_id, self.gateway.profile_duration_s), "profile")

    # ---- the station's events ------------------------------------------------------------------
    def on_station_event(self, event: central.StationEvent) -> None:
        handler = getattr(self, f"_on_{event.kind}")
        handler(event)

    def _on_connected(self, event: central.StationEvent) -> None:
        self.connected, self.version, self.pending = True, event.values["version"], None
        self.diagnostics.count("stations_connected")

    def _on_disconnected(self, _event: central.StationEvent) -> None:
        self.connected, self.pending = False, None
        if self.battery.day_over:
            return
        self.get_logger().warning(f"{self.station_id}: station disconnected at slot {self.battery.timeslot}; "
                                  f"EV {self.ev_id} silent until it is back")
        self.diagnostics.count("stations_lost")

    def _on_status(self, event: central.StationEvent) -> None:
        if event.values["connector_status"] == "Available" and self.transaction_id is None and self.pending is None:
            self.publish_state()

    def _on_needs(self, event: central.StationEvent) -> None:
        """The charger's needs become the EV's contract at once: the slot under way is clipped to
        it, the allocator sees it in the next state."""
        if self.transaction_id is None:
            return
        needs = dict(event.values)
        departure = needs.get("departure_iso")
        if departure:
            needs["departure_slot"] = mapping.departure_slot(departure, event.values["sent_iso"], self.battery.timeslot,
                                                             self.gateway.wall_slot_s)
            self.departure_given = True  # after the day's end: it stays to the end
        self.needs = needs
        configured = mapping.contract_for_version(self.day_contract(), self.version)
        self.apply_contract(mapping.needs_contract(configured, needs, float(self.battery.energy_kwh[0]),
                                                   self.gateway.energy_resolution_kwh, self.battery.day.dt_h))

    def apply_contract(self, contract: mapping.EvContract) -> None:
        """The EV's battery holds the contract: departure, power limits, energy range and envelope
        (the day's envelope while the contract and the session are the day's)."""
        battery = self.battery
        battery.departure_slot[0] = contract.departure_slot
        battery.p_charge_hw_kw[0], battery.p_discharge_hw_kw[0] = contract.p_charge_kw, contract.p_discharge_kw
        battery.soc_min_kwh[0], battery.soc_max_kwh[0] = contract.floor_kwh, contract.ceiling_kwh
        i = int(battery.index[0])
        days_session = (contract == self.day_contract()
                        and battery.arrival_slot[0] == battery.day.scenario.fleet.arrival_slot[i]
                        and self.plug_in_energy_kwh == battery.day.arrival_energy_kwh[i])
        battery.e_min_kwh[0], battery.e_max_kwh[0] = (self.day_envelope_kwh if days_session
                                                      else self.contract_envelope_kwh(contract))
        battery.observe(battery.energy_kwh)  # the slot's SOP limits again, on the contract's

    def day_contract(self) -> mapping.EvContract:
        """The day's contract of this EV; an EV plugged in after its day's departure stays to the end."""
        fleet, i = self.battery.day.scenario.fleet, int(self.battery.index[0])
        capacity = float(fleet.capacity_kwh[i])
        departure = int(fleet.departure_slot[i])
        return mapping.EvContract(departure if departure > self.battery.arrival_slot[0] else self.battery.day.n_slots,
                                  float(fleet.soc_departure_target[i]) * capacity, float(fleet.p_charge_max_kw[i]),
                                  float(fleet.p_discharge_max_kw[i]), float(fleet.soc_min[i]) * capacity,
                                  float(fleet.soc_max[i]) * capacity)

    def contract_envelope_kwh(self, contract: mapping.EvContract) -> tuple[np.ndarray, np.ndarray]:
        """(e_min, e_max) over the day's boundaries for the contract, from the plug-in: core envelopes'
        energy envelope on the contract's values, its lower bound raised as the day raised it (the
        grid-aware raise that fits the fleet's forced charging into the transformer, which needs the
        whole fleet), never above its upper bound."""
        day, battery = self.battery.day, self.battery
        fleet, i = day.scenario.fleet, int(battery.index[0])
        capacity = battery.capacity_kwh

        def envelope(arrival_slot, arrival_kwh, c: mapping.EvContract):
            one = SimpleNamespace(arrival_slot=np.array([arrival_slot]), departure_slot=np.array([c.departure_slot]),
                                  capacity_kwh=capacity, soc_arrival=np.array([arrival_kwh]) / capacity,
                                  soc_departure_target=np.array([c.target_kwh]) / capacity,
                                  p_charge_max_kw=np.array([c.p_charge_kw]), p_discharge_max_kw=np.array([c.p_discharge_kw]),
                                  soc_min=np.array([c.floor_kwh]) / capacity, soc_max=np.array([c.ceiling_kwh]) / capacity)
            e_min, e_max = energy_envelopes_kwh(one, day.scenario.time, day.scenario.eta_charge, day.scenario.eta_discharge)
            return e_min[0], e_max[0]

        day_contract = replace(self.day_contract(), departure_slot=int(fleet.departure_slot[i]))  # as the day built it
        own_day_min, _ = envelope(int(fleet.arrival_slot[i]), float(day.arrival_energy_kwh[i]), day_contract)
        grid_raise_kwh = np.clip(np.nan_to_num(self.day_envelope_kwh[0] - own_day_min, nan=0.0), 0.0, None)
        e_min, e_max = envelope(int(battery.arrival_slot[0]), self.plug_in_energy_kwh, contract)
        return np.minimum(e_min + grid_raise_kwh, e_max), e_max

    def _accepted(self, sample: mapping.MeterSample | None) -> mapping.MeterSample | None:
        """The reading merged with the previous one if plausible, else None (counted and logged)."""
        if sample is None:
            return None
        sample = mapping.merged(self.last_sample, sample)
        reason = mapping.check_sample(sample, self.last_sample, float(self.battery.p_charge_hw_kw[0]),
                                      float(self.battery.p_discharge_hw_kw[0]), self.gateway.power_tolerance)
        if reason is not None:
            self.log_first(reason, f"meter reading {sample} rejected")
            return None
        return sample

    def _energy_kwh(self, sample: mapping.MeterSample, applied_kw: float) -> float:
        """The energy at the slot's end: the reported SoC x capacity, or the battery model's step on
        the applied power where the two agree within the meter's resolution (or no SoC came): noise
        below the resolution never reaches the SOC trajectory, whose cycle count it would change."""
        model = float(slot_steps.next_energy_kwh(self.battery.day, self.battery.energy_kwh, np.array([applied_kw]))[0])
        self.energy_from_model = sample.soc_pct is None
        if sample.soc_pct is None:
            self.diagnostics.count("soc_from_model")
            return model
        measured = sample.soc_pct / 100.0 * float(self.battery.capacity_kwh[0])
        return model if abs(measured - model) <= self.gateway.energy_resolution_kwh else measured

    def _on_started(self, event: central.StationEvent) -> None:
        sample = self._accepted(event.sample)
        if sample is None:
            return
        self.transaction_id, self.last_sample = event.transaction_id, sample
        self.diagnostics.count("transactions_started")
        battery = self.battery
        boundary = battery.timeslot + (1 if self.pending is not None else 0)
        battery.arrival_slot[0] = boundary
        if not self.departure_given:
            if battery.departure_slot[0] <= boundary:
                battery.departure_slot[0] = battery.day.n_slots
        energy = self._energy_kwh(sample, 0.0)
        self.plug_in_energy_kwh = energy
        if self.pending is not None:  # the idle slot ends with the EV plugged in
            self.pending = None
            battery.advance(np.zeros(1), np.array([energy]))
        else:
            battery.observe(np.array([energy]))
        if self.version not in mapping.DISCHARGE_VERSIONS:  # from the plug-in on (1.6 tells no needs later)
            self.apply_contract(mapping.contract_for_version(self.day_contract(), self.version))
        self._slot_done()

    def _close_slot(self, sample: mapping.MeterSample) -> None:
        start = self.pending.start or self.last_sample
        applied = mapping.slot_power_kw(start, sample, self.battery.day.dt_h) if start is not None else None
        if applied is None:
            applied = sample.power_kw if sample.power_kw is not None else 0.0
        if abs(applied - self.pending.sent_kw) * self.battery.day.dt_h <= self.gateway.energy_resolution_kwh:
            applied = self.pending.sent_kw  # the profile, to the meter's resolution
        energy = self._energy_kwh(sample, applied)
        self.pending = None
        self.battery.advance(np.array([applied]), np.array([energy]))

    def _on_meter(self, event: central.StationEvent) -> None:
        sample = self._accepted(event.sample)
        if sample is None:
            return
        if self.pending is not None and self.pending.kind == "profile":
            self._close_slot(sample)
            self.last_sample = sample
            self.publish_state()
            return
        self.last_sample = sample
        self.diagnostics.count("meter_reports_outside_slot")

    def on_setpoints(self, raw: bytes) -> None:
        """The EVA's setpoint array; one without this EV (the allocator has it unavailable: its link
        was lost, or it answered late) while its station is here opens the allocator's collection
        of the next boundary: the EV catches up to it and reports."""
        super().on_setpoints(raw)
        if not self.connected or self.pending is not None or self.battery.day_over:
            return
        msg = self.shared.decode_setpoints(raw)
        if msg.eva_id == self.eva_id and msg.power_by_ev is not None and self.ev_id not in msg.power_by_ev \
                and msg.timeslot >= self.battery.timeslot and self.published_slot == self.battery.timeslot:
            self.catch_up_to = msg.timeslot + 1
            self._catch_up()

    def _catch_up(self) -> None:
        """Close the next slot the EV missed through the station's slot clock (no profile: no power
        counted); at the boundary the allocator collects, report."""
        if self.battery.timeslot < self.catch_up_to and not self.battery.day_over:
            k = self.battery.timeslot
            self.pending = Pending(k, "clock", time.monotonic())
            self.gateway.submit(self, self.gateway.central.slot_end(self.station_id, k), "clock")
            return
        self.catch_up_to = -1
        self.diagnostics.count("stations_resumed")
        self.publish_state()

    def _slot_done(self) -> None:
        """A slot closed: go on catching up, or report."""
        if self.catch_up_to >= 0:
            self._catch_up()
        else:
            self.publish_state()

    def _on_ended(self, event: central.StationEvent) -> None:
        sample = self._accepted(event.sample)
        self.diagnostics.count("transactions_ended")
        if not self.departure_given:
            self.diagnostics.count("departure_from_day")
        if sample is not None and self.pending is not None and self.pending.kind == "profile":
            self._close_slot(sample)
        elif self.pending is not None and self.pending.kind == "clock":  # it left in a slot without a profile
            self.pending = None
            self.battery.advance(np.zeros(1), np.array([self._energy_kwh(sample or self.last_sample, 0.0)]))
        self.last_sample = sample or self.last_sample
        self.transaction_id, self.departure_given, self.needs = None, False, {}
        self.battery.departure_slot[0] = self.battery.timeslot
        self.battery.observe(self.battery.energy_kwh)
        self.gateway.submit(self, self.gateway.central.clear_profile(self.station_id, self.profile_id), "clear")
        self._slot_done()

    def on_answer(self, kind: str, status: str, data, latency_s: float) -> None:
        """The station's answer to the gateway's call of `kind` (profile, clock, clear)."""
        if kind == "profile":
            if status == "Accepted":
                self.diagnostics.count("profiles_accepted")
                self.gateway.latencies_s.append(latency_s)
            else:
                self.log_first("profiles_rejected", f"SetChargingProfile answered {status}; the EV counts at what "
                                                    "it draws")
        elif kind == "clock" and self.pending is not None and self.pending.kind == "clock":
            plugs_in = status == "Accepted" and isinstance(data, dict) and bool(data.get("plugged"))
            leaves = self.transaction_id is not None and self.battery.departure_slot[0] == self.battery.timeslot + 1
            if not plugs_in and not leaves:  # the idle slot is over (a charger without the slot clock: at once)
                self.pending = None
                self.battery.advance(np.zeros(1), self.battery.energy_kwh)
                self._slot_done()


class OcppGateway:
    """The process's central system, its asyncio thread and the EV nodes by station id."""

    def __init__(self, day: DayModel, diagnostics: Diagnostics, time_scale: float, power_tolerance: float,
                 energy_resolution_kwh: float):
        self.day, self.diagnostics = day, diagnostics
        self.energy_resolution_kwh = energy_resolution_kwh
        self.wall_slot_s = day.dt_h * 3600.0 / time_scale
        self.profile_duration_s = max(int(math.ceil(self.wall_slot_s)), 1)
        self.power_tolerance = power_tolerance
        self.events: queue.SimpleQueue = queue.SimpleQueue()
        self.ev_nodes: dict[str, OcppEvNode] = {}
        self.latencies_s: list[float] = []
        self.loop = asyncio.new_event_loop()
        self.thread = threading.Thread(target=self.loop.run_forever, name="ocpp", daemon=True)
        self.central: central.CentralSystem | None = None

    def start(self, station_ids: set[str], host: str, port: int, path_prefix: str, id_tokens, credentials,
              ssl_context, response_timeout_s: float) -> int:
        """Serve; the port it listens on."""
        self.central = central.CentralSystem(station_ids, self.events.put, lambda name: self.events.put(("count", name)),
                                             path_prefix, id_tokens, credentials, response_timeout_s)
        self.thread.start()
        asyncio.run_coroutine_threadsafe(self.central.start(host, port, ssl_context), self.loop).result(timeout=30)
        return self.central.port

    def submit(self, node: OcppEvNode, coroutine, kind: str) -> None:
        sent_at = time.monotonic()
        future = asyncio.run_coroutine_threadsafe(coroutine, self.loop)
        future.add_done_callback(lambda f: self.events.put(("answer", node, kind, f, time.monotonic() - sent_at)))

    def drain(self) -> None:
        """Hand the stations' events to their EV nodes (the ROS thread: all EV state changes here)."""
        while True:
            try:
                item = self.events.get_nowait()
            except queue.Empty:
                return
            if isinstance(item, central.StationEvent):
                node = self.ev_nodes.get(item.station_id)
                if node is not None:
                    node.on_station_event(item)
            elif item[0] == "count":
                self.diagnostics.count(item[1])
            else:
                _, node, kind, future, latency_s = item
                status, data = "Failed", None
                if future.exception() is None:
                    status, data = future.result()
                node.on_answer(kind, status, data, latency_s)

    def stop(self) -> None:
        if self.central is not None and self.thread.is_alive():
            asyncio.run_coroutine_threadsafe(self.central.close(), self.loop).result(timeout=10)
        self.loop.call_soon_threadsafe(self.loop.stop)


class OcppHostNode(EvHostNode):
    """An EVA's EV host inside the gateway process: day end, diagnostics and, for the first host,
    the stations' event pump."""

    def __init__(self, eva_id: int, diagnostics: Diagnostics, result_path: str, gateway: OcppGateway,
                 pump: bool, trust: Trust | None = None, **node_options):
        super().__init__(eva_id, diagnostics, result_path, trust=trust, **node_options)
        self.gateway, self.pump = gateway, pump
        if pump:
            self.create_timer(EVENT_POLL_S, gateway.drain)

    def destroy_node(self) -> None:
        if self.pump:
            self.gateway.stop()
        super().destroy_node()

    def write_result(self) -> None:
        if self.result_path:
            import json
            from pathlib import Path

            counters = dict(zip(*self.diagnostics.as_lists()))
            Path(self.result_path).write_text(json.dumps(counters | {"profile_latency_s": self.gateway.latencies_s}))

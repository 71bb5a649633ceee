"""Simulated charge points (the ocpp library's client role over websockets, no ROS): one station
per EV of a day, the project's battery model behind each (graph/ev_logic.EvBatteries, the core
models ev_battery runs), plugged in and away as the day's sessions say. It speaks 2.1, 2.0.1 or 1.6J.

A station boots, reports its connector (Occupied while its EV is there), starts a transaction with
the energy registers (2.x: TransactionEvent Started with SoC, then NotifyEVChargingNeeds:
departure, the energy to its target, V2X limits; 1.6J: Authorize and StartTransaction, whose
transaction id is the gateway's; 1.6 has no charging needs). Per slot it gets either a SetChargingProfile
(its EV charging): it applies the period's power for the slot to its battery, clipped as the EV's
own limits clip it, and reports the slot's meter values (2.x TransactionEvent Updated, 1.6 MeterValues;
at its EV's departure 2.x TransactionEvent Ended, 1.6 StopTransaction with them); or the gateway's slot clock
(DataTransfer SlotEnd, no EV): it steps the idle slot and answers whether its EV plugs in now. A
station told to reject profiles charges at its charger's limit instead (its own default), and
reports what it really drew. The battery, meter, slots and the answers to the gateway's calls are
one (SimStation, _StationHandlers); what differs per version is what it sends (Ocpp2Messages, Ocpp16Messages).
"""

from __future__ import annotations

import asyncio
import base64
import datetime
import json
import logging
import ssl
from dataclasses import dataclass

import numpy as np
import websockets
from ocpp.routing import after, on

from v2g_ros.core.days import DayModel
from v2g_ros.graph.ev_logic import EvBatteries
from v2g_ros.graph.ocpp import mapping

LOGGER = logging.getLogger("v2g_ros.ocpp_sim")
ID_TOKEN = "v2g_ros_sim"
RECONNECT_WAIT_S = 1.0
# A dropped link stays down this many wall slots: long enough that the EV misses its next setpoint
# however slowly the graph answers its report (so the lost-EV path runs), short enough to come back in the day.
DROPPED_LINK_AWAY_SLOTS = 3
DAY_END_LINGER_S = 30.0  # after the last slot: the link stays up until the gateway closes it, at most this long


def _now_iso() -> str:
    return datetime.datetime.now(datetime.timezone.utc).isoformat()


@dataclass
class StationOptions:
    version: str = mapping.OCPP21
    time_scale: float = 1.0  # simulated seconds per wall-clock second (the departure times it reports)
    reject_profiles: bool = False
    disconnect_after_slot: int = -1  # drop the link after this slot's report, reconnect 3 slots later (fault tests)
    wrong_readings_in_slot: int = -1  # send readings that make no sense in this slot, before its report (fault tests)


class SimStation:
    """One simulated charge point and its EV: the battery, its meter and the slots, for every version."""

    def __init__(self, day: DayModel, fleet_index: int, station_id: str, options: StationOptions):
        self.day, self.station_id, self.options = day, station_id, options
        self.battery = EvBatteries(day, np.array([fleet_index]))
        self.wall_slot_s = day.dt_h * 3600.0 / options.time_scale
        self.import_kwh = 0.0
        self.export_kwh = 0.0
        self.transaction_id = ""
        self.charge_point = None
        self.profiles_applied = 0
        self.done = asyncio.Event()
        self.drop_link = asyncio.Event()
        self.link_dropped = False  # the link was dropped on purpose: stay away DROPPED_LINK_AWAY_SLOTS
        self.messages = (Ocpp16Messages if options.version == mapping.OCPP16 else Ocpp2Messages)(self)

    # ---- what the station reads ----------------------------------------------------------------
    def readings(self, wrong: dict | None = None) -> dict[str, tuple[float, str]]:
        """The meter: measurand -> (value, unit); `wrong`: measurand -> value, a reading that makes
        no sense (fault tests)."""
        applied_w = float(self.battery.applied_power_kw[0]) * 1000.0
        values = {mapping.IMPORT_REGISTER: (self.import_kwh * 1000.0, "Wh"),
                  mapping.EXPORT_REGISTER: (self.export_kwh * 1000.0, "Wh"),
                  mapping.POWER_IMPORT: (max(applied_w, 0.0), "W"), mapping.POWER_EXPORT: (max(-applied_w, 0.0), "W"),
                  mapping.SOC: (float(self.battery.energy_kwh[0] / self.battery.capacity_kwh[0]) * 100.0, "Percent")}
        for measurand, value in (wrong or {}).items():
            values[measurand] = (value, values[measurand][1])
        return values

    def wrong_readings(self) -> list[dict]:
        """Readings a broken meter might send: SoC above 100 %, the import register going back, a
        power ten times the charger's limit."""
        return [{mapping.SOC: 150.0}, {mapping.IMPORT_REGISTER: self.import_kwh * 1000.0 - 1000.0},
                {mapping.POWER_IMPORT: float(self.battery.p_charge_hw_kw[0]) * 10_000.0}]

    async def send(self, request):
        """A call to the gateway; the simulator's own payloads and the gateway's answers are not
        schema-checked here (the tests check both sides against the schemas; 509 stations in one loop)."""
        return await self.charge_point.call(request, skip_schema_validation=True)

    @property
    def plugged(self) -> bool:
        return bool(self.battery.plugged()[0])

    # ---- slots ---------------------------------------------------------------------------------
    def step(self, power_kw: float) -> None:
        """Apply the slot's power to the battery (clipped by the EV's own limits) and count it."""
        applied = float(self.battery.apply(np.array([power_kw]))[0])
        energy_kwh = applied * self.day.dt_h
        if applied >= 0:
            self.import_kwh += energy_kwh
        else:
            self.export_kwh -= energy_kwh

    def profile_power_kw(self, profile: dict) -> float:
        """The power the station applies for a SetChargingProfile: the profile's, or when it rejects
        profiles its own default, its charger's limit."""
        if self.options.reject_profiles:
            return float(self.battery.p_charge_hw_kw[0])
        return mapping.profile_power_kw(self.options.version, profile)

    async def after_profile(self, power_kw: float) -> None:
        self.step(power_kw)
        self.profiles_applied += 1
        if self.battery.timeslot - 1 == self.options.wrong_readings_in_slot:
            for wrong in self.wrong_readings():  # before the slot's true report: the gateway must skip them
                await self.messages.report(wrong)
        if self.plugged:
            await self.messages.report()
        else:
            await self.end_transaction()
        self._after_slot()

    async def end_transaction(self) -> None:
        await self.messages.end_transaction()
        self.transaction_id = ""
        await self.messages.available()

    def slot_clock(self, vendor_id: str, message_id: str | None):
        """The gateway's slot clock (DataTransfer SlotEnd): step the idle slot; (status, data) of the answer."""
        if vendor_id != mapping.VENDOR_ID or message_id != mapping.SLOT_END_MESSAGE:
            return "UnknownVendorId", None
        if self.battery.day_over:
            return "Rejected", None
        was_plugged = self.plugged
        self.step(0.0)  # a slot without a profile: the EV idles (its charger's safe default)
        return "Accepted", json.dumps({"plugged": self.plugged and not was_plugged})

    async def after_slot_clock(self, vendor_id: str) -> None:
        if vendor_id != mapping.VENDOR_ID:
            return
        if self.plugged and not self.transaction_id:
            await self.messages.start_transaction()
        elif self.transaction_id and not self.plugged:
            await self.end_transaction()
        self._after_slot()

    def _after_slot(self) -> None:
        if self.battery.day_over:
            self.done.set()
        elif self.battery.timeslot - 1 == self.options.disconnect_after_slot:
            self.drop_link.set()

    def charge_point_class(self):
        if self.options.version == mapping.OCPP16:
            from ocpp.v16 import ChargePoint
        elif self.options.version == mapping.OCPP201:
            from ocpp.v201 import ChargePoint
        else:
            from ocpp.v21 import ChargePoint
        return type("SimChargePoint", (_StationHandlers, ChargePoint), {})

    async def run(self, url: str, ssl_context: ssl.SSLContext | None, password: str | None) -> None:
        """Connect (again after a dropped link) until the day is over."""
        while not self.done.is_set():
            headers = {}
            if password is not None:
                token = base64.b64encode(f"{self.station_id}:{password}".encode()).decode()
                headers["Authorization"] = f"Basic {token}"
            try:
                async with websockets.connect(f"{url.rstrip('/')}/{self.station_id}", ssl=ssl_context,
                                              subprotocols=[self.options.version], additional_headers=headers,
                                              open_timeout=30, max_queue=None) as connection:
                    await self._session(connection)
            except (OSError, websockets.exceptions.WebSocketException) as error:
                LOGGER.warning("%s: link lost (%s); reconnecting", self.station_id, type(error).__name__)
            if self.link_dropped:
                self.link_dropped = False
                await asyncio.sleep(DROPPED_LINK_AWAY_SLOTS * self.wall_slot_s)
            elif not self.done.is_set():
                await asyncio.sleep(RECONNECT_WAIT_S)

    async def _session(self, connection) -> None:
        self.charge_point = self.charge_point_class()(self.station_id, connection, response_timeout=60, logger=LOGGER)
        self.charge_point.station = self
        listener = asyncio.ensure_future(self.charge_point.start())
        try:
            await self.messages.boot()
            if self.transaction_id:  # back after a dropped link: the transaction goes on
                await self.messages.resume()
            elif self.plugged:
                await self.messages.start_transaction()
            else:
                await self.messages.available()
            waits = [asyncio.ensure_future(self.done.wait()), asyncio.ensure_future(self.drop_link.wait()), listener]
            await asyncio.wait(waits, return_when=asyncio.FIRST_COMPLETED)
            for wait in waits[:2]:
                wait.cancel()
            if self.drop_link.is_set():
                self.drop_link.clear()
                self.options.disconnect_after_slot = -1
                self.link_dropped = True
                await connection.close()
            elif self.done.is_set():
                # The station's day is over, but the gateway reports the EV's state at the day's last
                # boundary only while the link is up: keep it until the gateway closes it (its day end).
                await asyncio.wait([listener], timeout=DAY_END_LINGER_S)
        finally:
            listener.cancel()


class _StationHandlers:
    """The gateway's calls, answered alike in every version (the ChargePoint's `station` is its SimStation)."""

    @on("ClearChargingProfile", skip_schema_validation=True)
    def on_clear_charging_profile(self, **_):
        return self._call_result.ClearChargingProfile(status="Accepted")

    @on("DataTransfer", skip_schema_validation=True)
    def on_data_transfer(self, vendor_id, message_id=None, data=None, **_):
        status, answer = self.station.slot_clock(vendor_id, message_id)
        return self._call_result.DataTransfer(status=status, **({"data": answer} if answer is not None else {}))

    @after("DataTransfer")
    async def after_data_transfer(self, vendor_id, message_id=None, data=None, **_):
        await self.station.after_slot_clock(vendor_id)

    @on("SetChargingProfile", skip_schema_validation=True)
    def on_set_charging_profile(self, **_):
        return self._call_result.SetChargingProfile(status="Rejected" if self.station.options.reject_profiles
                                                    else "Accepted")

    @after("SetChargingProfile")
    async def after_set_charging_profile(self, **payload):
        profile = payload[self.station.messages.PROFILE_FIELD]
        await self.station.after_profile(self.station.profile_power_kw(profile))


class _Messages:
    """What a station sends, per version (status, boot, transactions, reports in the subclasses)."""

    def __init__(self, station: SimStation):
        self.station = station

    def call(self):
        return self.station.charge_point._call

    async def available(self) -> None:
        await self.status("Available")


class Ocpp2Messages(_Messages):
    """What a 2.1 / 2.0.1 station sends (evse 1, connector 1)."""

    PROFILE_FIELD = "charging_profile"  # SetChargingProfile's profile

    def __init__(self, station: SimStation):
        super().__init__(station)
        self.seq_no = 0

    def meter_value(self, wrong: dict | None = None) -> list[dict]:
        sampled = [{"value": value, "measurand": measurand, "unit_of_measure": {"unit": unit}}
                   for measurand, (value, unit) in self.station.readings(wrong).items()]
        return [{"timestamp": _now_iso(), "sampled_value": sampled}]

    async def boot(self) -> None:
        await self.station.send(self.call().BootNotification(
            charging_station={"model": "v2g_ros sim", "vendor_name": "v2g_ros"}, reason="PowerUp"))

    async def status(self, connector_status: str) -> None:
        await self.station.send(self.call().StatusNotification(
            timestamp=_now_iso(), connector_status=connector_status, evse_id=1, connector_id=1))

    async def transaction_event(self, event_type: str, trigger_reason: str, wrong: dict | None = None) -> None:
        self.seq_no += 1
        fields = {"event_type": event_type, "timestamp": _now_iso(), "trigger_reason": trigger_reason,
                  "seq_no": self.seq_no, "transaction_info": {"transaction_id": self.station.transaction_id},
                  "evse": {"id": 1, "connector_id": 1}, "meter_value": self.meter_value(wrong)}
        if event_type == "Started":
            fields["id_token"] = {"id_token": ID_TOKEN, "type": "Central"}
        await self.station.send(self.call().TransactionEvent(**fields))

    async def start_transaction(self) -> None:
        """The transaction id is the station's own."""
        station = self.station
        station.transaction_id = f"{station.station_id}-{station.battery.timeslot}"
        await self.status("Occupied")
        await self.transaction_event("Started", "EVDetected")
        await station.send(self.call().NotifyEVChargingNeeds(**self.charging_needs()))

    async def report(self, wrong: dict | None = None) -> None:
        """The slot's meter values (or, with `wrong`, a broken meter's periodic ones)."""
        await self.transaction_event("Updated", "MeterValuePeriodic" if wrong else "ChargingRateChanged", wrong)

    async def resume(self) -> None:
        """Back after a dropped link: the transaction goes on."""
        await self.status("Occupied")
        await self.transaction_event("Updated", "MeterValuePeriodic")

    async def end_transaction(self) -> None:
        await self.transaction_event("Ended", "EVDeparted")

    def charging_needs(self) -> dict:
        """NotifyEVChargingNeeds of its EV, the day's session: departure, the energy to its departure
        target (2.0.1: whole Wh), on 2.1 its V2X limits and the energy to its min and max SoC."""
        station = self.station
        battery = station.battery
        fleet, i = station.day.scenario.fleet, int(battery.index[0])
        capacity_kwh, energy_kwh = float(fleet.capacity_kwh[i]), float(battery.energy_kwh[0])

        def energy_to_wh(soc: float) -> float:
            return (soc * capacity_kwh - energy_kwh) * 1000.0

        v21 = station.options.version == mapping.OCPP21
        target_wh = energy_to_wh(float(fleet.soc_departure_target[i]))
        now = _now_iso()
        needs = {"requested_energy_transfer": "AC_BPT" if v21 else "AC_single_phase",
                 "departure_time": mapping.departure_iso(int(battery.departure_slot[0]), now,
                                                         battery.timeslot, station.wall_slot_s),
                 "ac_charging_parameters": {"energy_amount": target_wh if v21 else round(target_wh),
                                            "ev_min_current": 0, "ev_max_current": 32, "ev_max_voltage": 400}}
        if v21:
            needs["v2x_charging_parameters"] = {
                "max_charge_power": float(battery.p_charge_hw_kw[0]) * 1000.0,
                "max_discharge_power": float(battery.p_discharge_hw_kw[0]) * 1000.0,
                "ev_min_energy_request": energy_to_wh(float(fleet.soc_min[i])),
                "ev_max_energy_request": energy_to_wh(float(fleet.soc_max[i]))}
        stamped = {"timestamp": now} if v21 else {}  # 2.0.1 has no timestamp
        return {"charging_needs": needs, "evse_id": 1, **stamped}


class Ocpp16Messages(_Messages):
    """What a 1.6J station sends (connector 1). 1.6 meter values are strings, meterStart and meterStop
    whole Wh; the transaction id is the gateway's (an integer)."""

    PROFILE_FIELD = "cs_charging_profiles"  # SetChargingProfile's profile

    def meter_value(self, wrong: dict | None = None) -> list[dict]:
        # repr of a float reads back as the same float: the registers keep their precision
        sampled = [{"value": repr(value), "measurand": measurand, "unit": unit}
                   for measurand, (value, unit) in self.station.readings(wrong).items()]
        return [{"timestamp": _now_iso(), "sampled_value": sampled}]

    async def boot(self) -> None:
        await self.station.send(self.call().BootNotification(charge_point_model="v2g_ros sim",
                                                             charge_point_vendor="v2g_ros"))

    async def status(self, status: str) -> None:
        await self.station.send(self.call().StatusNotification(connector_id=1, error_code="NoError", status=status,
                                                               timestamp=_now_iso()))

    async def start_transaction(self) -> None:
        """Authorize, then StartTransaction (meterStart: the import register, whole Wh): the transaction
        id is the one the gateway answers with."""
        station = self.station
        await self.status("Preparing")
        await station.send(self.call().Authorize(id_tag=ID_TOKEN))
        started = await station.send(self.call().StartTransaction(
            connector_id=1, id_tag=ID_TOKEN, meter_start=round(station.import_kwh * 1000.0), timestamp=_now_iso()))
        station.transaction_id = str(started.transaction_id)
        await self.status("Charging")

    async def report(self, wrong: dict | None = None) -> None:
        await self.station.send(self.call().MeterValues(connector_id=1, transaction_id=int(self.station.transaction_id),
                                                        meter_value=self.meter_value(wrong)))

    async def resume(self) -> None:
        """Back after a dropped link: the transaction goes on."""
        await self.status("Charging")
        await self.report()

    async def end_transaction(self) -> None:
        """StopTransaction at the EV's departure: meterStop (whole Wh) and the slot's meter values."""
        station = self.station
        await station.send(self.call().StopTransaction(
            meter_stop=round(station.import_kwh * 1000.0), timestamp=_now_iso(),
            transaction_id=int(station.transaction_id), reason="EVDisconnected", id_tag=ID_TOKEN,
            transaction_data=self.meter_value()))


def station_id_of(prefix: str, ev_id: int) -> str:
    return f"{prefix}{ev_id:04d}"

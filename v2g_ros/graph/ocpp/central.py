"""The gateway's OCPP central-system endpoint (the ocpp library over websockets, asyncio, no ROS).

A charger connects to ws(s)://host:port/<prefix>/<station id>, offering ocpp2.1, ocpp2.0.1 and/or
ocpp1.6; the gateway answers with its most preferred one (mapping.negotiate). A station id outside
the configured table is refused before the websocket upgrade (HTTP 404); with credentials (security
profile 1: HTTP basic auth; 2: the same over TLS) the user name must be the station id and the
password the file's. Every call the charger sends becomes a StationEvent for the gateway node
(on_event, called in the asyncio thread); the node's calls (profiles, the slot clock, clearing) run
as coroutines on this loop. Frames that are not OCPP get the protocol's CALLERROR (the library
answers unknown actions itself: NotImplemented / NotSupported). Every call a charger sends is
checked against its version's schema (the library's schema files, compiled: passes_call_schema);
one that fails gets the library's own CALLERROR.
"""

from __future__ import annotations

import asyncio
import datetime
import functools
import http
import json
import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import fastjsonschema
from ocpp.exceptions import OCPPError
from ocpp.messages import MessageType, get_validator, unpack, validate_payload
from ocpp.routing import on
from websockets.asyncio.server import ServerConnection, basic_auth, serve

from v2g_ros.graph.ocpp import mapping

LOGGER = logging.getLogger("v2g_ros.ocpp")
HEARTBEAT_INTERVAL_S = 60
DRAFT4_SCHEMA = "http://json-schema.org/draft-04/schema#"  # how the library reads every version's schemas


def now_iso() -> str:
    return datetime.datetime.now(datetime.timezone.utc).isoformat()


@dataclass(frozen=True)
class StationEvent:
    """What a charger told the gateway. kind: connected, disconnected, status (connector_status),
    started, meter, ended (transaction_id, sample), needs (departure_iso, energy_kwh, max_charge_kw,
    max_discharge_kw, min_energy_kwh, max_energy_kwh, sent_iso)."""

    station_id: str
    kind: str
    transaction_id: str = ""
    sample: mapping.MeterSample | None = None
    values: dict = field(default_factory=dict)


def station_from_path(path: str, prefix: str) -> str:
    """The station id of a request path /<prefix>/<id> (or /<id> without a prefix); "" if none."""
    parts = [p for p in path.split("?")[0].split("/") if p]
    expected = [p for p in prefix.split("/") if p]
    if parts[:-1] != expected or not parts:
        return ""
    return parts[-1]


def _needs_values(charging_needs: dict) -> dict:
    """NotifyEVChargingNeeds' chargingNeeds (snake_case) -> departure (ISO), the energy the EV asks
    for until then (kWh), and on 2.1 the V2X power limits (kW) and the energy to its minimum and
    maximum SoC (kWh, from now); only what the charger gave."""
    values: dict[str, Any] = {}
    if charging_needs.get("departure_time"):
        values["departure_iso"] = charging_needs["departure_time"]
    ac = charging_needs.get("ac_charging_parameters") or {}
    dc = charging_needs.get("dc_charging_parameters") or {}
    v2x = charging_needs.get("v2x_charging_parameters") or {}
    energy_wh = ac.get("energy_amount", dc.get("energy_amount", v2x.get("ev_target_energy_request")))
    if energy_wh is not None:
        values["energy_kwh"] = float(energy_wh) / 1000.0
    if v2x.get("max_charge_power") is not None:
        values["max_charge_kw"] = float(v2x["max_charge_power"]) / 1000.0
    if v2x.get("max_discharge_power") is not None:
        values["max_discharge_kw"] = abs(float(v2x["max_discharge_power"])) / 1000.0
    for name, key in (("min_energy_kwh", "ev_min_energy_request"), ("max_energy_kwh", "ev_max_energy_request")):
        if v2x.get(key) is not None:
            values[name] = float(v2x[key]) / 1000.0
    return values


@functools.cache
def _compiled_call_schema(action: str, ocpp_version: str):
    """The library's schema of a charger's call compiled to Python (fastjsonschema), read as the
    library reads it: Draft 4, no format checks; it never fills in defaults."""
    schema = get_validator(MessageType.Call, action, ocpp_version).schema
    return fastjsonschema.compile(schema | {"$schema": DRAFT4_SCHEMA}, use_formats=False, use_default=False)


def passes_call_schema(action: str, payload: dict, ocpp_version: str) -> bool:
    """Whether a charger's call payload passes its schema (the compiled one: ~1 ms less per call
    than the library's validator, which a 509-station gateway pays on every meter report)."""
    try:
        _compiled_call_schema(action, ocpp_version)(payload)
    except fastjsonschema.JsonSchemaException:
        return False
    return True


def on_call(action: str):
    """@on for a charger's call: its schema is checked in _handle_call (compiled), so the library's
    own check is off."""
    return on(action, skip_schema_validation=True)


class _BadFramesAnswered:
    """What every version's handlers share: CALLERRORs for bad frames, the schema check of every
    call, boot, heartbeat, status."""

    async def route_message(self, raw_msg):
        """A frame that is not OCPP gets a CALLERROR (FormatViolation / ProtocolError) instead of
        the library's silent drop; everything else goes the library's way."""
        if not await _answered_bad_frame(self, raw_msg):
            await super().route_message(raw_msg)

    async def _handle_call(self, msg):
        """A call the compiled schema does not pass gets the library's validation, whose error
        (FormatViolation, ProtocolError, TypeConstraintViolation) is the CALLERROR; actions without
        a handler are the library's (NotImplemented / NotSupported)."""
        if msg.action in self.route_map and not passes_call_schema(msg.action, msg.payload, self._ocpp_version):
            await validate_payload(msg, self._ocpp_version)
        return await super()._handle_call(msg)

    def boot_accepted(self):
        return self._call_result.BootNotification(current_time=now_iso(), interval=HEARTBEAT_INTERVAL_S,
                                                  status="Accepted")

    @on_call("Heartbeat")
    async def on_heartbeat(self, **_):
        return self._call_result.Heartbeat(current_time=now_iso())

    def report_status(self, connector_status: str):
        self.gateway.emit(StationEvent(self.id, "status", values={"connector_status": connector_status}))
        return self._call_result.StatusNotification()


class _Ocpp2Handlers(_BadFramesAnswered):
    """The calls a 2.0.1 or 2.1 charger sends (the same payloads in both versions)."""

    @on_call("BootNotification")
    async def on_boot_notification(self, charging_station, reason, **_):
        return self.boot_accepted()

    @on_call("StatusNotification")
    async def on_status_notification(self, connector_status, evse_id, **_):
        return self.report_status(connector_status)

    @on_call("Authorize")
    async def on_authorize(self, id_token, **_):
        status = "Accepted" if self.gateway.token_allowed(id_token.get("id_token", "")) else "Invalid"
        return self._call_result.Authorize(id_token_info={"status": status})

    @on_call("NotifyEVChargingNeeds")
    async def on_notify_ev_charging_needs(self, charging_needs, evse_id, timestamp=None, **_):
        # the departure counts from the charger's own timestamp: the gateway may read the message later
        values = _needs_values(charging_needs) | {"sent_iso": timestamp or now_iso()}
        self.gateway.emit(StationEvent(self.id, "needs", values=values))
        return self._call_result.NotifyEVChargingNeeds(status="Accepted")

    @on_call("MeterValues")
    async def on_meter_values(self, evse_id, meter_value, **_):
        sample = mapping.meter_sample(meter_value)
        if sample is not None:
            self.gateway.emit(StationEvent(self.id, "meter", sample=sample))
        return self._call_result.MeterValues()

    @on_call("TransactionEvent")
    async def on_transaction_event(self, event_type, transaction_info, meter_value=None, id_token=None, **_):
        transaction_id = str(transaction_info["transaction_id"])
        kind = {"Started": "started", "Updated": "meter", "Ended": "ended"}[event_type]
        token_ok = id_token is None or self.gateway.token_allowed(id_token.get("id_token", ""))
        if kind == "started" and not token_ok:
            return self._call_result.TransactionEvent(id_token_info={"status": "Invalid"})
        self.gateway.emit(StationEvent(self.id, kind, transaction_id, mapping.meter_sample(meter_value)))
        return self._call_result.TransactionEvent(**({"id_token_info": {"status": "Accepted"}} if id_token else {}))


class _Ocpp16Handlers(_BadFramesAnswered):
    """The calls a 1.6J charger sends; 1.6 transaction ids are the gateway's (integers)."""

    @on_call("BootNotification")
    async def on_boot_notification(self, charge_point_vendor, charge_point_model, **_):
        return self.boot_accepted()

    @on_call("StatusNotification")
    async def on_status_notification(self, connector_id, error_code, status, **_):
        return self.report_status("Available" if status == "Available" else "Occupied")

    @on_call("Authorize")
    async def on_authorize(self, id_tag, **_):
        return self._call_result.Authorize(id_tag_info={"status": self._tag_status(id_tag)})

    def _tag_status(self, id_tag: str) -> str:
        return "Accepted" if self.gateway.token_allowed(id_tag) else "Invalid"

    @on_call("StartTransaction")
    async def on_start_transaction(self, connector_id, id_tag, meter_start, timestamp, **_):
        status = self._tag_status(id_tag)
        transaction_id = self.gateway.next_transaction_id()
        if status == "Accepted":
            sample = mapping.MeterSample(import_kwh=float(meter_start) / 1000.0)
            self.gateway.emit(StationEvent(self.id, "started", str(transaction_id), sample))
        return self._call_result.StartTransaction(transaction_id=transaction_id, id_tag_info={"status": status})

    @on_call("MeterValues")
    async def on_meter_values(self, connector_id, meter_value, transaction_id=None, **_):
        sample = mapping.meter_sample(meter_value)
        if sample is not None:
            self.gateway.emit(StationEvent(self.id, "meter", str(transaction_id or ""), sample))
        return self._call_result.MeterValues()

    @on_call("StopTransaction")
    async def on_stop_transaction(self, meter_stop, timestamp, transaction_id, transaction_data=None, **_):
        # transactionData's last reading wins (its register to the meter's precision; meterStop is whole Wh)
        stop = mapping.MeterSample(import_kwh=float(meter_stop) / 1000.0)
        data = mapping.meter_sample(transaction_data)
        sample = stop if data is None else mapping.merged(stop, data)
        self.gateway.emit(StationEvent(self.id, "ended", str(transaction_id), sample))
        return self._call_result.StopTransaction()


async def _answered_bad_frame(charge_point, raw_msg) -> bool:
    """Answer a frame that is not OCPP with a CALLERROR; False for a well-formed frame."""
    try:
        unpack(raw_msg)
    except OCPPError as error:
        unique_id = "-1"  # OCPP: the id of a frame that cannot be read
        try:
            frame = json.loads(raw_msg)
            if isinstance(frame, list) and len(frame) > 1 and isinstance(frame[1], str):
                unique_id = frame[1]
        except (TypeError, ValueError):
            pass
        charge_point.gateway.count(f"call_errors_{error.code}")
        await charge_point._send(json.dumps([MessageType.CallError, unique_id, error.code, error.description,
                                             error.details or {}]))
        return True
    return False


def _charge_point_class(version: str):
    """The ChargePoint class (handlers + the version's library class) for a subprotocol."""
    if version == mapping.OCPP16:
        from ocpp.v16 import ChargePoint
        return type("Ocpp16Station", (_Ocpp16Handlers, ChargePoint), {})
    if version == mapping.OCPP201:
        from ocpp.v201 import ChargePoint
        return type("Ocpp201Station", (_Ocpp2Handlers, ChargePoint), {})
    from ocpp.v21 import ChargePoint
    return type("Ocpp21Station", (_Ocpp2Handlers, ChargePoint), {})


class CentralSystem:
    """The websocket server and the connected stations. on_event(StationEvent) is called in the
    loop's thread; counters (count) are the gateway node's."""

    def __init__(self, station_ids: set[str], on_event: Callable[[StationEvent], None],
                 count: Callable[[str], None], path_prefix: str = "", id_tokens: set[str] | None = None,
                 credentials: dict[str, str] | None = None, response_timeout_s: float = 10.0):
        self.station_ids = station_ids
        self.emit = on_event
        self.count = count
        self.path_prefix = path_prefix
        self.id_tokens = id_tokens
        self.credentials = credentials
        self.response_timeout_s = response_timeout_s
        self.stations: dict[str, Any] = {}  # station id -> its ChargePoint while connected
        self.versions: dict[str, str] = {}
        self._transaction_id = 0
        self.server = None

    def token_allowed(self, token: str) -> bool:
        return self.id_tokens is None or token in self.id_tokens

    def next_transaction_id(self) -> int:
        self._transaction_id += 1
        return self._transaction_id

    async def _process_request(self, connection: ServerConnection, request):
        station_id = station_from_path(request.path, self.path_prefix)
        if station_id not in self.station_ids:
            self.count("stations_refused")
            LOGGER.warning("refused a connection for unknown station %r", station_id[:64])
            return connection.respond(http.HTTPStatus.NOT_FOUND, "unknown station\n")
        if self.credentials is not None:
            def check(username: str, password: str) -> bool:
                expected = self.credentials.get(username)
                return username == station_id and expected is not None and _same(expected, password)
            refused = await basic_auth(realm="v2g_ros", check_credentials=check)(connection, request)
            if refused is not None:
                self.count("stations_unauthorised")
                LOGGER.warning("refused station %r: wrong or missing credentials", station_id)
                return refused
        return None

    async def _handler(self, connection: ServerConnection) -> None:
        station_id = station_from_path(connection.request.path, self.path_prefix)
        version = connection.subprotocol
        if version not in mapping.SUBPROTOCOLS:
            self.count("stations_without_subprotocol")
            await connection.close(1002, "no OCPP subprotocol in common")
            return
        previous = self.stations.get(station_id)
        if previous is not None:  # a reconnection replaces the old link
            await previous._connection.close()
        station = _charge_point_class(version)(station_id, connection, response_timeout=self.response_timeout_s,
                                               logger=LOGGER)
        station.gateway = self
        self.stations[station_id] = station
        self.versions[station_id] = version
        self.emit(StationEvent(station_id, "connected", values={"version": version}))
        try:
            await station.start()
        except Exception:  # the websocket closed (ConnectionClosed) or broke
            pass
        finally:
            if self.stations.get(station_id) is station:
                del self.stations[station_id]
                self.emit(StationEvent(station_id, "disconnected"))

    async def start(self, host: str, port: int, ssl_context=None):
        self.server = await serve(self._handler, host, port, ssl=ssl_context, subprotocols=list(mapping.SUBPROTOCOLS),
                                  select_subprotocol=lambda _conn, offered: mapping.negotiate(offered),
                                  process_request=self._process_request)
        return self.server

    @property
    def port(self) -> int:
        return self.server.sockets[0].getsockname()[1]

    async def close(self) -> None:
        if self.server is not None:
            self.server.close()
            await self.server.wait_closed()

    # ---- the gateway's calls: each returns (status, data) --------------------------------------
    async def _call(self, station_id: str, request_of) -> tuple[str, object]:
        """Send the call request_of(station) builds; (the answer's status, its parsed data), or why none."""
        station = self.stations.get(station_id)
        if station is None:
            return "Disconnected", None
        try:
            # The gateway's payloads are checked against each version's schema by the tests; the
            # charger's answer is read for its status only. The charger's own calls are always checked.
            result = await station.call(request_of(station), suppress=False, skip_schema_validation=True)
        except asyncio.TimeoutError:
            return "Timeout", None
        except OCPPError as error:
            return f"CallError {error.code}", None
        except Exception:  # the link broke while waiting
            return "Disconnected", None
        data = getattr(result, "data", None)
        if isinstance(data, str):
            try:
                data = json.loads(data)
            except ValueError:
                data = None
        return str(result.status), data

    async def set_profile(self, station_id: str, power_kw: float, profile_id: int, transaction_id: str,
                          duration_s: int) -> tuple[str, object]:
        """SetChargingProfile: the slot as one TxProfile period (mapping.charging_profile)."""
        version = self.versions.get(station_id, mapping.OCPP21)
        payload = mapping.charging_profile(version, power_kw, profile_id, transaction_id, duration_s, now_iso())
        if version == mapping.OCPP16:
            return await self._call(station_id, lambda s: s._call.SetChargingProfile(connector_id=1,
                                                                                     cs_charging_profiles=payload))
        return await self._call(station_id, lambda s: s._call.SetChargingProfile(evse_id=1, charging_profile=payload))

    async def slot_end(self, station_id: str, timeslot: int) -> tuple[str, object]:
        """The gateway's slot clock: DataTransfer SlotEnd (the simulator steps; a charger may ignore it)."""
        return await self._call(station_id, lambda s: s._call.DataTransfer(
            vendor_id=mapping.VENDOR_ID, message_id=mapping.SLOT_END_MESSAGE, data=json.dumps({"timeslot": timeslot})))

    async def clear_profile(self, station_id: str, profile_id: int) -> tuple[str, object]:
        if self.versions.get(station_id) == mapping.OCPP16:
            return await self._call(station_id, lambda s: s._call.ClearChargingProfile(id=profile_id))
        return await self._call(station_id, lambda s: s._call.ClearChargingProfile(charging_profile_id=profile_id))


def _same(expected: str, given: str) -> bool:
    import hmac

    return hmac.compare_digest(expected.encode(), given.encode())


def read_lines_file(path: str) -> list[str]:
    """Non-empty lines without # comments (id token allowlists)."""
    from pathlib import Path

    lines = [line.split("#", 1)[0].strip() for line in Path(path).read_text().splitlines()]
    return [line for line in lines if line]


def read_credentials(path: str) -> dict[str, str]:
    """`station_id password` per line (security profiles 1 and 2); ValueError naming the file and line."""
    from pathlib import Path

    credentials = {}
    for number, line in enumerate(Path(path).read_text().splitlines(), 1):
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        parts = text.split()
        if len(parts) != 2:
            raise ValueError(f"{path}:{number}: expected `station_id password`, got {len(parts)} fields")
        credentials[parts[0]] = parts[1]
    return credentials

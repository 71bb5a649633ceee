"""The gateway's OCPP endpoint (v2g_ros/graph/ocpp/central.py) against the library's own charge
points and raw websockets, no ROS: subprotocols, refused stations, CALLERRORs, security profiles 1
and 2 (trustme certificates), and the slot's profile as each version's schema takes it."""

from __future__ import annotations

import asyncio
import base64
import json
import logging
import ssl
from contextlib import asynccontextmanager

import pytest
import trustme
import websockets
from ocpp.routing import on

from v2g_ros.graph.ocpp import central

STATION = "cs_0001"
PASSWORD = "correct-horse-battery"


@asynccontextmanager
async def endpoint(credentials=None, ssl_context=None, id_tokens=None):
    events, counters = [], []
    system = central.CentralSystem({STATION}, events.append, counters.append, "ocpp", id_tokens, credentials, 5.0)
    await system.start("127.0.0.1", 0, ssl_context)
    try:
        yield system, events, counters
    finally:
        await system.close()


def url(system, scheme="ws", station=STATION) -> str:
    return f"{scheme}://127.0.0.1:{system.port}/ocpp/{station}"


def basic(password: str, user: str = STATION) -> dict:
    return {"Authorization": "Basic " + base64.b64encode(f"{user}:{password}".encode()).decode()}


def run(coroutine):
    return asyncio.run(asyncio.wait_for(coroutine, 60))


def test_the_newest_common_subprotocol_is_chosen():
    async def check():
        async with endpoint() as (system, events, _):
            for offered, chosen in ((["ocpp1.6", "ocpp2.0.1"], "ocpp2.0.1"), (["ocpp2.1", "ocpp1.6"], "ocpp2.1"),
                                    (["ocpp1.6"], "ocpp1.6")):
                async with websockets.connect(url(system), subprotocols=offered) as connection:
                    assert connection.subprotocol == chosen
                    await asyncio.sleep(0.05)
            assert [e.values["version"] for e in events if e.kind == "connected"] == ["ocpp2.0.1", "ocpp2.1", "ocpp1.6"]
    run(check())


def test_an_unknown_station_is_refused_at_connection():
    async def check():
        async with endpoint() as (system, events, counters):
            with pytest.raises(websockets.exceptions.InvalidStatus, match="404"):
                async with websockets.connect(url(system, station="cs_9999"), subprotocols=["ocpp2.1"]):
                    pass
            assert counters == ["stations_refused"] and events == []
    run(check())


def test_malformed_frames_and_unknown_actions_get_a_callerror():
    async def check():
        async with endpoint() as (system, _, counters):
            async with websockets.connect(url(system), subprotocols=["ocpp2.0.1"]) as connection:
                answers = []
                for frame in ("not json", json.dumps({"an": "object"}), json.dumps([2, "id-1", "NoSuchAction", {}]),
                              json.dumps([2, "id-2", "BootNotification", {"reason": "PowerUp"}]),
                              json.dumps([9, "id-3"])):
                    await connection.send(frame)
                    answers.append(json.loads(await connection.recv()))
            assert all(answer[0] == 4 for answer in answers)  # CALLERROR
            assert [answer[1] for answer in answers] == ["-1", "-1", "id-1", "id-2", "id-3"]
            assert answers[0][2] == "FormatViolation" and answers[1][2] == "ProtocolError"
            assert answers[2][2] in ("NotImplemented", "NotSupported")
            assert answers[3][2] == "ProtocolError"  # a required field missing (OCPP: payload incomplete)
            assert "call_errors_FormatViolation" in counters
    run(check())


def test_security_profile_1_basic_auth_and_the_password_is_never_logged(caplog):
    caplog.set_level(logging.DEBUG)

    async def check():
        async with endpoint(credentials={STATION: PASSWORD}) as (system, events, counters):
            for headers in ({}, basic("wrong"), basic(PASSWORD, user="cs_0002")):
                with pytest.raises(websockets.exceptions.InvalidStatus, match="401"):
                    async with websockets.connect(url(system), subprotocols=["ocpp2.1"], additional_headers=headers):
                        pass
            async with websockets.connect(url(system), subprotocols=["ocpp2.1"],
                                          additional_headers=basic(PASSWORD)) as connection:
                assert connection.subprotocol == "ocpp2.1"
                await asyncio.sleep(0.05)
            assert counters.count("stations_unauthorised") == 3
            assert [e.kind for e in events][:1] == ["connected"]
    run(check())
    assert PASSWORD not in caplog.text


def test_security_profile_2_tls_with_basic_auth(tmp_path):
    authority = trustme.CA()
    server_context = ssl.create_default_context(ssl.Purpose.CLIENT_AUTH)
    authority.issue_cert("127.0.0.1").configure_cert(server_context)
    client_context = ssl.create_default_context()
    authority.configure_trust(client_context)

    async def check():
        async with endpoint(credentials={STATION: PASSWORD}, ssl_context=server_context) as (system, events, _):
            async with websockets.connect(url(system, "wss"), subprotocols=["ocpp2.0.1"], ssl=client_context,
                                          additional_headers=basic(PASSWORD)) as connection:
                assert connection.subprotocol == "ocpp2.0.1"
                await asyncio.sleep(0.05)
            with pytest.raises(ssl.SSLError):  # a client that does not trust the certificate
                async with websockets.connect(url(system, "wss"), subprotocols=["ocpp2.0.1"],
                                              ssl=ssl.create_default_context(), additional_headers=basic(PASSWORD)):
                    pass
            assert events[0].kind == "connected"
    run(check())


def library_station(version: str, received: list):
    """A charge point of the ocpp library that accepts profiles and keeps what it got."""
    from ocpp import v16, v21, v201

    base = {"ocpp1.6": v16.ChargePoint, "ocpp2.0.1": v201.ChargePoint, "ocpp2.1": v21.ChargePoint}[version]

    class Station(base):
        @on("SetChargingProfile")
        def on_set_charging_profile(self, **payload):
            received.append(payload)
            return self._call_result.SetChargingProfile(status="Accepted")

        @on("ClearChargingProfile")
        def on_clear_charging_profile(self, **payload):
            return self._call_result.ClearChargingProfile(status="Accepted")

    return Station


@pytest.mark.parametrize("version, power_kw, applied_kw", [("ocpp2.1", -5.0, -5.0), ("ocpp2.0.1", -5.0, 0.0),
                                                             ("ocpp1.6", 3.3, 3.3)])
def test_the_slot_profile_passes_each_versions_schema_and_arrives_as_sent(version, power_kw, applied_kw):
    from v2g_ros.graph.ocpp import mapping

    async def check():
        received = []
        async with endpoint() as (system, _, _counters):
            async with websockets.connect(url(system), subprotocols=[version]) as connection:
                station = library_station(version, received)(STATION, connection)
                listener = asyncio.ensure_future(station.start())
                while STATION not in system.stations:
                    await asyncio.sleep(0.01)
                status = await system.set_profile(STATION, power_kw, 9, "42", 3600)
                cleared = await system.clear_profile(STATION, 9)
                listener.cancel()
        assert status == ("Accepted", None) and cleared == ("Accepted", None)
        profile = received[0]["cs_charging_profiles" if version == "ocpp1.6" else "charging_profile"]
        assert mapping.profile_power_kw(version, profile) == pytest.approx(applied_kw)
    run(check())


def test_one_point_six_transactions_become_started_and_ended_events():
    from ocpp import v16

    async def check():
        async with endpoint(id_tokens={"tag-ok"}) as (system, events, _):
            async with websockets.connect(url(system), subprotocols=["ocpp1.6"]) as connection:
                station = v16.ChargePoint(STATION, connection)
                listener = asyncio.ensure_future(station.start())
                refused = await station.call(v16.call.StartTransaction(connector_id=1, id_tag="tag-bad", meter_start=0,
                                                                       timestamp=central.now_iso()))
                started = await station.call(v16.call.StartTransaction(connector_id=1, id_tag="tag-ok", meter_start=1500,
                                                                       timestamp=central.now_iso()))
                await station.call(v16.call.StopTransaction(meter_stop=4500, timestamp=central.now_iso(),
                                                            transaction_id=started.transaction_id))
                listener.cancel()
        assert refused.id_tag_info["status"] == "Invalid" and started.id_tag_info["status"] == "Accepted"
        kinds = [(e.kind, e.transaction_id, e.sample.import_kwh if e.sample else None) for e in events[1:-1]]
        assert kinds == [("started", str(started.transaction_id), 1.5), ("ended", str(started.transaction_id), 4.5)]
    run(check())


@pytest.mark.parametrize("version, expected_kw", [("ocpp2.1", -3.0), ("ocpp2.0.1", 0.0)])
def test_a_simulated_station_discharges_on_2_1_and_only_charges_on_2_0_1(version, expected_kw):
    """The simulator against the endpoint: a discharging slot's profile is a V2X setpoint on 2.1 (the
    EV discharges), clipped to 0 kW on 2.0.1; the slot's report carries the registers and SoC."""
    import numpy as np

    from v2g_ros.core.config import load_config
    from v2g_ros.core.days import build_day
    from v2g_ros.graph.ocpp.station_sim import SimStation, StationOptions

    day = build_day(load_config(), 3)
    fleet = day.scenario.fleet
    # An EV plugged in at slot 0 with room to discharge 3 kW for a slot.
    room_kwh = day.arrival_energy_kwh - fleet.soc_min * fleet.capacity_kwh
    index = int(np.flatnonzero((fleet.arrival_slot == 0) & (room_kwh > 4.0))[0])
    station_id = f"cs_{int(fleet.ev_id[index]):04d}"

    async def check():
        events = []
        system = central.CentralSystem({station_id}, events.append, lambda _name: None, "ocpp")
        await system.start("127.0.0.1", 0)
        station = SimStation(day, index, station_id, StationOptions(version, 3600.0))
        runner = asyncio.ensure_future(station.run(f"ws://127.0.0.1:{system.port}/ocpp", None, None))
        try:
            while not any(e.kind == "started" for e in events):
                await asyncio.sleep(0.01)
            started = next(e for e in events if e.kind == "started")
            status = await system.set_profile(station_id, -3.0, 1, started.transaction_id, 1)
            while not any(e.kind in ("meter", "ended") for e in events):
                await asyncio.sleep(0.01)
        finally:
            runner.cancel()
            await system.close()
        report = next(e for e in events if e.kind in ("meter", "ended"))
        return status, started.sample, report.sample

    status, start, end = run(check())
    assert status == ("Accepted", None)
    assert end.power_kw == pytest.approx(expected_kw)
    assert end.export_kwh - start.export_kwh == pytest.approx(max(-expected_kw, 0.0) * day.dt_h)
    assert end.soc_pct <= start.soc_pct


def test_a_simulated_one_point_six_station_speaks_to_the_endpoint_charges_only_and_stops_at_departure(monkeypatch):
    """The 1.6J simulator against the endpoint over an EV's whole session: every call it sends passes
    the 1.6 schema; the transaction id is the gateway's; a charging slot's report carries the registers
    to the Wh's fraction, the power and SoC; a discharging setpoint arrives as 0 W; the departure's
    StopTransaction closes the last slot with the precise register (meterStop is whole Wh); afterwards
    the slot clock steps the idle station and ClearChargingProfile is answered."""
    import numpy as np

    from v2g_ros.core.config import load_config
    from v2g_ros.core.days import build_day
    from v2g_ros.graph.ocpp import mapping
    from v2g_ros.graph.ocpp.station_sim import SimStation, StationOptions

    day = build_day(load_config(), 3)
    fleet = day.scenario.fleet
    charge_kw = 3.3337  # 3333.7 Wh in the hourly slot: meterStop would round it to 3334 Wh
    room_kwh = fleet.soc_max * fleet.capacity_kwh - day.arrival_energy_kwh
    index = int(np.flatnonzero((fleet.arrival_slot == 0) & (room_kwh > 2 * charge_kw) & (fleet.p_charge_max_kw > 4.0)
                               & (fleet.departure_slot > 2))[0])
    station_id = f"cs_{int(fleet.ev_id[index]):04d}"
    departure = int(fleet.departure_slot[index])
    calls = []
    passes = central.passes_call_schema
    monkeypatch.setattr(central, "passes_call_schema",
                        lambda action, payload, version: calls.append((action, passes(action, payload, version)))
                        or calls[-1][1])

    async def check():
        events = []
        system = central.CentralSystem({station_id}, events.append, lambda _name: None, "ocpp")
        await system.start("127.0.0.1", 0)
        station = SimStation(day, index, station_id, StationOptions(mapping.OCPP16, 3600.0))
        runner = asyncio.ensure_future(station.run(f"ws://127.0.0.1:{system.port}/ocpp", None, None))

        async def next_report(seen: int):
            while not any(e.kind in ("meter", "ended") for e in events[seen:]):
                await asyncio.sleep(0.01)
            return next(e for e in events[seen:] if e.kind in ("meter", "ended"))

        try:
            while not any(e.kind == "started" for e in events):
                await asyncio.sleep(0.01)
            started = next(e for e in events if e.kind == "started")
            answers, reports = [], []
            for slot in range(departure):  # charge, then discharge (clipped to 0), then idle to the departure
                power_kw = (charge_kw, -3.0)[slot] if slot < 2 else 0.0
                seen = len(events)
                answers.append(await system.set_profile(station_id, mapping.applied_for_version(power_kw, "ocpp1.6"),
                                                        1, started.transaction_id, 1))
                reports.append(await next_report(seen))
            clock = await system.slot_end(station_id, departure)
            cleared = await system.clear_profile(station_id, 1)
        finally:
            runner.cancel()
            await system.close()
        return started, answers, reports, clock, cleared, events

    started, answers, reports, clock, cleared, events = run(check())
    assert calls and all(passed for _, passed in calls)
    assert {action for action, _ in calls} == {"BootNotification", "StatusNotification", "Authorize", "StartTransaction",
                                               "MeterValues", "StopTransaction"}
    assert started.transaction_id == "1" and started.sample == mapping.MeterSample(import_kwh=0.0)  # meterStart 0 Wh
    assert answers == [("Accepted", None)] * departure
    capacity_kwh = float(fleet.capacity_kwh[index])
    soc_start_pct = float(day.arrival_energy_kwh[index]) / capacity_kwh * 100.0
    first, second = reports[0].sample, reports[1].sample
    assert reports[0].kind == "meter" and reports[0].transaction_id == "1"
    assert first.import_kwh == pytest.approx(charge_kw * day.dt_h, abs=1e-12) and first.export_kwh == 0.0
    assert first.power_kw == pytest.approx(charge_kw)
    assert first.soc_pct == pytest.approx(soc_start_pct + day.scenario.eta_charge * charge_kw * day.dt_h
                                          / capacity_kwh * 100.0)
    assert second.power_kw == 0.0 and second.export_kwh == 0.0 and second.soc_pct == pytest.approx(first.soc_pct)
    assert [r.kind for r in reports] == ["meter"] * (departure - 1) + ["ended"]
    assert reports[-1].transaction_id == "1" and reports[-1].sample.import_kwh == pytest.approx(charge_kw, abs=1e-12)
    assert [e.values["connector_status"] for e in events if e.kind == "status"] == ["Occupied", "Occupied",
                                                                                   "Available"]
    assert clock == ("Accepted", {"plugged": False}) and cleared == ("Accepted", None)


def test_a_one_point_six_station_that_dropped_its_link_comes_back_in_its_transaction(monkeypatch):
    """The simulator's dropped link on 1.6J: after slot 0's report it goes away for
    DROPPED_LINK_AWAY_SLOTS wall slots, then boots again and goes on with the gateway's transaction
    (StatusNotification Charging, a MeterValues reading of that transaction; no new StartTransaction)."""
    import numpy as np

    from v2g_ros.core.config import load_config
    from v2g_ros.core.days import build_day
    from v2g_ros.graph.ocpp import mapping
    from v2g_ros.graph.ocpp.station_sim import DROPPED_LINK_AWAY_SLOTS, SimStation, StationOptions

    day = build_day(load_config(), 3)
    fleet = day.scenario.fleet
    index = int(np.flatnonzero((fleet.arrival_slot == 0) & (fleet.departure_slot > 2))[0])
    station_id = f"cs_{int(fleet.ev_id[index]):04d}"
    time_scale = 3600.0 * 4  # a wall slot of 0.25 s
    # the waits the station asks for: its time away is one of them (the wall clock would race the test's polling)
    waits_s, asyncio_sleep = [], asyncio.sleep

    async def recorded_sleep(delay, *args, **kwargs):
        waits_s.append(delay)
        return await asyncio_sleep(delay, *args, **kwargs)

    monkeypatch.setattr(asyncio, "sleep", recorded_sleep)

    async def check():
        events = []
        system = central.CentralSystem({station_id}, events.append, lambda _name: None, "ocpp")
        await system.start("127.0.0.1", 0)
        options = StationOptions(mapping.OCPP16, time_scale, disconnect_after_slot=0)
        station = SimStation(day, index, station_id, options)
        runner = asyncio.ensure_future(station.run(f"ws://127.0.0.1:{system.port}/ocpp", None, None))
        try:
            while not any(e.kind == "started" for e in events):
                await asyncio.sleep(0.01)
            started = next(e for e in events if e.kind == "started")
            await system.set_profile(station_id, 1.0, 1, started.transaction_id, 1)
            while not any(e.kind == "disconnected" for e in events):
                await asyncio.sleep(0.01)
            while sum(e.kind == "connected" for e in events) < 2 or events[-1].kind != "meter":
                await asyncio.sleep(0.01)
            seen = list(events)  # before the shutdown's own events
        finally:
            runner.cancel()
            await system.close()
        return seen

    events = run(check())
    kinds = [e.kind for e in events]
    back = len(kinds) - 1 - kinds[::-1].index("connected")
    assert kinds.count("started") == 1 and kinds[back + 1:] == ["status", "meter"]
    assert events[back + 1].values["connector_status"] == "Occupied" and events[-1].transaction_id == "1"
    assert events[-1].sample.import_kwh == pytest.approx(1.0 * day.dt_h)  # the register slot 0 left
    away_s = DROPPED_LINK_AWAY_SLOTS * 3600.0 * day.dt_h / time_scale  # 0.75 s
    assert any(wait == pytest.approx(away_s) for wait in waits_s)


def test_credentials_and_id_tokens_come_from_files_and_a_bad_line_names_file_and_line(tmp_path):
    path = tmp_path / "credentials.txt"
    path.write_text(f"# station password\n{STATION} {PASSWORD}\n\ncs_0002 other  # comment\n")
    assert central.read_credentials(str(path)) == {STATION: PASSWORD, "cs_0002": "other"}
    path.write_text(f"{STATION}\n")
    with pytest.raises(ValueError, match=r"credentials.txt:1: expected `station_id password`, got 1 fields"):
        central.read_credentials(str(path))
    tokens = tmp_path / "tokens.txt"
    tokens.write_text("tag-a\n# no\n tag-b \n")
    assert central.read_lines_file(str(tokens)) == ["tag-a", "tag-b"]


def _charger_calls() -> list[tuple[str, str, dict]]:
    """(version, action, a valid camelCase payload) for every call the gateway handles."""
    now = "2026-12-20T02:00:00.123456+00:00"
    sampled = [{"value": 1500.0, "measurand": "Energy.Active.Import.Register", "unitOfMeasure": {"unit": "Wh"}},
               {"value": 7000, "measurand": "Power.Active.Import", "unitOfMeasure": {"unit": "W", "multiplier": 0}},
               {"value": 55.5, "measurand": "SoC", "unitOfMeasure": {"unit": "Percent"}}]
    meter = [{"timestamp": now, "sampledValue": sampled}]
    needs = {"departureTime": now, "requestedEnergyTransfer": "AC_three_phase",
             "acChargingParameters": {"energyAmount": 20000, "evMinCurrent": 6, "evMaxCurrent": 32, "evMaxVoltage": 400}}
    transaction = {"eventType": "Updated", "timestamp": now, "triggerReason": "ChargingRateChanged", "seqNo": 3,
                   "transactionInfo": {"transactionId": "cs_0001-3"}, "evse": {"id": 1, "connectorId": 1},
                   "meterValue": meter, "idToken": {"idToken": "v2g_ros_sim", "type": "Central"}}
    calls = []
    for version in ("2.1", "2.0.1"):
        calls += [(version, "BootNotification", {"chargingStation": {"model": "m", "vendorName": "v"}, "reason": "PowerUp"}),
                  (version, "Heartbeat", {}),
                  (version, "StatusNotification", {"timestamp": now, "connectorStatus": "Occupied", "evseId": 1,
                                                   "connectorId": 1}),
                  (version, "Authorize", {"idToken": {"idToken": "tag", "type": "Central"}}),
                  (version, "NotifyEVChargingNeeds", {"chargingNeeds": needs, "evseId": 1}),
                  (version, "MeterValues", {"evseId": 1, "meterValue": meter}),
                  (version, "TransactionEvent", transaction)]
    meter16 = [{"timestamp": now, "sampledValue": [{"value": "1500", "measurand": "Energy.Active.Import.Register",
                                                    "unit": "Wh"}]}]
    calls += [("1.6", "BootNotification", {"chargePointVendor": "v", "chargePointModel": "m"}),
              ("1.6", "Heartbeat", {}),
              ("1.6", "StatusNotification", {"connectorId": 1, "errorCode": "NoError", "status": "Charging"}),
              ("1.6", "Authorize", {"idTag": "tag"}),
              ("1.6", "StartTransaction", {"connectorId": 1, "idTag": "tag", "meterStart": 1500, "timestamp": now}),
              ("1.6", "MeterValues", {"connectorId": 1, "transactionId": 7, "meterValue": meter16}),
              ("1.6", "StopTransaction", {"meterStop": 4500, "timestamp": now, "transactionId": 7,
                                          "transactionData": meter16})]
    return calls


def _mutations(payload):
    """The payload broken in every place: each value replaced by values of other types (a float with
    no fraction where an integer belongs, an overlong string), an unknown key added to each object,
    each key dropped."""
    import copy

    def at(root, path):
        for part in path:
            root = root[part]
        return root

    def paths(node, path=()):
        yield path
        children = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
        for key, child in children:
            yield from paths(child, (*path, key))

    for path in paths(payload):
        node = at(payload, path)
        for replacement in ("x" * 2000, 3.0, 3.5, -1, True, None, [], {}) if path else ():
            mutated = copy.deepcopy(payload)
            at(mutated, path[:-1])[path[-1]] = replacement
            yield mutated
        if isinstance(node, dict):
            mutated = copy.deepcopy(payload)
            at(mutated, path)["unknownField"] = 1
            yield mutated
            for key in node:
                mutated = copy.deepcopy(payload)
                del at(mutated, path)[key]
                yield mutated


def test_the_compiled_schema_check_agrees_with_the_librarys_on_valid_and_broken_calls():
    """passes_call_schema is the gateway's check of every charger call; it must accept exactly what
    the library's validator accepts (a call it refuses goes to the library for its error)."""
    from ocpp.messages import MessageType, get_validator

    checked = 0
    for version, action, payload in _charger_calls():
        library = get_validator(MessageType.Call, action, version)
        assert library.is_valid(payload) and central.passes_call_schema(action, payload, version), (version, action)
        for broken in _mutations(payload):
            assert central.passes_call_schema(action, broken, version) == library.is_valid(broken), \
                (version, action, broken)
            checked += 1
    assert checked > 1000


def test_a_call_against_its_schema_gets_the_librarys_callerror_and_a_valid_one_its_answer():
    async def check():
        async with endpoint() as (system, _, _counters):
            async with websockets.connect(url(system), subprotocols=["ocpp2.1"]) as connection:
                answers = []
                status = {"timestamp": central.now_iso(), "connectorStatus": "Occupied", "evseId": 1, "connectorId": 1}
                for payload in (status, status | {"evseId": 1.0}, status | {"evseId": "1"}, status | {"extra": 1}):
                    await connection.send(json.dumps([2, "id", "StatusNotification", payload]))
                    answers.append(json.loads(await connection.recv()))
        assert answers[0] == [3, "id", {}]
        assert [answer[2] for answer in answers[1:]] == ["TypeConstraintViolation", "TypeConstraintViolation",
                                                         "FormatViolation"]
    run(check())

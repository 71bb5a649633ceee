"""ocpp_station_sim: simulated OCPP charge points, one per EV of a day, the battery model behind
each (v2g_ros/graph/ocpp/station_sim.py, docs/chargers.md). Not a ROS node: command-line options."""

from __future__ import annotations

import argparse
import asyncio
import signal
import sys

from v2g_ros.graph.ocpp import mapping


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", default="", help="scenario YAML (default: config/scenario_default.yaml)")
    parser.add_argument("--seed", type=int, default=-1, help="day seed (default: the config's seed)")
    parser.add_argument("--day-file", default="", help="the day as .npz (v2g bringup writes one); overrides config/seed")
    parser.add_argument("--url", default="ws://127.0.0.1:9000/ocpp", help="the gateway's URL before /<station id>")
    parser.add_argument("--eva-ids", type=int, nargs="*", default=[], help="EVAs whose EVs get a station (default: all)")
    parser.add_argument("--station-prefix", default="cs_", help="station id of EV NNNN: <prefix>NNNN")
    parser.add_argument("--version", default=mapping.OCPP21, choices=mapping.SUBPROTOCOLS,
                        help="OCPP version offered (ocpp1.6: 1.6J)")
    parser.add_argument("--time-scale", type=float, default=1.0, help="simulated seconds per wall-clock second")
    parser.add_argument("--credentials-file", default="", help="`station_id password` a line (basic auth)")
    parser.add_argument("--ca-file", default="", help="CA certificate to trust for wss://")
    parser.add_argument("--reject-profiles", type=int, nargs="*", default=[],
                        help="EV ids whose stations reject profiles and charge at their limit (fault tests)")
    parser.add_argument("--disconnect-after-slot", type=str, nargs="*", default=[], metavar="EV:SLOT",
                        help="drop EV's link after this slot's report, reconnect 3 slots later (fault tests)")
    parser.add_argument("--wrong-readings", type=str, nargs="*", default=[], metavar="EV:SLOT",
                        help="EV's station sends readings that make no sense in this slot (fault tests)")


async def run(args: argparse.Namespace) -> int:
    import ssl

    import numpy as np

    from v2g_ros.core.config import load_config
    from v2g_ros.core.days import build_day, load_day
    from v2g_ros.graph.ocpp.central import read_credentials
    from v2g_ros.graph.ocpp.station_sim import SimStation, StationOptions, station_id_of

    if args.day_file:
        day = load_day(args.day_file)
    else:
        config = load_config(args.config or None)
        day = build_day(config, args.seed if args.seed >= 0 else config.seed)
    fleet = day.scenario.fleet
    index = np.flatnonzero(np.isin(fleet.eva_index, args.eva_ids)) if args.eva_ids else np.arange(fleet.ev_id.size)
    credentials = read_credentials(args.credentials_file) if args.credentials_file else {}
    ssl_context = ssl.create_default_context(cafile=args.ca_file) if args.ca_file else None
    def ev_slots(items: list[str]) -> dict[int, int]:
        return {int(item.split(":")[0]): int(item.split(":")[1]) for item in items}

    disconnect, wrong = ev_slots(args.disconnect_after_slot), ev_slots(args.wrong_readings)
    stations = []
    for n in index:
        ev_id = int(fleet.ev_id[n])
        station_id = station_id_of(args.station_prefix, ev_id)
        options = StationOptions(args.version, args.time_scale, ev_id in args.reject_profiles,
                                 disconnect.get(ev_id, -1), wrong.get(ev_id, -1))
        stations.append((SimStation(day, int(n), station_id, options), credentials.get(station_id)))
    print(f"ocpp_station_sim: {len(stations)} stations ({args.version}) to {args.url}", flush=True)
    tasks = [asyncio.ensure_future(s.run(args.url, ssl_context, password)) for s, password in stations]
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, lambda: [t.cancel() for t in tasks])
    try:
        await asyncio.gather(*tasks)
    except asyncio.CancelledError:
        return 0
    print(f"ocpp_station_sim: day done, {sum(s.profiles_applied for s, _ in stations)} profiles applied", flush=True)
    return 0


def main(argv=None) -> int:
    import logging

    parser = argparse.ArgumentParser(prog="ocpp_station_sim", description=__doc__.splitlines()[0])
    add_arguments(parser)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(name)s: %(message)s")
    return asyncio.run(run(args))


if __name__ == "__main__":
    sys.exit(main())

"""ocpp_gateway node: an OCPP central system (2.1, 2.0.1, 1.6J) whose chargers' EVs stand in the
graph where ev_battery's EV nodes stand. The logic is in v2g_ros/graph/ocpp/ (docs/chargers.md)."""

import sys

from v2g_ros.graph.entry import NodeParameter
from v2g_ros.graph.run import run_node


def main(argv=None) -> int:
    parameters = (
        NodeParameter("eva_ids", [-1], "EVAs whose EVs the gateway hosts ([-1]: every EVA)"),
        NodeParameter("ev_ids", [-1], "EV ids to host ([-1]: every EV of those EVAs)"),
        NodeParameter("host", "127.0.0.1", "address the central system listens on"),
        NodeParameter("port", 9000, "websocket port (0: any free one, logged)", minimum=0),
        NodeParameter("path_prefix", "ocpp", "URL path before the station id: ws://host:port/<path_prefix>/<station id>"),
        NodeParameter("station_prefix", "cs_", "station id of EV NNNN: <station_prefix>NNNN (others are refused)"),
        NodeParameter("id_tokens_file", "", "id tokens Authorize and transactions accept, one a line (empty: any)"),
        NodeParameter("credentials_file", "", "`station_id password` a line: HTTP basic auth (security profile 1; "
                                              "with TLS 2); empty: none"),
        NodeParameter("tls_cert_file", "", "PEM certificate chain for wss:// (security profile 2); empty: ws://"),
        NodeParameter("tls_key_file", "", "PEM private key of tls_cert_file"),
        NodeParameter("time_scale", 1.0, "simulated seconds per wall-clock second (the DSO's): profile durations, "
                                         "departure times", minimum=0.0, above_minimum=True),
        NodeParameter("power_tolerance", 0.1, "a metered power beyond the charger's limit by more than this fraction "
                                              "is rejected", minimum=0.0),
        NodeParameter("energy_resolution_kwh", 1e-6, "the meters' resolution: a reading this close to the battery "
                                                     "model's step confirms the model's value", minimum=0.0),
        NodeParameter("response_timeout_s", 10.0, "wait for a charger's answer to a call, s", minimum=0.0,
                      above_minimum=True),
        NodeParameter("result_dir", "", "write each EVA host's counters and profile latencies as "
                                        "ev_host_<i>.json here at the day's end"),
    )

    def make(day, v, options):
        import logging
        import ssl
        from pathlib import Path

        import numpy as np

        from v2g_ros.graph.lockstep import Diagnostics
        from v2g_ros.graph.ev_nodes import SharedSlotData
        from v2g_ros.graph.ocpp import central
        from v2g_ros.graph.ocpp.gateway_node import GATEWAY_COUNTERS, OcppEvNode, OcppGateway, OcppHostNode
        from v2g_ros.graph.ocpp.station_sim import station_id_of
        from v2g_ros.graph.signing import process_trust

        logging.basicConfig(level=logging.WARNING, format="%(name)s: %(message)s")  # the library logs every frame at INFO
        fleet = day.scenario.fleet
        eva_ids = list(range(day.n_eva)) if list(v["eva_ids"]) == [-1] else [int(g) for g in v["eva_ids"]]
        wanted = {int(e) for e in v["ev_ids"]} - {-1}
        unknown = sorted(wanted - {int(e) for e in fleet.ev_id[np.isin(fleet.eva_index, eva_ids)]}) if wanted else []
        if unknown:
            raise ValueError(f"ocpp_gateway parameter ev_ids: EVs {unknown} do not belong to EVAs {eva_ids}")
        if bool(v["tls_cert_file"]) != bool(v["tls_key_file"]):
            raise ValueError("ocpp_gateway parameters tls_cert_file and tls_key_file: give both or neither")
        ssl_context = None
        if v["tls_cert_file"]:
            ssl_context = ssl.create_default_context(ssl.Purpose.CLIENT_AUTH)
            ssl_context.load_cert_chain(v["tls_cert_file"], v["tls_key_file"])
        credentials = central.read_credentials(v["credentials_file"]) if v["credentials_file"] else None
        id_tokens = set(central.read_lines_file(v["id_tokens_file"])) if v["id_tokens_file"] else None
        diagnostics = Diagnostics(GATEWAY_COUNTERS)
        trust = process_trust(v, [])  # each EV node loads its own identity, as ev_battery's do
        gateway = OcppGateway(day, diagnostics, float(v["time_scale"]), float(v["power_tolerance"]),
                              float(v["energy_resolution_kwh"]))
        nodes = []
        for n, eva_id in enumerate(eva_ids):
            result = str(Path(v["result_dir"]) / f"ev_host_{eva_id}.json") if v["result_dir"] else ""
            host = OcppHostNode(eva_id, diagnostics, result, gateway, pump=n == 0, trust=trust, **options)
            shared = SharedSlotData(day, eva_id, trust, diagnostics)
            index = [i for i in day.ev_index_of_eva(eva_id) if not wanted or int(fleet.ev_id[i]) in wanted]
            evs = []
            for i in index:
                station_id = station_id_of(v["station_prefix"], int(fleet.ev_id[i]))
                ev = OcppEvNode(day, int(i), diagnostics, shared, gateway, station_id, trust=trust, **options)
                gateway.ev_nodes[station_id] = ev
                evs.append(ev)
            shared.subscribe(host, evs)
            host.ev_nodes = evs
            nodes += [host, *evs]
        port = gateway.start(set(gateway.ev_nodes), v["host"], int(v["port"]), v["path_prefix"], id_tokens,
                             credentials, ssl_context, float(v["response_timeout_s"]))
        scheme = "wss" if ssl_context else "ws"
        print(f"ocpp_gateway: {len(gateway.ev_nodes)} stations, listening on {scheme}://{v['host']}:{port}/"
              f"{v['path_prefix']}/<station id>", flush=True)
        return nodes

    return run_node(argv, "OCPP gateway: chargers (OCPP 2.1, 2.0.1, 1.6J) as the EVs of the graph's EVAs.",
                    "ocpp_gateway", parameters, make)


if __name__ == "__main__":
    sys.exit(main())

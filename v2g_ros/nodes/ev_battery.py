"""ev_battery node: a host of per-EV battery nodes (SOC/SOP/SOH) of one EVA, or its batched EV fleet
node. The logic is in v2g_ros/graph/ (docs/graph.md)."""

import sys

from v2g_ros.graph.entry import NodeParameter
from v2g_ros.graph.run import run_node


def main(argv=None) -> int:
    import numpy as np

    from v2g_ros.graph.ev_nodes import EvBatteryNode, EvFleetNode, EvHostNode, SharedSlotData
    from v2g_ros.graph.lockstep import Diagnostics
    from v2g_ros.graph.signing import process_trust

    parameters = (
        NodeParameter("eva_id", 0, "EVA whose EVs this process hosts", minimum=0),
        NodeParameter("ev_ids", [-1], "EV ids to host ([-1]: every EV of the EVA)"),
        NodeParameter("batched", False, "one EvFleetNode with array messages instead of one node per EV"),
        NodeParameter("byzantine_ev_ids", [-1], "EVs that misbehave in PoS rounds (tests; [-1]: none)"),
        NodeParameter("result_path", "", "write the host's diagnostics counters as JSON here at the day's end"),
    )

    def make(day, v, options):
        eva_id = int(v["eva_id"])
        diagnostics = Diagnostics(["setpoints_applied"])
        index = day.ev_index_of_eva(eva_id)
        wanted = [int(e) for e in v["ev_ids"]]
        if wanted != [-1]:
            position = {int(day.scenario.fleet.ev_id[n]): n for n in index}
            unknown = sorted(set(wanted) - position.keys())
            if unknown:
                raise ValueError(f"ev_battery parameter ev_ids: EVs {unknown} do not belong to EVA {eva_id}")
            index = np.array([position[e] for e in wanted])
        trust = process_trust(v, [])  # each EV node loads its own identity
        host = EvHostNode(eva_id, diagnostics, v["result_path"], trust=trust, **options)
        if v["batched"]:
            evs = [EvFleetNode(day, eva_id, diagnostics, trust=trust, **options)]
        else:
            byzantine = {int(e) for e in v["byzantine_ev_ids"]} - {-1}
            shared = SharedSlotData(day, eva_id, trust, diagnostics)
            evs = [EvBatteryNode(day, int(n), diagnostics, int(day.scenario.fleet.ev_id[n]) in byzantine, shared,
                                 trust=trust, **options) for n in index]
            shared.subscribe(host, evs)  # the PoS broadcasts: one subscription per process, not per EV
        host.ev_nodes = evs
        return [host, *evs]

    return run_node(argv, "EV battery host: per-EV battery nodes (SOC/SOP/SOH) of one EVA in one process.",
                    "ev_battery", parameters, make)


if __name__ == "__main__":
    sys.exit(main())

"""pos_allocator node: one EVA's PoS allocator: collects its EVs' states, runs the PoS rounds with
them, publishes per-EV setpoints and the EVA state. The logic is in v2g_ros/graph/ (docs/graph.md)."""

import sys

from v2g_ros.graph.entry import NodeParameter
from v2g_ros.graph.run import TIMEOUT_PARAMETERS, check_timeouts, run_node


def main(argv=None) -> int:
    from v2g_ros.graph import topics
    from v2g_ros.graph.allocator_node import PosAllocatorNode
    from v2g_ros.graph.signing import process_trust

    parameters = TIMEOUT_PARAMETERS + (
        NodeParameter("eva_id", 0, "index of the EVA", minimum=0),
        NodeParameter("startup_timeout_s", 120.0, "slot 0's waits for the EVs and the agent (process start), s",
                      minimum=0.0, above_minimum=True),
        NodeParameter("result_path", "", "write the EVA's day (per-EV energies and powers) as .npz here"),
    )

    def make(day, v, options):
        check_timeouts(day, v)
        trust = process_trust(v, [topics.allocator_name(int(v["eva_id"]))])
        return [PosAllocatorNode(day, int(v["eva_id"]), bool(v["batched"]), float(v["ev_timeout_s"]),
                                 float(v["agent_timeout_s"]), v["result_path"], v["consensus"],
                                 float(v["pos_round_timeout_s"]), float(v["startup_timeout_s"]), trust=trust,
                                 **options)]

    return run_node(argv, "PoS allocator node: splits the EVA setpoint over its EVs and reports the EVA state.",
                    "pos_allocator", parameters, make)


if __name__ == "__main__":
    sys.exit(main())

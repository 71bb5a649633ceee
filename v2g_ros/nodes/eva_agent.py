"""eva_agent node: one EVA's MACPO agent: grid state and EVA ledger in, EVA setpoint out (or a
documented fallback policy); with trainer:=true it acts with the trainer's policy versions and
publishes RolloutTransitions (docs/bags.md). The node is v2g_ros.graph.agent_node; this executable
hands it its training session, v2g_ros.training.session (training sits above the graph layer)."""

import sys

from v2g_ros.graph.entry import NodeParameter
from v2g_ros.graph.run import run_node
from v2g_ros.training.session import TRAINING_PARAMETERS, attach_training


def main(argv=None) -> int:
    from v2g_ros.graph import topics
    from v2g_ros.graph.agent_node import EvaAgentNode, GraphPolicy
    from v2g_ros.graph.signing import process_trust

    parameters = (
        NodeParameter("eva_id", 0, "index of the EVA this agent controls", minimum=0),
        NodeParameter("policy", "checkpoint",
                      "checkpoint (MACPO), flat_load | flat_deadline (the rules), or the fallbacks zero | uncontrolled"),
        NodeParameter("checkpoint", "", "MACPO checkpoint (empty: the shipped checkpoints/macpo_default.pt)"),
    ) + TRAINING_PARAMETERS  # listed in --help; the training session declares and reads them itself

    def make(day, v, options):
        eva_id = int(v["eva_id"])
        trust = process_trust(v, [topics.agent_name(eva_id)])
        return [EvaAgentNode(day, eva_id, GraphPolicy(day, eva_id, v["policy"], v["checkpoint"]), attach_training,
                             trust=trust, **options)]

    return run_node(argv, "EVA agent node: MACPO policy turning grid and EVA state into an EVA setpoint.",
                    "eva_agent", parameters, make)


if __name__ == "__main__":
    sys.exit(main())

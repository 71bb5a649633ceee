"""eva_agent node: one EVA's MACPO agent: grid state and EVA ledger in, EVA setpoint out (or a
documented fallback policy); with trainer:=true it acts with the trainer's policy versions and
publishes RolloutTransitions (docs/bags.md). The node is v2g_ros.graph.agent_node; this executable
hands it its training session, v2g_ros.training.session (training sits above the graph layer)."""

import sys

from v2g_ros.graph.run import eva_agent_main
from v2g_ros.training.session import TRAINING_PARAMETERS, attach_training


def main(argv=None) -> int:
    return eva_agent_main(argv, TRAINING_PARAMETERS, attach_training)


if __name__ == "__main__":
    sys.exit(main())

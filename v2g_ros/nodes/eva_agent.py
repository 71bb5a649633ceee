"""eva_agent node: one EVA's MACPO agent: grid state and EVA ledger in, EVA setpoint out (or a documented fallback policy); with trainer:=true it acts with the trainer's policy versions and publishes RolloutTransitions (docs/bags.md). The logic is in v2g_ros/graph/ (docs/graph.md)."""

import sys

from v2g_ros.graph.run import eva_agent_main as main

if __name__ == "__main__":
    sys.exit(main())

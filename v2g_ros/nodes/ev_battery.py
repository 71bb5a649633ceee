"""ev_battery node: a host of per-EV battery nodes (SOC/SOP/SOH) of one EVA, or its batched EV fleet
node. The logic is in v2g_ros/graph/ (docs/graph.md)."""

import sys

from v2g_ros.graph.run import ev_battery_main as main

if __name__ == "__main__":
    sys.exit(main())

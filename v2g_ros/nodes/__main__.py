"""`python -m v2g_ros.nodes NODE [--ros-args ...]`: run one graph executable by name (what the launch
plan, v2g_ros.graph.launch, starts; the same entry points as the installed executables)."""

import importlib
import sys

GRAPH_EXECUTABLES = ("dso_grid", "eva_agent", "pos_allocator", "ev_battery", "ocpp_gateway", "ocpp_station_sim")

if __name__ == "__main__":
    if len(sys.argv) < 2 or sys.argv[1] not in GRAPH_EXECUTABLES:
        sys.exit(f"usage: python -m v2g_ros.nodes {{{'|'.join(GRAPH_EXECUTABLES)}}} [--ros-args ...]")
    # Only the chosen executable's module: a process imports what its own node needs.
    sys.exit(importlib.import_module(f"v2g_ros.nodes.{sys.argv[1]}").main(sys.argv[2:]))

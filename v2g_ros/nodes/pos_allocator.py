"""pos_allocator node: one EVA's PoS allocator: collects its EVs' states, runs the PoS rounds with
them, publishes per-EV setpoints and the EVA state. The logic is in v2g_ros/graph/ (docs/graph.md)."""

import sys

from v2g_ros.graph.run import pos_allocator_main as main

if __name__ == "__main__":
    sys.exit(main())

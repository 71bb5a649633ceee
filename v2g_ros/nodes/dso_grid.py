"""dso_grid node: the grid operator (DSO): owns simulated time, closes each slot, projects the EVAs'
setpoints onto the grid limit and publishes the day's indices. The logic is in v2g_ros/graph/
(docs/graph.md)."""

import sys

from v2g_ros.graph.run import dso_grid_main as main

if __name__ == "__main__":
    sys.exit(main())

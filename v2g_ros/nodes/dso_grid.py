"""dso_grid node: the grid operator (DSO): owns simulated time, closes each slot, projects the EVAs'
setpoints onto the grid limit and publishes the day's indices. The logic is in v2g_ros/graph/
(docs/graph.md)."""

import sys

from v2g_ros.graph.entry import NodeParameter
from v2g_ros.graph.run import TIMEOUT_PARAMETERS, check_timeouts, run_node


def main(argv=None) -> int:
    from v2g_ros.graph import topics
    from v2g_ros.graph.dso_node import DsoGridNode
    from v2g_ros.graph.signing import process_trust

    parameters = TIMEOUT_PARAMETERS + (
        NodeParameter("startup_timeout_s", 120.0, "longest wait for the first reports (process start), s",
                      minimum=0.0, above_minimum=True),
        NodeParameter("result_path", "", "write the day's indices as JSON here (empty: do not)"),
        NodeParameter("day", 0, "index of the simulated day, carried in the messages", minimum=0),
        NodeParameter("slot_period_s", 0.0, "open a slot no sooner than this after the previous one, s (0: at once)",
                      minimum=0.0),
        NodeParameter("clock", "lockstep", "lockstep: open each slot once the previous one closed; wall: slot k opens "
                                           "at the opening of slot 0 + k dt / time_scale (real chargers)"),
        NodeParameter("time_scale", 1.0, "with clock wall: simulated seconds per wall-clock second", minimum=0.0,
                      above_minimum=True),
    )

    def make(day, v, options):
        check_timeouts(day, v)
        trust = process_trust(v, [topics.DSO_NAME])
        return [DsoGridNode(day, float(v["slot_timeout_s"]), float(v["startup_timeout_s"]), v["result_path"],
                            int(v["day"]), float(v["slot_period_s"]), v["clock"], float(v["time_scale"]),
                            trust=trust, **options)]

    return run_node(argv, "DSO grid node: owns simulated time, closes each slot, publishes the day's indices.",
                    "dso_grid", parameters, make)


if __name__ == "__main__":
    sys.exit(main())

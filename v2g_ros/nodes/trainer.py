"""trainer node: MACPO learning from RolloutTransition topics of one or several graphs.

Collects each graph's day (graph_id = one parallel environment), runs the same MACPO update as
`v2g train`, publishes PolicyUpdate (checkpoint bytes, sha256, version) and metrics, and can bag
transitions, updates and metrics to MCAP (v2g_ros.training.trainer, v2g_ros.training.trainer_node). The
protocol the eva_agent nodes follow is in docs/bags.md.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

from v2g_ros.graph.entry import parse_node_args

NODE_NAME = "trainer"
DESCRIPTION = (
    "The MACPO trainer: collects rollout transitions from the eva_agent nodes of one or several graphs, "
    "runs the same update as `v2g train` once every graph delivered a day, and broadcasts the new "
    "weights as PolicyUpdate (version, sha256). See docs/bags.md."
)
EXIT_BAD_INPUT = 2


def main(argv: Sequence[str] | None = None) -> int:
    from v2g_ros.training.trainer_node import add_trainer_options, run_from_options
    from v2g_ros.rl.config import TrainConfigError

    parsed = parse_node_args(argv, DESCRIPTION, prog=NODE_NAME, add_options=add_trainer_options)
    try:
        return run_from_options(parsed.options, ros_args=parsed.ros_args)
    except (TrainConfigError, ValueError, OSError) as error:
        print(f"{NODE_NAME}: {error}", file=sys.stderr)
        return EXIT_BAD_INPUT


if __name__ == "__main__":
    sys.exit(main())

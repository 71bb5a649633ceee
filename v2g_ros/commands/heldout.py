"""Judge strategies on held-out days: the share of the gap between doing nothing and the optimum closed per day.

`v2g heldout` is v2g_ros.rl.heldout (its docstring lists the days, the indices and the options):
e.g. `v2g heldout --policy MHVCS=checkpoints/macpo_days.pt --strategies zero,OPT,MPC --days 100
--json heldout.json --figure heldout_gap.png`.
"""

from __future__ import annotations

from v2g_ros.rl.heldout import add_arguments, run

__all__ = ["add_arguments", "run"]

"""Benchmark of the MPC strategy: wall time of one online day at the default fleet (509 EVs).

    .venv/bin/python bench/bench_mpc.py

The first day includes the DPP compile of the MPC's problem; the second (the next seed) re-solves
the compiled problem every slot. Both run the whole day through the environment as `v2g simulate
--strategy MPC` does (20 solves, the environment's safety layer and allocator).
"""

from __future__ import annotations

import sys
import time
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from v2g_ros.core.baselines.mpc import MpcStrategy  # noqa: E402
from v2g_ros.core.config import load_config  # noqa: E402
from v2g_ros.core.scenario import sample_scenario  # noqa: E402

COMMAND = ".venv/bin/python bench/bench_mpc.py"


def run() -> list[dict]:
    warnings.simplefilter("ignore", UserWarning)
    config = load_config()
    strategy = MpcStrategy(config, config.battery_params)
    rows = []
    for seed, figure in ((config.seed, "first day, incl. DPP compile"),
                         (config.seed + 1, "next day (compiled problem re-solved)")):
        scenario = sample_scenario(config, seed)
        started = time.perf_counter()
        day = strategy(scenario)
        wall_s = time.perf_counter() - started
        rows.append({"benchmark": f"MPC, {scenario.fleet.n_ev} EVs", "figure": f"{figure}: wall time of the day",
                     "value": wall_s, "unit": "s", "command": COMMAND})
        rows.append({"benchmark": f"MPC, {scenario.fleet.n_ev} EVs", "figure": f"{figure}: of which solver (20 solves)",
                     "value": day.solve_time_s, "unit": "s", "command": COMMAND})
    return rows


if __name__ == "__main__":
    for row in run():
        print(f"{row['benchmark']:<16} {row['figure']:<60} {row['value']:8.2f} {row['unit']}")

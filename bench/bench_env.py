"""Environment benchmarks: V2GVecEnv steps per second for the default fleet at B = 1, 5, 64, battery
SOX updates per second for 10,000 EVs, and the estimated environment time of a paper-size training
run (3500 episodes x 20 steps x 5 parallel days, MACPO Section IV-B).

Run: .venv/bin/python bench/bench_env.py   (rows for bench/run_all.py via run())
Times are process CPU time (time.process_time): the env is single-threaded numpy, and CPU time is
less inflated than wall time on a machine shared with other jobs (it still grows when they compete
for caches and cores). The paper-size figure is 3500 times the median CPU time of 60 episodes at
B = 5 (the mean and the 90th percentile are reported beside it): a few episodes slowed by other
jobs then do not move it. (Garbage collection is not a source of spread: an episode allocates few
tracked objects, one generation-0 collection in 50 episodes.)
"""

from __future__ import annotations

import time

import numpy as np

COMMAND = ".venv/bin/python bench/bench_env.py"
PAPER_EPISODES = 3500
PAPER_PARALLEL_DAYS = 5
PAPER_SAMPLE_EPISODES = 60  # episodes measured at B = 5 for the paper-size figure (about 1 s)


def _episode_timings(config, n_days: int, episodes: int) -> dict:
    from v2g_ros.core.env import V2GVecEnv

    env = V2GVecEnv(config, n_days=n_days, seed=0)
    rng = np.random.default_rng(0)
    env.reset()  # warm-up: profiles cache, imports
    reset_s = step_s = last_s = 0.0
    episode_times_s = []
    for _ in range(episodes):
        start = time.process_time()
        env.reset()
        episode_s = time.process_time() - start
        reset_s += episode_s
        for k in range(env.n_slots):
            actions = rng.uniform(-1.0, 1.0, (n_days, env.n_agents))
            start = time.process_time()
            env.step(actions)
            elapsed = time.process_time() - start
            episode_s += elapsed
            if k == env.n_slots - 1:
                last_s += elapsed  # end of day: SOH by age_over_trajectory, F1-F3
            else:
                step_s += elapsed
        episode_times_s.append(episode_s)
    n_slots = env.n_slots
    return {
        "steps_per_s": episodes * n_slots / (reset_s + step_s + last_s),
        "inner_step_ms": 1e3 * step_s / (episodes * (n_slots - 1)),
        "day_end_ms": 1e3 * last_s / episodes,
        "reset_ms": 1e3 * reset_s / episodes,
        "episode_s": float(np.mean(episode_times_s)),
        "median_episode_s": float(np.median(episode_times_s)),
        "p90_episode_s": float(np.percentile(episode_times_s, 90)),
    }


def _sox_updates_per_s(n_ev: int = 10_000, repeats: int = 50) -> float:
    """One SOX update = SOP limits at the current SOC plus the energy step, for every EV."""
    from v2g_ros.core import battery

    params = battery.BatteryParams()
    rng = np.random.default_rng(0)
    capacity = np.full(n_ev, 24.0)
    energy = rng.uniform(0.3, 0.8, n_ev) * capacity
    start = time.process_time()
    for _ in range(repeats):
        charge_kw, discharge_kw = battery.sop_limits_kw(energy / capacity, capacity, params, 1.0, 0.2, 0.9)
        power = rng.uniform(-1.0, 1.0, n_ev) * np.minimum(charge_kw, 6.0)
        energy = np.clip(battery.apply_power_kwh(energy, power, 1.0, 0.95, 0.95), 0.2 * capacity, 0.9 * capacity)
    return n_ev * repeats / (time.process_time() - start)


def run() -> list[dict]:
    from v2g_ros.core.config import load_config

    config = load_config()
    rows = []
    timings = {}
    for n_days, episodes in ((1, 5), (PAPER_PARALLEL_DAYS, PAPER_SAMPLE_EPISODES), (64, 1)):
        timings[n_days] = _episode_timings(config, n_days, episodes)
        t = timings[n_days]
        rows.append({"benchmark": "env", "figure": f"vector steps/s, B = {n_days} (default fleet, 509 EVs)",
                     "value": t["steps_per_s"], "unit": "steps/s", "command": COMMAND})
        rows.append({"benchmark": "env", "figure": f"day-steps/s, B = {n_days}",
                     "value": t["steps_per_s"] * n_days, "unit": "day-steps/s", "command": COMMAND})
        for figure, key in ((f"inner step, B = {n_days}", "inner_step_ms"),
                            (f"end-of-day step (SOH, F1-F3), B = {n_days}", "day_end_ms"),
                            (f"reset (sample {n_days} days), B = {n_days}", "reset_ms")):
            rows.append({"benchmark": "env", "figure": figure, "value": t[key], "unit": "ms", "command": COMMAND})
    rows.append({"benchmark": "env", "figure": "SOX updates/s (SOP + energy step), 10,000 EVs",
                 "value": _sox_updates_per_s(), "unit": "EV-updates/s", "command": COMMAND})
    paper = timings[PAPER_PARALLEL_DAYS]
    rows.append({"benchmark": "env", "figure": "env time of a paper-size run (3500 episodes x 20 steps x 5 days, "
                                               f"median of {PAPER_SAMPLE_EPISODES} episodes; target < 60 s)",
                 "value": paper["median_episode_s"] * PAPER_EPISODES, "unit": "s", "command": COMMAND})
    rows.append({"benchmark": "env", "figure": f"env time of a paper-size run, mean of {PAPER_SAMPLE_EPISODES} episodes",
                 "value": paper["episode_s"] * PAPER_EPISODES, "unit": "s", "command": COMMAND})
    rows.append({"benchmark": "env",
                 "figure": f"env time of a paper-size run, 90th percentile of {PAPER_SAMPLE_EPISODES} episodes",
                 "value": paper["p90_episode_s"] * PAPER_EPISODES, "unit": "s", "command": COMMAND})
    return rows


if __name__ == "__main__":
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repo, when v2g_ros is not installed
    for row in run():
        print(f"{row['figure']}: {row['value']:,.2f} {row['unit']}")

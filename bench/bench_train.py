"""Training benchmarks: MACPO and BL5-PPO episodes per second on the default scenario (5 parallel
days, 20 steps; rollout and update time per iteration separately), the projected wall time of the
paper's 3500-episode budget, and load_policy's inference time per decision (4 EVAs, one call).

CPU time (time.process_time) is reported beside wall time: the machine's 2 cores are shared, so the
wall figures depend on what else runs. process_time counts every thread of the process, and MACPO's
critics run in a second thread during the agents' steps, so its update's wall time can be below its
CPU time when a second core is free. Peak RSS from resource.getrusage.

Run: .venv/bin/python bench/bench_train.py   (rows for bench/run_all.py via run())
"""

from __future__ import annotations

import resource
import tempfile
import time
from pathlib import Path

import numpy as np

COMMAND = ".venv/bin/python bench/bench_train.py"
BENCH_EPISODES = 12
WARMUP_EPISODES = 2
PAPER_EPISODES = 3500
SHIPPED_CHECKPOINT = Path(__file__).resolve().parents[1] / "checkpoints" / "macpo_default.pt"
DEADLINE_CHECKPOINT = SHIPPED_CHECKPOINT.with_name("macpo_deadline.pt")  # corrects the deadline_flat rule
DAYS_CHECKPOINT = SHIPPED_CHECKPOINT.with_name("macpo_days.pt")  # trained on the day distribution (docs/training.md)


def _row(benchmark: str, figure: str, value: float, unit: str) -> dict:
    return {"benchmark": benchmark, "figure": figure, "value": float(value), "unit": unit, "command": COMMAND}


def _training_timings(algo: str) -> dict:
    import torch

    from v2g_ros.rl.config import load_train_config
    from v2g_ros.rl.normalizer import RunningNormalizer
    from v2g_ros.rl.train import TrainingState, default_env_factory, make_algorithm, run_episode

    torch.set_num_threads(1)
    cfg = load_train_config(algo=algo)
    env = default_env_factory(cfg)
    algorithm = make_algorithm(cfg, env)
    state = TrainingState(algorithm, RunningNormalizer.zeros((algorithm.n_policies, env.obs_dim)),
                          RunningNormalizer.zeros((env.global_state_dim,)), np.random.default_rng(0),
                          torch.Generator().manual_seed(0))
    rollout_wall = update_wall = rollout_cpu = update_cpu = 0.0
    for episode in range(WARMUP_EPISODES + BENCH_EPISODES):
        wall, cpu = time.perf_counter(), time.process_time()
        batch, _ = run_episode(env, state, cfg.day_seed(episode))
        wall_mid, cpu_mid = time.perf_counter(), time.process_time()
        algorithm.update(batch, state.rng)
        if episode >= WARMUP_EPISODES:
            rollout_wall += wall_mid - wall
            rollout_cpu += cpu_mid - cpu
            update_wall += time.perf_counter() - wall_mid
            update_cpu += time.process_time() - cpu_mid
    n = BENCH_EPISODES
    return {"rollout_wall_s": rollout_wall / n, "update_wall_s": update_wall / n,
            "rollout_cpu_s": rollout_cpu / n, "update_cpu_s": update_cpu / n}


def _inference_us_per_decision(repeats: int = 2000) -> tuple[float, str]:
    from v2g_ros.rl.checkpoint import load_policy

    if SHIPPED_CHECKPOINT.is_file():
        path, source = SHIPPED_CHECKPOINT, "shipped checkpoint"
    else:  # no trained checkpoint yet: an untrained one of the same shape times the same code
        from v2g_ros.rl.config import TrainConfig
        from v2g_ros.rl.train import train

        path = train(TrainConfig(episodes=1, n_parallel_days=1),
                     Path(tempfile.mkdtemp()) / "bench", progress=False, make_figures=False).policy_path
        source = "untrained checkpoint (no shipped one found)"
    policy = load_policy(path)
    obs = np.random.default_rng(0).normal(size=(policy.n_agents, policy.obs_dim)) * 100.0
    policy(obs)
    start = time.perf_counter()
    for _ in range(repeats):
        policy(obs)
    return 1e6 * (time.perf_counter() - start) / repeats, source


def _scale_free_decision_us(checkpoint: Path, repeats: int = 500) -> float | None:
    """One eva_agent decision with a scale-free checkpoint: the observation from the EVA's ledger
    (graph slot_steps.scale_free_agent_observation), the policy call and, for a checkpoint that
    corrects a rule, the rule's action (its deadline inputs from the ledger), per EVA."""
    from v2g_ros.core import observation
    from v2g_ros.core.config import load_config
    from v2g_ros.core.days import build_day
    from v2g_ros.graph import slot_steps
    from v2g_ros.rl.checkpoint import load_policy

    if not checkpoint.is_file():
        return None
    policy = load_policy(checkpoint)
    day = build_day(load_config(), 0)
    context = slot_steps.day_context(day)
    fleet = day.scenario.fleet
    index = day.ev_index_of_eva(0)
    k = 8
    ledger = {"ev_id": fleet.ev_id[index].astype(np.uint32), "energy_kwh": day.arrival_energy_kwh[index],
              "capacity_kwh": fleet.capacity_kwh[index], "e_min_kwh": day.e_min_kwh[index, k + 1],
              "e_max_kwh": day.e_max_kwh[index, k + 1], "p_charge_max_kw": fleet.p_charge_max_kw[index],
              "p_discharge_max_kw": fleet.p_discharge_max_kw[index],
              "plugged_in": (fleet.arrival_slot[index] <= k) & (k < fleet.departure_slot[index]),
              "available": np.ones(index.size, dtype=bool), "departure_slot": fleet.departure_slot[index]}
    window = np.full(24, 2000.0)
    tilt, band = observation.tariff_tilt(context)[0], observation.discharge_band(context)[0]

    def decide() -> float:
        aggregate = slot_steps.eva_aggregate(day, ledger)
        needed = slot_steps.ledger_needs_kwh(day, ledger)
        obs = slot_steps.scale_free_agent_observation(day, context, 0, k, window, ledger, aggregate, 10.0, needed)
        action = policy.own_action(obs, 0)
        if policy.action_reference == "none":
            return action
        deadline = (slot_steps.agent_deadline_inputs(day, tilt, band, k, ledger, needed)
                    if policy.action_reference == "deadline_flat" else None)
        return action + float(observation.reference_action(obs, policy.action_reference, policy.action_range, deadline))

    decide()
    start = time.perf_counter()
    for _ in range(repeats):
        decide()
    return 1e6 * (time.perf_counter() - start) / repeats


def run() -> list[dict]:
    rows = []
    for algo, label in (("macpo", "MACPO"), ("ppo", "BL5 PPO")):
        t = _training_timings(algo)
        episode_wall = t["rollout_wall_s"] + t["update_wall_s"]
        episode_cpu = t["rollout_cpu_s"] + t["update_cpu_s"]
        bench = f"train {label} (default scenario, 5 days x 20 steps)"
        rows += [
            _row(bench, "episodes per second (wall)", 1.0 / episode_wall, "episodes/s"),
            _row(bench, "rollout per episode (CPU)", 1e3 * t["rollout_cpu_s"], "ms"),
            _row(bench, "update per iteration (CPU)", 1e3 * t["update_cpu_s"], "ms"),
            _row(bench, "update per iteration (wall)", 1e3 * t["update_wall_s"], "ms"),
            _row(bench, f"projected {PAPER_EPISODES}-episode training (CPU)", PAPER_EPISODES * episode_cpu / 60, "min"),
            _row(bench, f"projected {PAPER_EPISODES}-episode training (wall, this load)",
                 PAPER_EPISODES * episode_wall / 60, "min"),
        ]
    inference_us, source = _inference_us_per_decision()
    rows.append(_row(f"load_policy inference ({source})", "per decision (4 EVAs, one call)", inference_us, "us"))
    decision_us = _scale_free_decision_us(DAYS_CHECKPOINT)
    if decision_us is not None:
        rows.append(_row("eva_agent decision (macpo_days.pt: scale-free observation from a 128-EV ledger + policy)",
                         "per decision", decision_us, "us"))
    decision_us = _scale_free_decision_us(DEADLINE_CHECKPOINT)
    if decision_us is not None:
        rows.append(_row("eva_agent decision (macpo_deadline.pt: observation, deadline inputs and the rule with its "
                         "discharge band from a 128-EV ledger + the agent's own policy network)", "per decision",
                         decision_us, "us"))
    rows.append(_row("train benchmark process", "peak RSS",
                     resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, "MB"))
    return rows


if __name__ == "__main__":
    for row in run():
        print(f"{row['benchmark']:<60} {row['figure']:<48} {row['value']:>10.3f} {row['unit']}")

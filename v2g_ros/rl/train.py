"""The training loop behind `v2g train`: rollouts of B parallel days, updates, logs, checkpoints.

One *episode* is one day simulated in each of the B parallel environments (paper Sec. IV-B: 3500
episodes of 20 steps with 5 parallel environments), followed by one update (the buffer is one
episode). Training days use seeds cfg.day_seed(episode) = day_seed_offset * (seed + 1) + episode,
never below day_seed_offset, so evaluation seeds below it are held out.

Reproducible: torch.manual_seed(seed) initialises the networks, exploration noise comes from a
torch.Generator and the agents' update order / PPO minibatches from a numpy Generator, all seeded
from cfg.seed and saved in the resumable checkpoints; torch runs single-threaded in each thread (the
critic epochs run beside the agents' CPO steps in a second thread, with the same weights as inline).
"""

from __future__ import annotations

import csv
import functools
import json
import resource
import shlex
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Protocol

import numpy as np
import torch

from v2g_ros.rl.buffer import EpisodeBatch, EpisodeBuffer
from v2g_ros.rl.checkpoint import (CheckpointError, load_training_state, package_version, save_policy_checkpoint,
                                   save_training_state)
from v2g_ros.rl.config import RESUMABLE_CHANGES, TrainConfig
from v2g_ros.rl.macpo import MACPO
from v2g_ros.rl.normalizer import RunningNormalizer
from v2g_ros.rl.ppo import PPO

TRAINING_STATE_NAME = "training_state.pt"
POLICY_NAME = "policy.pt"
LOG_NAME = "train_log.csv"
IMITATION_NAME = "imitation.json"  # the imitation rounds' fit reports (rl/imitation.py)


class VecEnv(Protocol):
    """The slice of v2g_ros.core.env.V2GVecEnv the trainer uses (brief: environment contract)."""

    n_agents: int
    obs_dim: int
    global_state_dim: int

    def reset(self, seed: int | None = None) -> np.ndarray: ...
    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]: ...
    def global_state(self) -> np.ndarray: ...


EnvFactory = Callable[[TrainConfig], VecEnv]


def default_env_factory(cfg: TrainConfig) -> VecEnv:
    """The env of cfg: the scenario's day (sessions sampled per day) or the day distribution's train split."""
    from v2g_ros.core.config import load_config
    from v2g_ros.core.env import V2GVecEnv

    config = load_config(cfg.scenario_config)
    day_sampler = None
    if cfg.days == "distribution":
        from v2g_ros.core.day_distribution import load_day_distribution, sample_days

        day_sampler = functools.partial(sample_days, config, load_day_distribution(cfg.days_config), split="train")
    elif cfg.days == "user":
        from v2g_ros.core import user_days

        day_sampler = user_days.day_sampler(user_days.user_split(cfg.user_sessions_csv, cfg.user_profiles_csv, config,
                                                                 "train"))
    return V2GVecEnv(config, n_days=cfg.n_parallel_days, seed=cfg.seed, observation_kind=cfg.observation,
                     day_sampler=day_sampler, action_range=cfg.action_range, reward_scale=cfg.reward_normalization,
                     action_reference=cfg.action_reference)


def make_algorithm(cfg: TrainConfig, env: VecEnv) -> MACPO | PPO:
    torch.manual_seed(cfg.seed)  # network initialisation
    algorithm_class = MACPO if cfg.algo == "macpo" else PPO
    return algorithm_class(env.n_agents, env.obs_dim, env.global_state_dim, cfg)


def optimizers_of(algorithm: MACPO | PPO) -> dict[str, torch.optim.Optimizer]:
    if isinstance(algorithm, MACPO):
        return {"value": algorithm.value_optimizer, "cost": algorithm.cost_optimizer}
    return {"policy": algorithm.policy_optimizer, "value": algorithm.value_optimizer}


@dataclass
class TrainingState:
    algorithm: MACPO | PPO
    obs_normalizer: RunningNormalizer
    state_normalizer: RunningNormalizer
    rng: np.random.Generator
    generator: torch.Generator
    episode: int = 0


def run_episode(env: VecEnv, state: TrainingState, day_seed: int) -> tuple[EpisodeBatch, dict[str, float]]:
    """Roll out one day in each parallel environment with the current stochastic policies."""
    algorithm = state.algorithm
    raw_obs = env.reset(seed=day_seed)
    buffer = EpisodeBuffer()
    raw_violations, final_info = [], {}
    while True:
        inputs = algorithm.policy_inputs(raw_obs)
        global_state = env.global_state()
        state.obs_normalizer.update(inputs)
        state.state_normalizer.update(global_state)
        obs = state.obs_normalizer.normalize(inputs)
        actions, log_probs = algorithm.act(obs, state.generator)
        raw_obs, reward, cost, done, info = env.step(algorithm.env_actions(actions))
        buffer.add(obs, state.state_normalizer.normalize(global_state), actions, log_probs, reward, cost)
        raw_violations.append(np.asarray(info["raw_violation"], dtype=float))
        if np.all(done):
            final_info = info
            break
    batch = buffer.finish(state.state_normalizer.normalize(env.global_state()))
    f1, f2, f3 = (np.asarray(final_info[key], dtype=float) for key in ("F1", "F2", "F3"))
    metrics = {
        "reward": float(batch.rewards.sum(axis=0).mean()),
        "paper_reward": float(np.mean(final_info["paper_reward"])),
        "cost": float(batch.costs.mean()),  # per-step average over agents: the units of J_C and d
        "raw_violation_rate": float(np.mean(raw_violations)),
        "load_variance_kw2": float(np.mean(final_info["load_variance_kw2"])),
        "F1": float(f1.mean()), "F2": float(f2.mean()), "F3": float(f3.mean()),
        "dso_cost": float((f1 + f2 + f3).mean()),
    }
    for agent in range(batch.costs.shape[-1]):
        metrics[f"cost_agent{agent}"] = float(batch.costs[..., agent].mean())
    return batch, metrics


@dataclass
class TrainResult:
    out_dir: Path
    policy_path: Path
    log_path: Path
    episodes: int
    wall_s: float
    peak_rss_mb: float
    summary: dict[str, Any] = field(default_factory=dict)


def _read_log(path: Path, keep_episodes: int) -> list[dict[str, str]]:
    if not path.is_file():
        return []
    with open(path, newline="") as handle:
        return [row for row in csv.DictReader(handle) if int(row["episode"]) < keep_episodes]


def window_means(rows: list[dict[str, Any]], keys: tuple[str, ...], window: int = 100) -> dict[str, dict[str, float]]:
    """First and last `window`-episode means of each key (the training-curve numbers of the report)."""
    out = {}
    for key in keys:
        values = np.array([float(row[key]) for row in rows])
        out[key] = {"first": float(values[:window].mean()), "last": float(values[-window:].mean())}
    return out


SUMMARY_KEYS = ("reward", "paper_reward", "cost", "raw_violation_rate", "load_variance_kw2", "F1", "F2", "F3",
                "dso_cost")


def train(cfg: TrainConfig, out_dir: str | Path, env_factory: EnvFactory = default_env_factory,
          resume: str | Path | None = None, progress: bool = True, make_figures: bool = True,
          command: str | None = None, workers: int = 2) -> TrainResult:
    """Train cfg's agents into out_dir (module docstring); a fresh run with cfg.imitation_rounds first
    fits the policies to MPC (rl/imitation.py, its labels over `workers` processes)."""
    torch.set_num_threads(1)  # 2 cores shared by many processes
    started = time.perf_counter()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    env = env_factory(cfg)
    algorithm = make_algorithm(cfg, env)
    state = TrainingState(
        algorithm,
        RunningNormalizer.zeros((algorithm.n_policies, env.obs_dim), clip=cfg.obs_clip),
        RunningNormalizer.zeros((env.global_state_dim,), clip=cfg.obs_clip),
        np.random.default_rng(cfg.seed),
        torch.Generator().manual_seed(cfg.seed),
    )
    if resume is not None:
        _restore(state, Path(resume), cfg)
    elif cfg.imitation_rounds:
        from v2g_ros.rl.imitation import imitate

        state.obs_normalizer, imitation_rounds = imitate(cfg, algorithm, env_factory, workers, progress)
        (out_dir / IMITATION_NAME).write_text(json.dumps(imitation_rounds, indent=2))
        # the labels took most of an hour: a killed run resumes from the fitted policies
        _save_state(out_dir, state, cfg)
    log_path = out_dir / LOG_NAME
    rows: list[dict[str, Any]] = []
    if resume is not None:
        # the log of the resumed run: in out_dir, or beside the training state when exporting elsewhere
        source_log = log_path if log_path.is_file() else Path(resume).parent / LOG_NAME
        rows = _read_log(source_log, state.episode)
    handle = None
    writer = None

    def open_writer(new_keys: list[str]) -> csv.DictWriter:
        """Header = the resumed log's columns plus any this version logs in addition (older logs
        lack them; their rows leave them empty), then the resumed rows. The log is truncated only
        here, so a run stopped during its first episode leaves the resumed log intact."""
        nonlocal handle
        handle = open(log_path, "w", newline="")
        old_keys = list(rows[0].keys()) if rows else []
        log_writer = csv.DictWriter(handle, fieldnames=old_keys + [k for k in new_keys if k not in old_keys], restval="")
        log_writer.writeheader()
        log_writer.writerows(rows)
        return log_writer

    if rows and state.episode >= cfg.episodes:  # export only: no new row will open the writer
        writer = open_writer([])
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=cfg.episodes, initial=state.episode, desc=f"train {cfg.algo}", unit="ep", file=sys.stderr)
    last_saved = time.monotonic()
    try:
        while state.episode < cfg.episodes:
            episode_started = time.perf_counter()
            batch, metrics = run_episode(env, state, cfg.day_seed(state.episode))
            update_started = time.perf_counter()
            stats = algorithm.update(batch, state.rng)
            row = {"episode": state.episode, "day_seed": cfg.day_seed(state.episode), **metrics, **stats,
                   "rollout_s": update_started - episode_started, "update_s": time.perf_counter() - update_started}
            if writer is None:
                writer = open_writer(list(row.keys()))
            writer.writerow(row)
            handle.flush()  # the log is readable while training runs
            rows.append(row)
            state.episode += 1
            # only between episodes: mid-episode the normalisers and RNGs hold part of a rollout
            if state.episode == cfg.episodes or time.monotonic() - last_saved >= cfg.checkpoint_every_s:
                _save_state(out_dir, state, cfg)
                last_saved = time.monotonic()
            if bar is not None:
                bar.update(1)
                bar.set_postfix(reward=f"{metrics['reward']:.3f}", cost=f"{metrics['cost']:.3f}",
                                var=f"{metrics['load_variance_kw2']:.3g}")
    finally:
        if handle is not None:
            handle.close()
        if bar is not None:
            bar.close()
    wall_s = time.perf_counter() - started
    peak_rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    summary = {
        "command": command or " ".join(shlex.quote(a) for a in sys.argv),
        "algo": cfg.algo, "seed": cfg.seed, "episodes": state.episode, "n_parallel_days": cfg.n_parallel_days,
        "package_version": package_version(), "torch_version": str(torch.__version__),
        "wall_s_this_run": wall_s, "peak_rss_mb": peak_rss_mb,
        "training_days_seeds": [cfg.day_seed(0), cfg.day_seed(state.episode - 1)],
        "window_means": window_means(rows, SUMMARY_KEYS, window=min(100, max(1, len(rows) // 2))),
    }
    if cfg.imitation_rounds:  # this run's rounds, or on resume those beside the resumed state
        imitation_log = out_dir / IMITATION_NAME
        if not imitation_log.is_file() and resume is not None:
            imitation_log = Path(resume).parent / IMITATION_NAME
        if imitation_log.is_file():
            summary["imitation"] = json.loads(imitation_log.read_text())
    policy_path = save_policy_checkpoint(out_dir / POLICY_NAME, cfg.algo, env.n_agents, env.obs_dim, cfg.to_dict(),
                                         algorithm.policy_state(), state.obs_normalizer, metadata=summary)
    (out_dir / "policy.json").write_text(json.dumps(summary, indent=2))
    if make_figures:
        from v2g_ros.rl.plots import plot_diagnostics, plot_training_curve

        plot_training_curve(log_path, out_dir / "training_curve.png", title=f"{cfg.algo.upper()} training")
        plot_diagnostics(log_path, out_dir / "learning_diagnostics.png", title=f"{cfg.algo.upper()} diagnostics",
                         cost_limit=cfg.cost_limit)
    return TrainResult(out_dir, policy_path, log_path, state.episode, wall_s, peak_rss_mb, summary)


def _save_state(out_dir: Path, state: TrainingState, cfg: TrainConfig) -> None:
    """The resumable training state (out_dir/training_state.pt) of the episodes done so far."""
    save_training_state(out_dir / TRAINING_STATE_NAME, state.algorithm, optimizers_of(state.algorithm),
                        state.obs_normalizer, state.state_normalizer, state.rng, state.generator, state.episode,
                        cfg.to_dict())


def _restore(state: TrainingState, path: Path, cfg: TrainConfig) -> None:
    data = load_training_state(path)
    missing = sorted(set(cfg.to_dict()) - set(data["config"]))
    if missing:  # a default would stand in for a setting the saved run may not have had
        raise CheckpointError(f"{path}: the saved config has no {', '.join(missing)}; cannot resume, start a new run")
    saved = {k: v for k, v in data["config"].items() if k not in RESUMABLE_CHANGES}
    current = {k: v for k, v in cfg.to_dict().items() if k not in RESUMABLE_CHANGES}
    if saved != current:
        changed = sorted(k for k in current if saved.get(k) != current[k])
        raise CheckpointError(f"{path}: cannot resume with a different config (changed keys: {', '.join(changed)}); "
                              f"only {' and '.join(repr(k) for k in RESUMABLE_CHANGES)} may differ")
    state.algorithm.load_state_dict(data["algorithm"])
    for name, optimizer in optimizers_of(state.algorithm).items():
        optimizer.load_state_dict(data["optimizers"][name])
    state.obs_normalizer = RunningNormalizer.from_state_dict(data["obs_normalizer"])
    state.state_normalizer = RunningNormalizer.from_state_dict(data["state_normalizer"])
    state.rng.bit_generator.state = data["numpy_rng"]
    state.generator.set_state(data["torch_generator"])
    torch.set_rng_state(data["torch_global_rng"])
    state.episode = int(data["episode"])

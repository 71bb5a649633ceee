"""Imitation of MPC by DAgger: the policies MACPO starts from (`imitation_rounds` in the training config).

Rounds r = 0 .. R-1, each over `imitation_days` training days of its own (seeds imitation_day_seed):
  1. roll out each day in the training environment: round 0 applies the teacher's EVA powers, round
     r >= 1 the policies fitted after round r - 1 (DAgger: the teacher labels the states the learner
     itself visits, Ross, Gordon and Bagnell 2011);
  2. at every slot the teacher, MPC (core.baselines.mpc.MpcPlanner: it re-plans the rest of the day
     from the EVs plugged in now and the arrivals the fleet's statistics expect, never the day's own
     later sessions), proposes each EVA's power p; its action is where p lies in the slot's action
     interval, a* = 2 (clip(p, low, high) - low) / (high - low) - 1 (labels on intervals narrower than
     MIN_INTERVAL_KW carry no weight: every action gives the same power there);
  3. fit one network to every labelled slot of every round so far, the EVAs alike (each sees its own
     scale-free observation), by full-batch Adam on the mean squared error of the action applied,
     clip(a_ref + mu(o), -1, 1) against a*, a_ref the rule the policy corrects (0 without one); a tenth
     of the days (every tenth) is held back to report the fit, and the loss of the rule alone (mu = 0)
     beside it. Every agent's policy then starts from that network, and the observation normaliser
     from the labelled observations.

MACPO's episodes follow from there (train.train). The teacher needs a day's whole plan every slot
(about 10 s a day at 509 EVs), so the labels are computed over a process pool.
"""

from __future__ import annotations

import dataclasses
import multiprocessing
import tempfile
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from v2g_ros.core import observation
from v2g_ros.rl.checkpoint import load_policy, save_policy_checkpoint
from v2g_ros.rl.config import IMITATION_SEED_START, TrainConfig
from v2g_ros.rl.normalizer import RunningNormalizer

# An action interval narrower than this maps every action onto (nearly) the same power: no label.
MIN_INTERVAL_KW = 1.0
HELD_BACK_EVERY = 10  # every tenth labelled day reports the fit instead of entering it


@dataclass
class LabelledDay:
    """One rolled-out day: per slot and agent the observation, the rule's action, the teacher's action
    and the label's weight (0 or 1)."""

    seed: int
    obs: np.ndarray  # (K, G, obs_dim)
    reference: np.ndarray  # (K, G)
    teacher_action: np.ndarray  # (K, G)
    weight: np.ndarray  # (K, G)


def imitation_day_seed(cfg: TrainConfig, round_index: int, day: int) -> int:
    return cfg.day_seed(IMITATION_SEED_START + round_index * cfg.imitation_days + day)


def teacher_action(power_kw: np.ndarray, low_kw: np.ndarray, high_kw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(action, weight): where the power lies in [low, high] as an action in [-1, 1] (observation.power_to_action,
    clipped), and 1 where the interval is wide enough to tell actions apart (MIN_INTERVAL_KW), else action 0 and
    weight 0."""
    labelled = high_kw - low_kw > MIN_INTERVAL_KW
    action = np.clip(observation.power_to_action(power_kw, low_kw, high_kw), -1.0, 1.0)
    return np.where(labelled, action, 0.0), labelled.astype(float)


def label_day(cfg: TrainConfig, seed: int, env_factory: Callable, learner_path: str | None) -> LabelledDay:
    """Roll out the training day of `seed` (reset seed, one day), applying the teacher's powers
    (learner_path None) or the learner's actions, and label every slot with the teacher's action."""
    from v2g_ros.core.baselines import reset_solver_history
    from v2g_ros.core.baselines.mpc import MpcPlanner, day_fleet_statistics

    # the compiled problems outlive a day and a solve starts from the last one's: fresh solvers make the
    # day's labels independent of which days this worker labelled before it
    reset_solver_history()
    env = env_factory(dataclasses.replace(cfg, n_parallel_days=1))
    obs = env.reset(seed=seed)
    scenario = env.scenarios[0]
    planner = MpcPlanner(scenario, day_fleet_statistics(scenario, env.config.fleet), env.config.battery_params)
    learner = load_policy(learner_path) if learner_path is not None else None
    rows: list[tuple[np.ndarray, ...]] = []
    for k in range(env.n_slots):
        low_kw, high_kw = env.action_interval_kw()
        power_kw = planner.propose_for_env(env, k)
        action, weight = teacher_action(power_kw, low_kw[0], high_kw[0])
        rows.append((obs[0].astype(np.float32), env.reference_action[0].copy(), action, weight))
        if learner is None:
            obs, *_ = env.step_power_kw(power_kw[None, :])
        else:
            obs, *_ = env.step(np.asarray(learner(obs[0]), dtype=float)[None, :])
    obs_k, reference, actions, weights = (np.stack(column) for column in zip(*rows))
    return LabelledDay(seed, obs_k, reference, actions, weights)


def _label_in_worker(arguments) -> LabelledDay:
    return label_day(*arguments)


def label_days(cfg: TrainConfig, seeds: list[int], env_factory: Callable, learner_path: str | None, workers: int,
               progress: bool) -> list[LabelledDay]:
    jobs = [(cfg, seed, env_factory, learner_path) for seed in seeds]
    if workers <= 1:
        results = map(_label_in_worker, jobs)
        return list(_progress(results, len(jobs), progress))
    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        return list(_progress(pool.map(_label_in_worker, jobs), len(jobs), progress))


def _progress(iterable, total: int, enabled: bool):
    if not enabled:
        return iterable
    import sys

    from tqdm import tqdm

    return tqdm(iterable, total=total, desc="imitation labels", unit="day", file=sys.stderr)


def applied_action_loss(mean_action: torch.Tensor, reference: torch.Tensor, teacher: torch.Tensor,
                        weight: torch.Tensor) -> torch.Tensor:
    """Weighted mean of (clip(a_ref + mu, -1, 1) - a*)^2: the action the environment applies against the teacher's."""
    applied = torch.clamp(reference + mean_action, -1.0, 1.0)
    return (weight * (applied - teacher) ** 2).sum() / weight.sum().clamp(min=1.0)


@dataclass
class FitReport:
    fitted_loss: float  # on the held-back days (on the fitted ones when none is held back)
    rule_loss: float  # the same days with mu = 0
    train_loss: float
    labelled_slots: int  # fitted
    held_back_days: int


def fit_policies(policies: torch.nn.ModuleList, days: list[LabelledDay], epochs: int, lr: float,
                 obs_clip: float) -> tuple[RunningNormalizer, FitReport]:
    """Fit policies[0]'s mean network to every day's labels (all agents' slots), copy it to every
    policy, and return the observation normaliser of the labelled observations with the fit's report."""
    obs = np.concatenate([day.obs for day in days])  # (S, G, F)
    n_agents, obs_dim = obs.shape[1:]
    normalizer = RunningNormalizer.zeros((n_agents, obs_dim), clip=obs_clip)
    normalizer.update(obs)
    held_back_day = np.arange(len(days)) % HELD_BACK_EVERY == HELD_BACK_EVERY - 1
    held_back = np.repeat(held_back_day, [day.obs.shape[0] for day in days])
    inputs = torch.as_tensor(normalizer.normalize(obs)).reshape(-1, obs_dim)
    columns = [torch.as_tensor(np.concatenate([getattr(day, name) for day in days]), dtype=torch.float32).reshape(-1)
               for name in ("reference", "teacher_action", "weight")]
    fitted = torch.as_tensor(np.repeat(~held_back, n_agents))
    report_rows = ~fitted if held_back.any() else fitted  # fewer than HELD_BACK_EVERY days: the fitted ones
    network = policies[0]
    optimizer = torch.optim.Adam(network.mean_net.parameters(), lr=lr)

    def loss(rows: torch.Tensor, mean: torch.Tensor | None = None) -> torch.Tensor:
        mean = network.mean_action(inputs[rows])[:, 0] if mean is None else mean
        return applied_action_loss(mean, *(column[rows] for column in columns))

    for _ in range(epochs):
        optimizer.zero_grad()
        train_loss = loss(fitted)
        train_loss.backward()
        optimizer.step()
    with torch.no_grad():
        report = FitReport(float(loss(report_rows)), float(loss(report_rows, torch.zeros(int(report_rows.sum())))),
                           float(loss(fitted)), int(columns[2][fitted].sum()),
                           int(held_back_day.sum()))
    for policy in policies[1:]:
        policy.mean_net.load_state_dict(network.mean_net.state_dict())
    return normalizer, report


def imitate(cfg: TrainConfig, algorithm, env_factory: Callable, workers: int = 2,
            progress: bool = True) -> tuple[RunningNormalizer, list[dict[str, float]]]:
    """cfg.imitation_rounds rounds of DAgger on algorithm.policies (module docstring); returns the
    observation normaliser to train on and one report row per round."""
    days: list[LabelledDay] = []
    reports = []
    with tempfile.TemporaryDirectory(prefix="v2g-imitation-") as scratch:
        learner_path = None
        for round_index in range(cfg.imitation_rounds):
            seeds = [imitation_day_seed(cfg, round_index, day) for day in range(cfg.imitation_days)]
            days += label_days(cfg, seeds, env_factory, learner_path, workers, progress)
            normalizer, report = fit_policies(algorithm.policies, days, cfg.imitation_epochs, cfg.imitation_lr,
                                              cfg.obs_clip)
            reports.append({"round": round_index, "days": len(days), **dataclasses.asdict(report)})
            learner_path = str(Path(scratch) / f"round_{round_index}.pt")
            save_policy_checkpoint(learner_path, cfg.algo, algorithm.n_agents, algorithm.obs_dim, cfg.to_dict(),
                                   algorithm.policy_state(), normalizer)
    return normalizer, reports

"""Train the EVA agents by MACPO (or the BL5 single-agent PPO baseline) on the V2G environment.

Writes into --out: train_log.csv (one row per episode), training_state.pt (resumable, written
atomically every checkpoint_every_s seconds of wall time and at the end), policy.pt (the checkpoint
eva_agent and `v2g evaluate` load) with
policy.json (command, seed, version, training-curve numbers), training_curve.png and
learning_diagnostics.png. Defaults come from config/train_default.yaml (the paper's budget).
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

from v2g_ros.rl.checkpoint import CheckpointError
from v2g_ros.rl.config import ALGORITHMS, OBSERVATIONS, TRAINING_DAYS, TrainConfigError, load_train_config


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", default=None, help="training YAML (default: config/train_default.yaml)")
    parser.add_argument("--algo", choices=ALGORITHMS, default=None, help="macpo (default) or ppo (BL5)")
    parser.add_argument("--episodes", type=int, default=None, help="episodes (default 3500, the paper's budget)")
    parser.add_argument("--seed", type=int, default=None, help="training seed (default 0)")
    parser.add_argument("--n-days", type=int, default=None, dest="n_parallel_days",
                        help="parallel days per episode (default 5)")
    parser.add_argument("--scenario", default=None, dest="scenario_config", help="scenario YAML (default scenario)")
    parser.add_argument("--observation", choices=OBSERVATIONS, default=None,
                        help="what the agents observe: paper (the 28 raw numbers) or scale_free (core/observation.py)")
    parser.add_argument("--days", choices=TRAINING_DAYS, default=None,
                        help="training days: scenario (its day, sessions sampled), distribution (core/day_distribution.py) "
                             "or user (the train split by date of --sessions / --profiles)")
    parser.add_argument("--days-config", default=None, dest="days_config",
                        help="day distribution YAML (default config/days_default.yaml)")
    parser.add_argument("--sessions", default=None, dest="user_sessions_csv",
                        help="--days user: sessions CSV spanning many days (docs/days.md)")
    parser.add_argument("--profiles", default=None, dest="user_profiles_csv",
                        help="--days user: profiles time series spanning the same days")
    parser.add_argument("--out", default=None, help="output directory (default runs/train_<algo>_seed<seed>)")
    parser.add_argument("--resume", default=None, help="training_state.pt to continue from (same config but --episodes); "
                        "when its episode count is already reached, only exports policy.pt and the figures")
    parser.add_argument("--workers", type=int, default=2,
                        help="processes for the imitation's MPC labels (default 2; the labels do not depend on it)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--no-figures", action="store_true", help="skip the PNG figures")


def run(args: argparse.Namespace) -> int:
    from v2g_ros.rl.train import train

    try:
        cfg = load_train_config(args.config, algo=args.algo, episodes=args.episodes, seed=args.seed,
                                n_parallel_days=args.n_parallel_days, scenario_config=args.scenario_config,
                                observation=args.observation, days=args.days, days_config=args.days_config,
                                user_sessions_csv=args.user_sessions_csv, user_profiles_csv=args.user_profiles_csv)
    except (TrainConfigError, FileNotFoundError) as error:
        print(f"v2g train: {error}", file=sys.stderr)
        return 2
    if args.workers < 1:
        print(f"v2g train: --workers {args.workers}: must be at least 1", file=sys.stderr)
        return 2
    out = args.out or f"runs/train_{cfg.algo}_seed{cfg.seed}"
    if args.resume is not None and not Path(args.resume).is_file():
        print(f"v2g train: --resume {args.resume}: no training state there; a run writes "
              f"<out>/training_state.pt every checkpoint_every_s = {cfg.checkpoint_every_s:g} s and at its end: "
              "point --resume at one, or leave --resume out to start from episode 0", file=sys.stderr)
        return 2
    program = "v2g" if Path(sys.argv[0]).name == "v2g" else "python -m v2g_ros.commands.train"
    command = " ".join([program] + [shlex.quote(a) for a in sys.argv[1:]])
    try:
        result = train(cfg, out, resume=args.resume, progress=not args.no_progress,
                       make_figures=not args.no_figures, command=command, workers=args.workers)
    except CheckpointError as error:  # a refused, foreign or differently configured training state
        print(f"v2g train: --resume {error}", file=sys.stderr)
        return 2
    means = result.summary["window_means"]
    print(f"trained {cfg.algo} for {result.episodes} episodes in {result.wall_s:.1f} s "
          f"(peak RSS {result.peak_rss_mb:.0f} MB) -> {result.policy_path}")
    for key in ("reward", "cost", "raw_violation_rate", "load_variance_kw2", "dso_cost"):
        print(f"  {key:>20}: first {means[key]['first']:.4g}  last {means[key]['last']:.4g}")
    return 0


if __name__ == "__main__":
    parser = argparse.ArgumentParser(prog="python -m v2g_ros.commands.train", description=__doc__.splitlines()[0])
    add_arguments(parser)
    sys.exit(run(parser.parse_args()))

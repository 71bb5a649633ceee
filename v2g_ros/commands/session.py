"""`v2g bringup` beyond one plain day: several days in sequence, recording, training over topics.

- ``--days N``: N days one after the other, each a fresh graph (every node process restarts: the
  nodes hold one day's sessions), on one ROS domain, logs in ``LOG_DIR/day_NNN/``. Day d uses
  seed + d, or with ``--train`` the seed `v2g train` gives day d (below).
- ``--record BAG``: the recorder node starts before the first day's graph with the graph's topic
  plan (v2g_ros.graph.topics.graph_topic_plan of the first day): bringup starts the graph once the
  recorder has subscribed to every planned topic, and reports it if the recorder does not match a
  publisher on each of them. It records every v2g_interfaces topic of every day, the trainer's
  included (discovered), and is stopped with SIGINT after the last day, which closes the bag.
- Faults as in a single day (v2g_ros.graph.supervision): a lost node is reported, the day goes on
  (``--restart-agents`` restarts a lost agent), and the day's indices carry ``degraded`` and
  ``faults``.
- ``--train``: a trainer node (v2g_ros.training.trainer_node) starts first; the eva_agent nodes run with
  parameter trainer:=true (v2g_ros.training.session) and ``min_policy_version`` = d on day d, so
  day d acts with the policy the trainer published after learning from days 0..d-1. The scenario
  of day d is the one V2GVecEnv.reset(cfg.day_seed(d)) samples for this graph's row b of B
  parallel days (``--n-graphs`` B, ``--graph-index`` b): the days `v2g train` trains on. bringup
  waits for the agents to hand over their last transitions before it stops a day, and at the end
  for the trainer to publish the final version. With ``--external-trainer`` it starts none: B
  bringups (``--graph-id``, ``--n-graphs`` B, ``--graph-index`` b each) share one trainer node
  started by hand with all B graph ids.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from v2g_ros.bag.recorder import RECORDER_MATCHED, RECORDER_READY
from v2g_ros.commands.day_indices import format_indices
from v2g_ros.core import keys
from v2g_ros.core.env import draw_day_seeds
from v2g_ros.graph import launch, supervision
from v2g_ros.graph.signing import TRAINER_NAME

HELPER_START_TIMEOUT_S = 120.0
AGENT_HANDOVER_TIMEOUT_S = 30.0  # after the DSO's day end: the agents' last transitions and acks
TRAINER_FINISH_TIMEOUT_S = 300.0  # after the last day: the last update (CPU-bound on a busy machine)


def training_day_seed(train_config, day: int, n_graphs: int, graph_index: int) -> int:
    """The scenario seed of row graph_index on training day ``day``, as core env.V2GVecEnv.reset draws it."""
    return int(draw_day_seeds(np.random.default_rng(train_config.day_seed(day)), n_graphs)[graph_index])


def option_problem(args: argparse.Namespace) -> str | None:
    if args.days < 1:
        return f"--days {args.days}: must be at least 1"
    if args.n_graphs < 1 or not 0 <= args.graph_index < args.n_graphs:
        return f"--graph-index {args.graph_index} with --n-graphs {args.n_graphs}: need 0 <= graph index < n graphs"
    if not args.train and (args.external_trainer or args.trainer_bag or args.train_config):
        return "--external-trainer, --trainer-bag and --train-config belong to --train"
    return None


def run_session(args: argparse.Namespace, config) -> int:
    """args: the bringup options; config: the scenario config they name, loaded (V2GConfig)."""
    from v2g_ros.core.env import GLOBAL_FIXED_DIM, GLOBAL_PER_AGENT

    problem = option_problem(args)
    if problem:
        print(f"v2g bringup: {problem}", file=sys.stderr)
        return 2
    log_dir = Path(args.log_dir) if args.log_dir else Path(tempfile.mkdtemp(prefix="v2g_bringup_"))
    log_dir.mkdir(parents=True, exist_ok=True)
    env = launch.graph_environment(args.domain_id)
    helpers: list[launch.NodeProcess] = []
    train_config = None
    error = None
    print(f"v2g bringup: {args.days} day(s){', training over topics' if args.train else ''}"
          f"{f', recording into {args.record}' if args.record else ''}, ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']}, "
          f"logs in {log_dir}", flush=True)
    started = time.monotonic()
    results = []
    recorder = None
    if args.train:
        from v2g_ros.rl.config import load_train_config

        train_config = load_train_config(args.train_config or None)
    first_seed = args.seed if args.seed >= 0 else config.seed

    def day_seed(day: int) -> int:
        return (training_day_seed(train_config, day, args.n_graphs, args.graph_index) if args.train
                else first_seed + day)

    def day_dir_of(day: int) -> Path:
        return log_dir / f"day_{day:03d}" if args.days > 1 else log_dir

    try:
        if args.record:
            if Path(args.record).exists():
                raise FileExistsError(f"--record {args.record}: exists; the recorder never overwrites a bag")
            launch.prepare(config, day_seed(0), day_dir_of(0))  # the first day's file: the recorder's topic plan
            options = ["-o", str(Path(args.record).resolve()), "--plan", str(day_dir_of(0) / launch.DAY_FILE)]
            recorder = launch.helper_process("recorder", "v2g_ros.nodes.recorder",
                                             options + (["--batched"] if args.batched else []), log_dir)
            helpers.append(recorder)
            launch.start([recorder], env)
            error = launch.wait_for_line(recorder, RECORDER_READY, HELPER_START_TIMEOUT_S)
        # Every day gets a fresh key set (a message of one day fails the next day's checks); the
        # trainer outlives the days, so its key is made once and trusted in each day's set.
        trainer_keys, trusted = None, None
        if args.train and args.security == "on" and not args.keys:
            shutil.rmtree(log_dir / "trainer_keys", ignore_errors=True)
            trainer_keys = keys.init_key_set(log_dir / "trainer_keys", [TRAINER_NAME], {}, {})
            trusted = {TRAINER_NAME: keys.KeySet.load(trainer_keys).public_hex(TRAINER_NAME)}
        elif args.train and args.security == "on":
            trainer_keys = Path(args.keys).resolve()
        if args.train and not args.external_trainer and error is None:
            state_dim = GLOBAL_FIXED_DIM + GLOBAL_PER_AGENT * config.n_eva
            options = ["--graph-ids", args.graph_id, "--state-dim", str(state_dim), "--n-agents", str(config.n_eva),
                       "--n-slots", str(config.time.n_slots), "--episodes", str(args.days)]
            options += ["--train-config", str(Path(args.train_config).resolve())] if args.train_config else []
            options += ["--bag", str(Path(args.trainer_bag).resolve())] if args.trainer_bag else []
            options += ["--keys", str(trainer_keys)] if trainer_keys is not None else []
            trainer = launch.helper_process("trainer", "v2g_ros.nodes.trainer", options, log_dir)
            helpers.append(trainer)
            launch.start([trainer], env)
        for day in range(args.days if error is None else 0):
            seed, day_dir = day_seed(day), day_dir_of(day)
            day_args = argparse.Namespace(**{**vars(args), "seed": seed})
            n_eva = launch.prepare(config, seed, day_dir, args.keys, trusted)
            parameters = {"dso_grid": {"day": day}}
            if args.train:
                parameters["eva_agent"] = {
                    "trainer": True, "graph_id": args.graph_id, "train_seed": train_config.seed,
                    "n_graphs": args.n_graphs, "graph_index": args.graph_index, "min_policy_version": day,
                    "reward_scale": float(config.reward.scale)}
            processes = launch.graph_processes(day_args, n_eva, day_dir, parameters)
            agents = [p for p in processes if p.name.startswith("eva_agent_")]
            result_path = day_dir / "dso_result.json"
            outcome = supervision.DayOutcome("interrupted", [])
            try:
                launch.start(processes, env)
                if recorder is not None and day == 0:
                    unmatched = launch.wait_for_line(recorder, RECORDER_MATCHED, HELPER_START_TIMEOUT_S)
                    if unmatched:
                        print(f"v2g bringup: the recording may miss messages: {unmatched} (a planned topic "
                              "without a matched publisher)", file=sys.stderr)
                outcome = supervision.supervise_day(
                    processes, env, args.day_timeout_s, result_path, restart_agents=args.restart_agents,
                    on_fault=lambda fault: print(f"v2g bringup: fault: {fault.describe()}; the day goes on", flush=True))
                error = outcome.error
                if error is None and args.train:
                    launch.wait_for_exit(agents, AGENT_HANDOVER_TIMEOUT_S)
            finally:
                launch.stop(processes, args.shutdown_timeout_s)
            faulted = {f.name for f in outcome.faults if not f.restarted} | ({"dso_grid"} if outcome.dso_hung else set())
            failed = [p for p in launch.failed_processes(processes) if p.name not in faulted]
            if error is None and not result_path.is_file():
                error = f"day {day}: dso_grid finished without writing its result"
            if error is None:
                indices = json.loads(result_path.read_text())
                indices["degraded"] = len(outcome.faults) + int(outcome.dso_hung)
                indices["faults"] = [f.as_dict() for f in outcome.faults]
                results.append(indices)
                print(f"day {day} (seed {seed}):", flush=True)
                print(json.dumps(indices, indent=1) if args.json else format_indices(indices), flush=True)
            for p in failed:
                print(f"node {p.name} failed with exit code {p.process.returncode}; log: {p.log_path}",
                      file=sys.stderr)
            if error or failed:
                error = error or f"day {day}: {len(failed)} node(s) failed"
                break
        if args.train and error is None:
            launch.wait_for_exit([p for p in helpers if p.name == "trainer"], TRAINER_FINISH_TIMEOUT_S)
    except KeyboardInterrupt:
        error = "interrupted (Ctrl-C)"
    except FileExistsError as problem:
        error = str(problem)
    finally:
        launch.stop(helpers, args.shutdown_timeout_s)  # SIGINT first: the recorder closes its bag
    failed = launch.failed_processes(helpers)
    for p in failed:
        print(f"{p.name} failed with exit code {p.process.returncode}; log: {p.log_path}", file=sys.stderr)
    if error is None:
        print(f"{len(results)} day(s) completed in {time.monotonic() - started:.1f} s")
    else:
        print(f"v2g bringup: {error}", file=sys.stderr)
    return 1 if (error or failed) else 0

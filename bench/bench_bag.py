"""Benchmarks of the bag tools: recorder throughput and drops, replay timing error, trainer speed.

- recorder, graph rate: a publisher process emulating the graph's batched traffic of one day at
  the graph's step-latency target (100 ms per slot): per slot 1 GridState, 4 EvaSetpoint,
  4 EvStateArray (127 EVs each), 4 EvSetpointArray, 4 EvaState; 20 slots. Recorded by
  `v2g bag record` in its own process; drops = published - recorded.
- recorder, burst: 100,000 EvaSetpoint messages published back to back. Besides the rate (messages
  over the span of their log times) the recorder process's CPU per message (user + system, /proc;
  its writer process apart): the rate a core of its own would give, whatever else loads the machine.
- replay timing error: |actual - scheduled| publish time of a 2 s bag of 200 messages at
  --rate 1 and --rate 10 (median and p95).
- trainer: episodes/s of one MACPO update on the paper's shape (4 agents, 20 slots, 5 parallel
  days, global state 55) called in process, and through TopicTrainer fed transition by
  transition (the assembly the trainer node adds), and over topics (a trainer node process fed
  by this process, one round trip per episode).
- training on the real graph: `v2g bringup --train --days 2` (8-EV scenario, one graph, default
  networks; every node process restarts per day) from the command to its exit, against the same
  two episodes of `v2g train`'s loop in process; plus the largest differences between the two.

Run: .venv/bin/python bench/bench_bag.py (through scripts/env, or with v2g_interfaces sourced).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
COMMAND = ".venv/bin/python bench/bench_bag.py"
GRAPH_SLOTS, SLOT_PERIOD_S, EVS_PER_EVA, N_EVA = 20, 0.1, 127, 4
BURST = 100_000
DOMAIN_ID = 220


def _env() -> dict:
    return dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN_ID), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]))


def publish(mode: str) -> None:
    """Publisher process: waits for the recorder on every topic, publishes, waits for the acks."""
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    import v2g_interfaces.msg as msgs

    rclpy.init()
    node = rclpy.create_node("bench_bag_publisher")
    qos = QoSProfile(depth=BURST, reliability=ReliabilityPolicy.RELIABLE)
    if mode == "burst":
        setpoint = node.create_publisher(msgs.EvaSetpoint, "/bench/eva_0/setpoint", qos)
        publishers = [setpoint]
    else:
        grid = node.create_publisher(msgs.GridState, "/bench/grid/state", qos)
        per_eva = [(node.create_publisher(msgs.EvaSetpoint, f"/bench/eva_{i}/setpoint", qos),
                    node.create_publisher(msgs.EvStateArray, f"/bench/eva_{i}/ev_states", qos),
                    node.create_publisher(msgs.EvSetpointArray, f"/bench/eva_{i}/ev_setpoints", qos),
                    node.create_publisher(msgs.EvaState, f"/bench/eva_{i}/state", qos)) for i in range(N_EVA)]
        publishers = [grid] + [p for group in per_eva for p in group]
    while any(p.get_subscription_count() == 0 for p in publishers):
        time.sleep(0.05)
    time.sleep(1.0)
    count = 0
    if mode == "burst":
        message = msgs.EvaSetpoint()
        for k in range(BURST):
            message.timeslot = k
            setpoint.publish(message)
        count = BURST
    else:
        start = time.monotonic()
        for k in range(GRAPH_SLOTS):
            grid.publish(msgs.GridState(timeslot=k))
            for i, (eva_setpoint, states, setpoints, eva_state) in enumerate(per_eva):
                eva_setpoint.publish(msgs.EvaSetpoint(timeslot=k, eva_id=i))
                states.publish(msgs.EvStateArray(timeslot=k, eva_id=i, ev_id=list(range(EVS_PER_EVA)),
                                                 soc=[0.5] * EVS_PER_EVA))
                setpoints.publish(msgs.EvSetpointArray(timeslot=k, eva_id=i, ev_id=list(range(EVS_PER_EVA)),
                                                       power_kw=[0.0] * EVS_PER_EVA))
                eva_state.publish(msgs.EvaState(timeslot=k, eva_id=i))
            count += 1 + 4 * N_EVA
            time.sleep(max(0.0, start + (k + 1) * SLOT_PERIOD_S - time.monotonic()))
    for p in publishers:
        p.wait_for_all_acked(rclpy.duration.Duration(seconds=120))
    print(count, flush=True)
    rclpy.shutdown()


def recorder_figures(mode: str) -> list[dict]:
    from v2g_ros.bag.reader import open_bag
    from v2g_ros.graph.run import cpu_seconds

    with tempfile.TemporaryDirectory() as tmp:
        bag_dir = Path(tmp) / mode
        recorder = subprocess.Popen([sys.executable, "-m", "v2g_ros.commands.bag", "record", "-o", str(bag_dir),
                                     "--queue-depth", str(BURST)], env=_env(), cwd=REPO, start_new_session=True,
                                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            while not bag_dir.exists():
                time.sleep(0.1)
            cpu_before_s = cpu_seconds(Path(f"/proc/{recorder.pid}/stat"))
            published = int(subprocess.run([sys.executable, __file__, "--publish", mode], env=_env(), cwd=REPO,
                                           capture_output=True, text=True, timeout=600, check=True).stdout.split()[-1])
            time.sleep(2.0)
            cpu_s = cpu_seconds(Path(f"/proc/{recorder.pid}/stat")) - cpu_before_s
        finally:
            os.killpg(recorder.pid, signal.SIGINT)
            recorder.wait(timeout=60)
        bag = open_bag(bag_dir)
        sizes = [len(m.data) for _, _, m in bag.iter_raw()]
        span_s = (bag.report.end_ns - bag.report.start_ns) / 1e9
    label = "graph rate (20 slots at 100 ms)" if mode == "graph" else f"burst of {BURST:,}"
    return [
        {"benchmark": "bag recorder", "figure": f"{label}: messages/s", "value": len(sizes) / span_s, "unit": "msg/s",
         "command": COMMAND},
        {"benchmark": "bag recorder", "figure": f"{label}: MB/s", "value": sum(sizes) / span_s / 1e6, "unit": "MB/s",
         "command": COMMAND},
        {"benchmark": "bag recorder", "figure": f"{label}: dropped", "value": float(published - len(sizes)),
         "unit": "messages", "command": COMMAND},
        {"benchmark": "bag recorder", "figure": f"{label}: recorder process CPU per message", "value": cpu_s / published * 1e6,
         "unit": "us", "command": COMMAND},
    ]


def replay_figures() -> list[dict]:
    from rclpy.serialization import serialize_message

    import v2g_interfaces.msg as msgs
    from v2g_ros.bag.player import PlaySettings, run_player
    from v2g_ros.bag.reader import open_bag
    from v2g_ros.bag.writer import BagWriter, TopicSpec

    rows = []
    os.environ.update(ROS_DOMAIN_ID=str(DOMAIN_ID), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    with tempfile.TemporaryDirectory() as tmp:
        bag_dir = Path(tmp) / "timed"
        with BagWriter(bag_dir) as writer:
            writer.add_topic(TopicSpec("/bench/grid/state", "v2g_interfaces/msg/GridState"))
            for k in range(200):
                writer.write("/bench/grid/state", serialize_message(msgs.GridState(timeslot=k)), 10**9 + k * 10**7)
        bag = open_bag(bag_dir)
        for rate in (1.0, 10.0):
            errors_ms = np.abs(run_player(bag, PlaySettings(rate=rate)).timing_errors_s) * 1e3
            for name, value in (("median", np.median(errors_ms)), ("p95", np.percentile(errors_ms, 95))):
                rows.append({"benchmark": "bag replay", "figure": f"timing error at --rate {rate:g}, {name}",
                             "value": float(value), "unit": "ms", "command": COMMAND})
    return rows


def topic_round_trips(transitions_by_episode: list[list], n_days: int, n_agents: int, state_dim: int) -> float:
    """Episodes/s (wall) of a trainer node process fed over topics by this process."""
    import rclpy
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    import v2g_interfaces.msg as msgs

    trainer = subprocess.Popen(
        [sys.executable, "-m", "v2g_ros.training.trainer_node", "--graph-ids", *[f"graph_{d}" for d in range(n_days)],
         "--state-dim", str(state_dim), "--n-agents", str(n_agents), "--episodes", str(len(transitions_by_episode))],
        env=_env(), cwd=REPO, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.environ.update(ROS_DOMAIN_ID=str(DOMAIN_ID), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    rclpy.init()
    node = rclpy.create_node("bench_bag_rollouts")
    try:
        publisher = node.create_publisher(msgs.RolloutTransition, "/trainer/transitions",
                                          QoSProfile(depth=10_000, reliability=ReliabilityPolicy.RELIABLE))
        versions = []
        node.create_subscription(msgs.PolicyUpdate, "/trainer/policy", lambda m: versions.append(m.version),
                                 QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                            durability=DurabilityPolicy.TRANSIENT_LOCAL))
        while publisher.get_subscription_count() == 0 or not versions:
            rclpy.spin_once(node, timeout_sec=0.05)
        started = time.perf_counter()
        for episode, transitions in enumerate(transitions_by_episode):
            for t in transitions:
                publisher.publish(msgs.RolloutTransition(
                    timeslot=t.timeslot, graph_id=t.graph_id, day=t.day, agent_id=t.agent_id, obs=t.obs.tolist(),
                    action=t.action, log_prob=t.log_prob, reward=t.reward, cost=t.cost, done=t.done,
                    policy_version=episode, global_state=t.global_state.tolist()))
            while versions[-1] < episode + 1:
                rclpy.spin_once(node, timeout_sec=0.05)
        return len(transitions_by_episode) / (time.perf_counter() - started)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        os.killpg(trainer.pid, signal.SIGINT)
        trainer.wait(timeout=60)


def trainer_figures(episodes: int = 5) -> list[dict]:
    import torch

    from v2g_ros.training.trainer import TopicTrainer, Transition
    from v2g_ros.rl.buffer import EpisodeBatch
    from v2g_ros.rl.config import load_train_config
    from v2g_ros.rl.macpo import MACPO

    torch.set_num_threads(1)  # as `v2g train` and the trainer node
    cfg = load_train_config()
    n_agents, obs_dim, state_dim, n_slots, n_days = 4, 28, 55, 20, cfg.n_parallel_days
    rng = np.random.default_rng(0)

    def batch() -> EpisodeBatch:
        return EpisodeBatch(rng.normal(size=(n_slots, n_days, n_agents, obs_dim)).astype(np.float32),
                            rng.normal(size=(n_slots + 1, n_days, state_dim)).astype(np.float32),
                            rng.uniform(-1, 1, (n_slots, n_days, n_agents)).astype(np.float32),
                            rng.normal(-1, 0.1, (n_slots, n_days, n_agents)).astype(np.float32),
                            rng.normal(size=(n_slots, n_days)), rng.integers(0, 2, (n_slots, n_days, n_agents)) * 1.0)

    algorithm = MACPO(n_agents, obs_dim, state_dim, cfg)
    algorithm.update(batch(), rng)  # warm-up: the first call pays torch's one-off set-up
    batches = [batch() for _ in range(episodes)]
    started = time.process_time()
    for b in batches:
        algorithm.update(b, rng)
    in_process = episodes / (time.process_time() - started)

    graphs = tuple(f"graph_{d}" for d in range(n_days))
    trainer = TopicTrainer(cfg, n_agents, obs_dim, state_dim, n_slots, graphs)
    by_episode = []
    for episode, b in enumerate(batches):
        transitions = []
        by_episode.append(transitions)
        for d, graph in enumerate(graphs):
            for k in range(n_slots + 1):
                for i in range(n_agents):
                    last = k == n_slots
                    transitions.append(Transition(graph, episode, k, i, b.obs[min(k, n_slots - 1), d, i],
                                                  0.0 if last else float(b.actions[k, d, i]),
                                                  0.0 if last else float(b.log_probs[k, d, i]),
                                                  0.0 if last else float(b.rewards[k, d]),
                                                  0.0 if last else float(b.costs[k, d, i]), k >= n_slots - 1,
                                                  episode, b.global_state[k, d]))
    started = time.process_time()
    for transitions in by_episode:
        for t in transitions:
            trainer.add(t)
    assembled = episodes / (time.process_time() - started)
    over_topics = topic_round_trips(by_episode, n_days, n_agents, state_dim)
    return [
        {"benchmark": "bag trainer", "figure": "MACPO update in process (4 agents, 20 slots, 5 days)",
         "value": in_process, "unit": "episodes/s (CPU)", "command": COMMAND},
        {"benchmark": "bag trainer", "figure": "TopicTrainer: assembly from transitions + the same update",
         "value": assembled, "unit": "episodes/s (CPU)", "command": COMMAND},
        {"benchmark": "bag trainer", "figure": "trainer node over topics (publish day, wait for new version)",
         "value": over_topics, "unit": "episodes/s (wall)", "command": COMMAND},
    ]


def graph_training_figures(days: int = 2) -> list[dict]:
    """`v2g bringup --train --days N` on an 8-EV scenario (one graph) against the same episodes in process."""
    import yaml

    from v2g_ros.training.training_check import compare, in_process_run, read_trainer_bag
    from v2g_ros.rl.config import load_train_config

    with tempfile.TemporaryDirectory(prefix="bench_bag_graph_") as tmp:
        tmp = Path(tmp)
        scenario = yaml.safe_load((REPO / "config" / "scenario_default.yaml").read_text())
        scenario["fleet"]["n_ev"], scenario["fleet"]["eva_sizes"] = 8, [2, 2, 2, 2]
        (tmp / "scenario.yaml").write_text(yaml.safe_dump(scenario))
        training = yaml.safe_load((REPO / "config" / "train_default.yaml").read_text())
        training.update(episodes=days, n_parallel_days=1, scenario_config=str(tmp / "scenario.yaml"))
        (tmp / "train.yaml").write_text(yaml.safe_dump(training))
        started = time.perf_counter()
        result = subprocess.run([sys.executable, "-m", "v2g_ros.commands.bringup", "--config", str(tmp / "scenario.yaml"),
                                 "--train", "--train-config", str(tmp / "train.yaml"), "--days", str(days),
                                 "--log-dir", str(tmp / "logs"), "--trainer-bag", str(tmp / "trainer_bag"),
                                 "--shutdown-timeout-s", "5"], env=dict(os.environ), capture_output=True, text=True,
                                cwd=REPO, timeout=1800)
        over_graph_s = time.perf_counter() - started
        if result.returncode != 0:
            raise RuntimeError(f"bringup --train failed:\n{result.stdout}\n{result.stderr}")
        started = time.perf_counter()
        reference = in_process_run(load_train_config(tmp / "train.yaml"), days)
        in_process_s = time.perf_counter() - started
        worst = compare(read_trainer_bag(tmp / "trainer_bag"), reference, "graph_0")
    label = f"8 EVs, 1 graph, {days} days, default networks"
    return [
        {"benchmark": "bag trainer", "figure": f"real graph: v2g bringup --train ({label})",
         "value": days / over_graph_s, "unit": "episodes/s (wall)", "command": COMMAND},
        {"benchmark": "bag trainer", "figure": f"in process: v2g train's episodes ({label})",
         "value": days / in_process_s, "unit": "episodes/s (wall)", "command": COMMAND},
        {"benchmark": "bag trainer", "figure": "real graph vs in process: largest weight difference",
         "value": worst["weights"], "unit": "abs", "command": COMMAND},
        {"benchmark": "bag trainer", "figure": "real graph vs in process: largest rollout difference (rel.)",
         "value": max(worst[k] for k in ("obs", "global_state", "actions", "log_probs", "rewards", "costs")),
         "unit": "rel", "command": COMMAND},
    ]


def run() -> list[dict]:
    return (recorder_figures("graph") + recorder_figures("burst") + replay_figures() + trainer_figures()
            + graph_training_figures())


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--publish":
        publish(sys.argv[2])
        sys.exit(0)
    for row in run():
        print(f"{row['benchmark']:<14} {row['figure']:<62} {row['value']:>12.3f} {row['unit']}")

"""Shared helpers of the bag tests: sample bags and ROS 2 subprocesses that always end."""

from __future__ import annotations

import itertools
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]


def sample_messages(n_slots: int):
    """(topic, type, message) in publication order: a grid state and a batched EV state array per slot."""
    import v2g_interfaces.msg as msgs

    out = []
    for k in range(n_slots):
        grid = msgs.GridState(timeslot=k, day=2, base_load_kw=1500.0 + k, pv_kw=0.5 * k, sender="dso_grid")
        grid.grid_load_history_kw[:] = [float(k + i) for i in range(24)]
        grid.eva_power_budget_kw = [10.0 * k, 20.0]
        out.append(("/grid/state", "v2g_interfaces/msg/GridState", grid))
        # Every column one entry per EV, as the graph sends them (Fast CDR pads an empty float64[]
        # differently from rosbags' decoder, so a sample with empty columns would not be one).
        states = msgs.EvStateArray(timeslot=k, eva_id=1, sender="pos_allocator_1", ev_id=[100, 101, 102],
                                   soc=[0.25 + 0.125 * i for i in range(3)], plugged_in=[bool(i % 2) for i in range(3)],
                                   available=[True] * 3, departure_slot=[k + 5] * 3,
                                   **{name: [float(k + i) for i in range(3)] for name in (
                                       "energy_kwh", "capacity_kwh", "e_min_kwh", "e_max_kwh", "p_charge_max_kw",
                                       "p_discharge_max_kw", "applied_power_kw", "soh_pct", "equivalent_full_cycles",
                                       "stake_kwh")})
        out.append(("/eva_1/ev_states", "v2g_interfaces/msg/EvStateArray", states))
    return out


def write_sample_bag(bag_dir: Path, n_slots: int = 5, **writer_options) -> list:
    """A bag of sample_messages at log times 1e9 + k * 1e6 ns; returns the messages."""
    from rclpy.serialization import serialize_message

    from v2g_ros.bag.writer import BagWriter, TopicSpec

    messages = sample_messages(n_slots)
    with BagWriter(bag_dir, **writer_options) as writer:
        for index, (topic, type_name, message) in enumerate(messages):
            writer.add_topic(TopicSpec(topic, type_name))
            writer.write(topic, serialize_message(message), log_time_ns=1_000_000_000 + index * 1_000_000)
    return messages


GRAPHS = ("graph_b", "graph_a")  # deliberately unsorted: B follows sorted graph_id order
TRAINER_DIMS = {"n_agents": 2, "obs_dim": 28, "state_dim": 6, "n_slots": 4}


def small_train_config():
    from v2g_ros.rl.config import TrainConfig

    return TrainConfig(seed=3, hidden_sizes=(8, 8), critic_epochs=1, cg_iterations=3, line_search_steps=3)


def random_days(seed: int, n_agents=2, obs_dim=28, state_dim=6, n_slots=4):
    """Per graph: obs (K, N, 28), actions, log_probs (K, N), rewards (K,), costs (K, N), states (K+1, S)."""
    rng = np.random.default_rng(seed)
    return {g: dict(obs=rng.normal(size=(n_slots, n_agents, obs_dim)).astype(np.float32),
                    actions=rng.uniform(-1, 1, size=(n_slots, n_agents)).astype(np.float32),
                    log_probs=rng.normal(-1, 0.1, size=(n_slots, n_agents)).astype(np.float32),
                    rewards=rng.normal(size=n_slots).astype(np.float32).astype(np.float64),
                    costs=rng.integers(0, 2, size=(n_slots, n_agents)).astype(np.float64),
                    states=rng.normal(size=(n_slots + 1, state_dim)).astype(np.float32)) for g in GRAPHS}


def rollout_transitions(days, day=0, version=0):
    """Transitions of every graph's day, the day-end record (timeslot K) included."""
    from v2g_ros.training.trainer import Transition

    out = []
    for graph, d in days.items():
        K, n_agents = d["actions"].shape
        for k in range(K + 1):
            for i in range(n_agents):
                last = k == K
                out.append(Transition(
                    graph, day, k, i, d["obs"][k if not last else K - 1, i],
                    0.0 if last else float(d["actions"][k, i]), 0.0 if last else float(d["log_probs"][k, i]),
                    0.0 if last else float(d["rewards"][k]), 0.0 if last else float(d["costs"][k, i]),
                    k >= K - 1, version, d["states"][k]))
    return out


_domain_offsets = itertools.count()


def fresh_domain_id() -> int:
    """A ROS_DOMAIN_ID of this test process not used by an earlier test of it (no stale DDS state), in
    150-229: away from the low ids other engineers' graphs on this machine use."""
    return 150 + (os.getpid() * 7 + next(_domain_offsets)) % 80


class Processes:
    """Starts ROS 2 helper processes in their own process groups and ends every one of them."""

    def __init__(self, domain_id: int):
        self.env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                        PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]))
        self.started: list[subprocess.Popen] = []

    def start(self, *args: str, stdin: bool = False) -> subprocess.Popen:
        process = subprocess.Popen([sys.executable, *args], env=self.env, stdout=subprocess.PIPE,
                                   stderr=subprocess.STDOUT, text=True, start_new_session=True, cwd=REPO,
                                   stdin=subprocess.PIPE if stdin else None)
        self.started.append(process)
        return process

    def node(self, mode: str, *args: str, stdin: bool = False) -> subprocess.Popen:
        return self.start(str(HERE / "bag_test_nodes.py"), mode, *args, stdin=stdin)

    @staticmethod
    def wait_for_lines(process: subprocess.Popen, needles: list[str]) -> None:
        """Read the process's output until every needle has appeared (its readiness messages)."""
        missing = list(needles)
        while missing:
            line = process.stdout.readline()
            assert line, f"process ended before printing {missing}"
            missing = [n for n in missing if n not in line]

    def bag(self, *args: str) -> subprocess.Popen:
        return self.start("-m", "v2g_ros.commands.bag", *args)

    @staticmethod
    def finish(process: subprocess.Popen, timeout_s: float = 90) -> tuple[int, str]:
        output, _ = process.communicate(timeout=timeout_s)
        return process.returncode, output

    def stop_all(self) -> None:
        for process in self.started:
            if process.poll() is None:
                os.killpg(process.pid, signal.SIGINT)
        for process in self.started:
            try:
                process.communicate(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(process.pid, signal.SIGKILL)
                process.communicate()

"""The rclpy side of the trainer: topics in and out, and the MCAP log of what it learned from.

Subscribes RolloutTransition (raw: the bytes go to the bag as received, then are deserialised
once for the learner), publishes PolicyUpdate (reliable, transient local, depth 1: an agent that
starts late gets the current version at once) starting with version 0, the initial weights, so
every agent acts with a version the trainer knows; after each update it publishes the next version
and the learning metrics as NodeDiagnostics (``message`` = the metrics as JSON, ``counter_*`` =
version, episodes, rejected transitions). With a bag path, transitions, policy updates and metrics
are recorded to a rosbag2 MCAP bag as they pass.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

from v2g_ros.training.trainer import WEIGHTS_FORMAT, TopicTrainer, Transition
from v2g_ros.bag.writer import BagWriter, TopicSpec
from v2g_ros.graph.topics import TRAINER_METRICS as METRICS_TOPIC
from v2g_ros.graph.topics import TRAINER_POLICY as POLICY_TOPIC
from v2g_ros.graph.topics import TRAINER_TRANSITIONS as TRANSITIONS_TOPIC
from v2g_ros.graph.signing import TRAINER_NAME, Trust


@dataclass
class TrainerNodeSettings:
    graph_ids: tuple[str, ...]
    n_agents: int = 4
    obs_dim: int = 28
    state_dim: int = 0  # required: the length of RolloutTransition.global_state
    n_slots: int = 20
    episodes: int = 0  # stop after this many updates (0: run until stopped)
    bag_dir: Path | None = None
    transitions_topic: str = TRANSITIONS_TOPIC
    policy_topic: str = POLICY_TOPIC
    metrics_topic: str = METRICS_TOPIC
    keys_dir: Path | None = None  # the key set holding the trainer's private key (None: security off)


class TrainerNode:
    def __init__(self, node, trainer: TopicTrainer, settings: TrainerNodeSettings, trust=None):
        import v2g_interfaces.msg as msgs
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from rclpy.serialization import deserialize_message, serialize_message

        self.node, self.trainer, self.settings, self.msgs = node, trainer, settings, msgs
        self.trust = trust or Trust(None)
        self._deserialize, self._serialize = deserialize_message, serialize_message
        latched = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                             history=HistoryPolicy.KEEP_LAST, depth=1)
        stream = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=10_000)
        self.policy_publisher = node.create_publisher(msgs.PolicyUpdate, settings.policy_topic, latched)
        self.metrics_publisher = node.create_publisher(msgs.NodeDiagnostics, settings.metrics_topic, stream)
        self.bag = None
        if settings.bag_dir is not None:
            self.bag = BagWriter(Path(settings.bag_dir)).open()
            for topic, type_name in ((settings.transitions_topic, "v2g_interfaces/msg/RolloutTransition"),
                                     (settings.policy_topic, "v2g_interfaces/msg/PolicyUpdate"),
                                     (settings.metrics_topic, "v2g_interfaces/msg/NodeDiagnostics")):
                self.bag.add_topic(TopicSpec(topic, type_name))
        node.create_subscription(msgs.RolloutTransition, settings.transitions_topic, self.on_transition, stream,
                                 raw=True)
        self.publish_policy()

    def _record(self, topic: str, data: bytes) -> None:
        if self.bag is not None:
            self.bag.write(topic, data, log_time_ns=time.time_ns())

    def publish_policy(self) -> None:
        release = self.trainer.release()
        message = self.msgs.PolicyUpdate(timeslot=-1, stamp_ns=time.time_ns(), sender=self.node.get_name(),
                                         version=release.version, format=WEIGHTS_FORMAT, sha256=release.sha256)
        message.weights = release.weights
        self.trust.sign(message, identity=TRAINER_NAME)
        self.policy_publisher.publish(message)
        self._record(self.settings.policy_topic, self._serialize(message))

    def on_transition(self, data: bytes) -> None:
        self._record(self.settings.transitions_topic, data)
        metrics = self.trainer.add(Transition.from_message(self._deserialize(data, self.msgs.RolloutTransition)))
        if metrics is None:
            return
        self.publish_policy()
        rejected = sum(self.trainer.assembler.rejected.values())
        diagnostics = self.msgs.NodeDiagnostics(
            timeslot=-1, stamp_ns=time.time_ns(), sender=self.node.get_name(), level=0, message=json.dumps(metrics),
            counter_names=["version", "episodes", "rejected_transitions", "stale_batches"],
            counter_values=[self.trainer.version, self.trainer.episodes, rejected, self.trainer.stale_batches])
        self.metrics_publisher.publish(diagnostics)
        self._record(self.settings.metrics_topic, self._serialize(diagnostics))
        self.node.get_logger().info(f"episode {metrics['episode']}: reward {metrics['reward']:.4f}, "
                                    f"cost {metrics['cost']:.3f}, published policy version {self.trainer.version}")

    @property
    def done(self) -> bool:
        return bool(self.settings.episodes) and self.trainer.episodes >= self.settings.episodes

    def close(self) -> None:
        if self.bag is not None:
            self.bag.close(custom_data={"trainer_graph_ids": ",".join(self.trainer.graph_ids)})
            self.bag = None


def run_trainer(settings: TrainerNodeSettings, train_config, ros_args: list[str] | None = None,
                node_name: str = "trainer") -> int:
    """Spin until SIGINT / SIGTERM or ``episodes`` updates; always close the bag."""
    from rclpy.duration import Duration

    from v2g_ros.graph.entry import stoppable_node

    if settings.state_dim <= 0:
        raise ValueError("state_dim must be the length of RolloutTransition.global_state (> 0)")
    with stoppable_node(node_name, ros_args) as (node, executor, stop):
        trainer_node = None
        try:
            trainer = TopicTrainer(train_config, settings.n_agents, settings.obs_dim, settings.state_dim,
                                   settings.n_slots, settings.graph_ids)
            trainer_node = TrainerNode(node, trainer, settings, trainer_trust(settings))
            while not stop.requested and not trainer_node.done:
                executor.spin_once(timeout_sec=0.1)
            if trainer_node.done:  # let late subscribers fetch the final version before leaving
                trainer_node.policy_publisher.wait_for_all_acked(Duration(seconds=5))
        finally:
            if trainer_node is not None:
                trainer_node.close()
    return 0


def trainer_trust(settings: TrainerNodeSettings):
    """The trainer's signing key from its key set; without one its updates go unsigned, said once."""
    from v2g_ros.core.keys import KeySet

    if settings.keys_dir is None:
        print("SECURITY OFF: policy updates go unsigned; agents with security on refuse them (docs/security.md)",
              flush=True)
        return Trust(None)
    return Trust(KeySet.load(settings.keys_dir), [TRAINER_NAME])


def add_trainer_options(parser) -> None:
    """Options of the trainer node."""
    parser.add_argument("--graph-ids", nargs="+", required=True,
                        help="graph_id of every parallel environment; one update = one day of each")
    parser.add_argument("--state-dim", type=int, required=True, help="length of RolloutTransition.global_state")
    parser.add_argument("--n-agents", type=int, default=4, help="EVA agents per graph (default 4)")
    parser.add_argument("--obs-dim", type=int, default=28, help="observation length per agent (default 28)")
    parser.add_argument("--n-slots", type=int, default=20, help="timeslots per day, K (default 20)")
    parser.add_argument("--episodes", type=int, default=0, help="stop after this many updates (0: until Ctrl-C)")
    parser.add_argument("--train-config", type=Path, default=None,
                        help="training settings YAML (default config/train_default.yaml)")
    parser.add_argument("--seed", type=int, default=None, help="override the config's seed")
    parser.add_argument("--bag", type=Path, default=None,
                        help="record transitions, policy updates and metrics to this new bag directory")
    parser.add_argument("--keys", type=Path, default=None, metavar="DIR",
                        help="key set with the trainer's private key (v2g keys init; none: unsigned updates)")
    parser.add_argument("--transitions-topic", default=TRANSITIONS_TOPIC)
    parser.add_argument("--policy-topic", default=POLICY_TOPIC)
    parser.add_argument("--metrics-topic", default=METRICS_TOPIC)


def run_from_options(options, ros_args: list[str] | None = None) -> int:
    from v2g_ros.rl.config import load_train_config

    settings = TrainerNodeSettings(
        graph_ids=tuple(options.graph_ids), n_agents=options.n_agents, obs_dim=options.obs_dim,
        state_dim=options.state_dim, n_slots=options.n_slots, episodes=options.episodes, bag_dir=options.bag,
        transitions_topic=options.transitions_topic, policy_topic=options.policy_topic,
        metrics_topic=options.metrics_topic, keys_dir=options.keys,
    )
    return run_trainer(settings, load_train_config(options.train_config, seed=options.seed), ros_args=ros_args)


if __name__ == "__main__":
    import argparse
    import sys

    from rclpy.utilities import remove_ros_args

    parser = argparse.ArgumentParser(prog="trainer", description=__doc__.splitlines()[0])
    add_trainer_options(parser)
    sys.exit(run_from_options(parser.parse_args(remove_ros_args(sys.argv)[1:]), ros_args=sys.argv))

"""The eva_agent's training side: policy versions in, RolloutTransitions out (docs/bags.md).

With parameter `trainer` true the agent acts with the trainer's current PolicyUpdate instead of its
checkpoint, stochastically (v2g_ros.training.rollout.ExplorationPolicy: the in-process run's
normalisation and its seeded noise stream), waits before slot 0 until it holds a version >=
`min_policy_version`, keeps a version that arrives during the day pending until the day boundary,
reports the version it acts with in EvaSetpoint.policy_version, and publishes one RolloutTransition
per slot (reward, cost and global state derived from the graph's own messages by
v2g_ros.training.rollout.GraphRollout) plus the day-end record.

The eva_agent executable (v2g_ros.nodes.eva_agent) hands `attach_training` to the agent node, which
calls it once at construction: the graph layer below knows the session only by its hooks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from v2g_interfaces.msg import DsoIndices, EvaSetpoint, EvStateArray, GridState, PolicyUpdate, RolloutTransition

from v2g_ros.graph import topics
from v2g_ros.graph.agent_node import EvaAgentNode
from v2g_ros.graph.entry import NodeParameter
from v2g_ros.graph.messages import ledger_arrays, now_ns
from v2g_ros.graph.signing import TRAINER_NAME

# Trainer topics and QoS (v2g_ros.training.trainer_node, docs/bags.md): transitions are a reliable stream
# the trainer must not lose; the policy is latched so an agent that starts late gets the current one.
TRANSITIONS_TOPIC, POLICY_TOPIC = topics.TRAINER_TRANSITIONS, topics.TRAINER_POLICY
TRANSITIONS_QOS_DEPTH = 10_000
ACK_WAIT_S = 10.0  # at the day end: how long to wait for the trainer to acknowledge the transitions
MATCH_POLL_S = 0.1  # before slot 0: how often to check that the rollout's inputs are matched

# Declared by the node itself (command-line -p values reach it through the global ROS arguments).
TRAINING_PARAMETERS = (
    NodeParameter("trainer", False, "act with the trainer's PolicyUpdates and publish RolloutTransitions"),
    NodeParameter("graph_id", "graph_0", "id of this graph (parallel environment) in the transitions"),
    NodeParameter("train_seed", 0, "seed of the exploration noise stream (the training config's seed)", minimum=0),
    NodeParameter("n_graphs", 1, "parallel graphs B of the noise stream", minimum=1),
    NodeParameter("graph_index", 0, "this graph's position b in sorted graph_id order", minimum=0),
    NodeParameter("min_policy_version", 0, "do not act before holding at least this policy version", minimum=0),
    NodeParameter("reward_scale", 0.0, "training reward scale (0: the scenario config's reward.scale)", minimum=0.0),
    NodeParameter("transitions_topic", TRANSITIONS_TOPIC, "RolloutTransition topic"),
    NodeParameter("policy_topic", POLICY_TOPIC, "PolicyUpdate topic"),
)


@dataclass(frozen=True)
class TrainingSettings:
    graph_id: str
    train_seed: int
    n_graphs: int
    graph_index: int
    min_policy_version: int
    reward_scale: float
    transitions_topic: str
    policy_topic: str


def declare_training_parameters(node: Node) -> TrainingSettings | None:
    """The training settings of the node's parameters; None unless `trainer` is true."""
    values = {p.name: p.declare(node) for p in TRAINING_PARAMETERS}
    if not values.pop("trainer"):
        return None
    if values["reward_scale"] == 0:
        from v2g_ros.core.config import load_config

        config = node.declare_parameter("config", "").value or None
        values["reward_scale"] = float(load_config(config).reward.scale)
    return TrainingSettings(**values)


class TrainingSession:
    """The eva_agent's training side: policy versions in, RolloutTransitions out (docs/bags.md)."""

    def __init__(self, agent: EvaAgentNode, settings: TrainingSettings):
        from v2g_ros.training.rollout import GraphRollout

        self.agent, self.settings = agent, settings
        self.rollout = GraphRollout(agent.day, settings.reward_scale)
        self.explorer = None  # ExplorationPolicy of the version acting today
        self.pending = None  # a newer version, taken at the next day boundary
        self.day_index: int | None = None
        self.acted: dict[int, tuple[np.ndarray, float, float]] = {}  # k -> (raw obs, sampled action, log-prob)
        self.published = 0  # slots whose transition went out; K + 1 after the day-end record
        self.day_end: GridState | None = None
        for name in ("policy_updates", "rejected_policy_updates", "transitions_sent"):
            agent.diagnostics.counters.setdefault(name, 0)
        reader = topics.LOCKSTEP_READER_QOS
        latched = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                             history=HistoryPolicy.KEEP_LAST, depth=1)
        stream = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                            depth=TRANSITIONS_QOS_DEPTH)
        self.transition_pub = agent.create_publisher(RolloutTransition, settings.transitions_topic, stream)
        agent.create_subscription(PolicyUpdate, settings.policy_topic, self.on_policy, latched)
        # The rollout needs every message of these from slot 0 on: a reader matched late would get
        # only the latest (depth-1 writers), so the agent acts only once all of them are matched.
        self.inputs = [agent.create_subscription(DsoIndices, topics.DSO_INDICES, self.on_indices, reader)]
        for g in range(agent.day.n_eva):
            if g != agent.eva_id:
                self.inputs.append(agent.create_subscription(
                    EvStateArray, topics.eva_ledger(g), lambda m, g=g: self.on_ledger(m, g), reader))
            self.inputs.append(agent.create_subscription(
                EvaSetpoint, topics.eva_setpoint(g), lambda m, g=g: self.on_setpoint(m, g), reader))
        self.match_timer = agent.create_timer(MATCH_POLL_S, agent.try_act)
        agent.get_logger().info(f"training over topics as {settings.graph_id}: waiting for policy version >= "
                                f"{settings.min_policy_version} on {settings.policy_topic}")

    # ---- policy versions -----------------------------------------------------------------------
    def on_policy(self, msg: PolicyUpdate) -> None:
        from v2g_ros.training.rollout import ExplorationPolicy
        from v2g_ros.training.trainer import WEIGHTS_FORMAT, load_release

        held = self.pending or self.explorer
        if held is not None and msg.version <= held.version:
            return
        # Only the trainer's key makes an update: checked before a byte of the weights is read.
        rejection = self.agent.trust.check(msg, TRAINER_NAME, self.agent.diagnostics)
        if rejection is not None:
            self.agent.diagnostics.count("rejected_policy_updates")
            self.agent.get_logger().warning(f"PolicyUpdate version {msg.version} from {msg.sender!r} rejected: "
                                            f"{rejection.value}")
            return
        try:
            if msg.format != WEIGHTS_FORMAT:
                raise ValueError(f"format {msg.format!r}, expected {WEIGHTS_FORMAT!r}")
            checkpoint = load_release(bytes(msg.weights), msg.sha256)
            policy = ExplorationPolicy(checkpoint, self.agent.eva_id, self.settings.n_graphs, self.settings.graph_index)
        except Exception as error:  # a bad update must not stop the agent: it keeps the version it has
            self.agent.diagnostics.count("rejected_policy_updates")
            self.agent.get_logger().warning(f"PolicyUpdate version {msg.version} from {msg.sender!r} rejected: {error}")
            return
        self.agent.diagnostics.count("policy_updates")
        if self.acted:  # inside a day: swap at its end, never in the middle
            self.pending = policy
            return
        self.explorer = policy
        self.agent.try_act()

    def ready(self, day: int) -> bool:
        """Whether the agent may act in slot k of ``day``: it holds a version new enough."""
        if self.explorer is None or self.explorer.version < self.settings.min_policy_version:
            return False
        if self.day_index is None:
            if self.transition_pub.get_subscription_count() == 0 or any(
                    s.get_publisher_count() == 0 for s in self.inputs):
                return False  # the match timer tries again
            self.match_timer.cancel()
            self.day_index = int(day)
            self.explorer.start_day(self.settings.train_seed, self.day_index, self.agent.day.n_slots)
            self.agent.get_logger().info(f"day {day}: acting with policy version {self.explorer.version}")
        return True

    def act(self, k: int, raw_obs: np.ndarray) -> tuple[float, int]:
        sample, log_prob = self.explorer.act(raw_obs)
        self.acted[k] = (raw_obs, sample, log_prob)
        return float(np.clip(sample, -1.0, 1.0)), self.explorer.version

    # ---- what the rollout is derived from -------------------------------------------------------
    def on_ledger(self, msg: EvStateArray, eva_id: int) -> None:
        if (msg.eva_id == eva_id and msg.sender == topics.allocator_name(eva_id)
                and self.agent.trust.check(msg, msg.sender, self.agent.diagnostics) is None):
            self.rollout.add_ledger(eva_id, msg.timeslot, ledger_arrays(msg))
            self.flush()

    def on_setpoint(self, msg: EvaSetpoint, eva_id: int) -> None:
        if (msg.eva_id == eva_id and msg.sender in (topics.agent_name(eva_id), topics.allocator_name(eva_id))
                and self.agent.trust.check(msg, msg.sender, self.agent.diagnostics) is None):
            self.on_proposal(eva_id, msg.timeslot, msg.power_kw)

    def on_proposal(self, eva_id: int, k: int, power_kw: float) -> None:
        self.rollout.add_proposal(eva_id, k, power_kw)
        self.flush()

    def on_window(self, msg: GridState) -> None:
        self.rollout.add_window(msg.timeslot, msg.grid_load_history_kw)
        self.flush()

    def on_indices(self, msg: DsoIndices) -> None:
        if msg.sender == topics.DSO_NAME and self.agent.trust.check(msg, msg.sender, self.agent.diagnostics) is None:
            self.rollout.add_day_indices(msg.f3_degradation_cost)
            self.flush()

    def on_day_end(self, msg: GridState) -> None:
        self.day_end = msg
        self.rollout.add_window(msg.timeslot, msg.grid_load_history_kw)
        self.flush()
        if not self.agent.finished:  # the trainer cannot learn from this day until the rest arrives
            k = self.published
            missing = [name for name, value in (
                ("global state (a ledger or window)", self.rollout.global_state(k)),
                ("cost (a setpoint or ledger)", self.rollout.cost(k, self.agent.eva_id) if k < msg.timeslot else 0.0),
                ("reward (a window or the indices)", self.rollout.reward(k) if k < msg.timeslot else 0.0),
                ("own action", k in self.acted or k == msg.timeslot)) if value is None or value is False]
            self.agent.get_logger().warning(f"day end: transition of slot {k} still waits for {', '.join(missing)}")

    # ---- transitions ----------------------------------------------------------------------------
    def flush(self) -> None:
        """Publish every transition whose reward, cost and global state are known, in slot order."""
        n_slots = self.agent.day.n_slots
        while self.published < n_slots and self.published in self.acted:
            k = self.published
            # Cheapest first: flush runs on every input message, and cost() reruns the joint projection.
            reward = self.rollout.reward(k)
            state = None if reward is None else self.rollout.global_state(k)
            cost = None if state is None else self.rollout.cost(k, self.agent.eva_id)
            if cost is None:
                return
            obs, sample, log_prob = self.acted[k]
            self.publish(k, obs, sample, log_prob, reward, cost, state)
        if self.published == n_slots and self.day_end is not None:
            final_state = self.rollout.global_state(n_slots)
            if final_state is None:
                return
            self.publish(n_slots, self.acted[n_slots - 1][0], 0.0, 0.0, 0.0, 0.0, final_state)
            self.transition_pub.wait_for_all_acked(Duration(seconds=ACK_WAIT_S))
            if self.pending is not None:
                self.explorer, self.pending = self.pending, None
                self.agent.get_logger().info(f"day boundary: policy version {self.explorer.version} for the next day")
            self.agent.finished = True

    def publish(self, k: int, obs, action: float, log_prob: float, reward: float, cost: float, state) -> None:
        n_slots = self.agent.day.n_slots
        msg = RolloutTransition()
        msg.timeslot, msg.stamp_ns, msg.sender = k, now_ns(), self.agent.name
        msg.graph_id, msg.day, msg.agent_id = self.settings.graph_id, int(self.day_index), self.agent.eva_id
        msg.obs = np.asarray(obs, dtype=np.float32).tolist()
        msg.action, msg.log_prob, msg.reward, msg.cost = float(action), float(log_prob), float(reward), float(cost)
        msg.done = msg.time_limit = k >= n_slots - 1
        msg.policy_version = self.explorer.version
        msg.global_state = state.tolist()
        self.transition_pub.publish(msg)
        self.agent.diagnostics.count("transitions_sent")
        self.published = k + 1


def attach_training(agent: EvaAgentNode) -> TrainingSession | None:
    """The agent's training session when its parameter `trainer` is true, else None."""
    settings = declare_training_parameters(agent)
    return TrainingSession(agent, settings) if settings is not None else None

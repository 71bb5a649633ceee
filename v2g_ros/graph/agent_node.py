"""eva_agent: one per EVA; turns the grid state and its EVA's ledger into an EvaSetpoint.

Policy (ROS parameter `policy`): `checkpoint` (default) loads the MACPO checkpoint of parameter
`checkpoint` (core rl.checkpoint.load_policy; default the shipped checkpoints/macpo_default.pt) and
feeds it the observation the checkpoint was trained on (core observation.py, as the in-process env
computes it), applying its action reference as the env does; `zero` (action 0, the middle of the
SOP range), `uncontrolled` (action +1, charge at the SOP maximum, the safety projection keeps every
EV in its envelope), `flat_load` and `flat_deadline` (the flat-load rules of core observation.py on
the scale-free observation, the strategies FLAT and FLAT_DEADLINE of the in-process evaluation) need
no checkpoint. The choice is logged and reported in
policy_version (0 for the fallbacks), never taken silently.

Training over topics sits in the layer above (v2g_ros.training.session): the eva_agent executable
passes `attach_training`, a callable that gives the node its training session (or None). A session
answers ready(day), act(k, obs) -> (action, version) and the on_window / on_ledger / on_proposal /
on_day_end hooks the node calls; the node itself never imports the training package.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from rclpy.node import Node
from v2g_interfaces.msg import EvaSetpoint, EvStateArray, GridState

from v2g_ros.core import observation as observation_module
from v2g_ros.core.days import DayModel
from v2g_ros.core.evaluation import DeadlineFlatRule, FlatLoadRule
from v2g_ros.graph import slot_steps, topics
from v2g_ros.graph.lockstep import Diagnostics
from v2g_ros.graph.messages import ledger_arrays, now_ns
from v2g_ros.graph.signing import Trust
from v2g_ros.graph.validation import Rejection, validate_grid_state

if TYPE_CHECKING:  # the checkpoint reader is imported where a checkpoint is loaded
    from v2g_ros.rl.checkpoint import LoadedPolicy

FALLBACK_ACTIONS = {"zero": 0.0, "uncontrolled": 1.0}
RULE_POLICIES = {"flat_load": FlatLoadRule, "flat_deadline": DeadlineFlatRule}  # the in-process FLAT, FLAT_DEADLINE


def default_checkpoint_path() -> Path:
    """checkpoints/macpo_default.pt from the source tree, else from the package share dir."""
    repo = Path(__file__).resolve().parents[2] / "checkpoints" / "macpo_default.pt"
    if repo.is_file():
        return repo
    from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

    try:
        return Path(get_package_share_directory("v2g_ros")) / "checkpoints" / "macpo_default.pt"
    except PackageNotFoundError:
        return repo  # not installed either: the caller reports this path as missing


class GraphPolicy:
    """Action of one agent from its observation inputs; the MACPO policy or a documented fallback."""

    def __init__(self, day: DayModel, eva_id: int, policy: str, checkpoint: str):
        self.day, self.eva_id, self.kind = day, eva_id, policy
        self.version = 0
        self._policy: LoadedPolicy | None = None
        self.observation_kind, self.action_range, self.action_reference = "paper", "sop", "none"
        if policy in FALLBACK_ACTIONS:
            return
        if policy in RULE_POLICIES:  # the rule's settings, as its in-process strategy: action 0 on its reference
            rule = RULE_POLICIES[policy]()
            self.observation_kind, self.action_range, self.action_reference = (rule.observation_kind, rule.action_range,
                                                                               rule.action_reference)
            self._read_the_day(day)
            return
        if policy != "checkpoint":
            raise ValueError(f"eva_agent parameter policy = {policy!r}: must be one of "
                             f"'checkpoint', {', '.join(repr(p) for p in (*FALLBACK_ACTIONS, *RULE_POLICIES))}")
        from v2g_ros.rl.checkpoint import load_policy

        path = Path(checkpoint) if checkpoint else default_checkpoint_path()
        if not path.is_file():
            raise FileNotFoundError(f"eva_agent parameter checkpoint = {str(path)!r}: no such file; "
                                    "train one (v2g train) or run with policy:=flat_deadline|flat_load|zero|uncontrolled")
        self._policy = load_policy(str(path))
        self.version = int(getattr(self._policy, "version", 1))
        self.observation_kind, self.action_range = self._policy.observation_kind, self._policy.action_range
        self.action_reference = self._policy.action_reference
        self._read_the_day(day)

    def _read_the_day(self, day: DayModel) -> None:
        """The day-ahead knowledge the scale-free observation and the deadline rule read, once per day."""
        self.day_context = slot_steps.day_context(day)
        self.tariff_tilt = observation_module.tariff_tilt(self.day_context)[0]
        self.discharge_band = observation_module.discharge_band(self.day_context)[0]

    def reference(self, own: np.ndarray, deadline: Callable[[], Any]) -> float:
        """a_ref of this agent's observation (observation.reference_action, as the env applies it)."""
        inputs = deadline() if self.action_reference == "deadline_flat" else None
        return float(observation_module.reference_action(own, self.action_reference, self.action_range, inputs))

    def action(self, observation: Callable[[], np.ndarray], deadline: Callable[[], Any]) -> float:
        """The action for this slot; deadline gives slot_steps.agent_deadline_inputs when the reference reads them."""
        if self.kind in RULE_POLICIES:
            return self.reference(observation(), deadline)
        if self._policy is None:
            return FALLBACK_ACTIONS[self.kind]
        # this agent only knows its own row: its own network's action on it
        own = observation()
        action = self._policy.own_action(own, self.eva_id)
        if self.action_reference == "none":
            return action
        # the policy corrects its reference rule, as in the env (observation.reference_action)
        return float(np.clip(self.reference(own, deadline) + action, -1.0, 1.0))


class EvaAgentNode(Node):
    def __init__(self, day: DayModel, eva_id: int, policy: GraphPolicy,
                 attach_training: Callable[[EvaAgentNode], Any] | None = None, trust: Trust | None = None,
                 **node_options):
        super().__init__("eva_agent", namespace=topics.eva_namespace(eva_id), **node_options)
        self.trust = trust or Trust(None)
        self.day, self.eva_id, self.policy = day, eva_id, policy
        self.name = self.get_fully_qualified_name()
        self.diagnostics = Diagnostics(["setpoints_sent"])
        self.grid: GridState | None = None
        self.ledger: EvStateArray | None = None
        self.previous_energy_kwh = 0.0
        self.previous_timeslot = -1  # slot of the ledger before the current one
        self.acted_for = -1
        self.finished = False
        lock = topics.LOCKSTEP_QOS
        self.setpoint_pub = self.create_publisher(EvaSetpoint, topics.eva_setpoint(eva_id), lock)
        self.create_subscription(GridState, topics.GRID_STATE, self.on_grid, topics.LOCKSTEP_READER_QOS)
        self.create_subscription(EvStateArray, topics.eva_ledger(eva_id), self.on_ledger, topics.LOCKSTEP_READER_QOS)
        self.training = attach_training(self) if attach_training is not None else None
        if self.training is None:
            self.get_logger().info(f"policy {policy.kind} (version {policy.version})")

    def on_grid(self, msg: GridState) -> None:
        # The day's end too is the DSO's alone: its name and its signature, before anything acts on it.
        rejection = (Rejection.UNKNOWN_SENDER if msg.sender != topics.DSO_NAME
                     else self.trust.check(msg, topics.DSO_NAME, self.diagnostics))
        if rejection is None and msg.phase == GridState.PHASE_DAY_END:
            if self.training is None:
                self.finished = True
            else:
                self.training.on_day_end(msg)
            return
        rejection = rejection or validate_grid_state(msg)
        if rejection is not None:
            self.diagnostics.count(rejection)
            return
        if msg.phase == GridState.PHASE_OPEN and len(msg.eva_power_budget_kw) == 0:
            self.grid = msg
            if self.training is not None:
                self.training.on_window(msg)
            self.try_act()

    def on_ledger(self, msg: EvStateArray) -> None:
        if msg.eva_id != self.eva_id or msg.sender != topics.allocator_name(self.eva_id):
            self.diagnostics.count(Rejection.WRONG_EVA if msg.eva_id != self.eva_id else Rejection.UNKNOWN_SENDER)
            return
        rejection = self.trust.check(msg, msg.sender, self.diagnostics)
        if rejection is not None:
            self.diagnostics.count(rejection)
            return
        if self.ledger is not None and msg.timeslot <= self.ledger.timeslot:
            self.diagnostics.count(Rejection.STALE if msg.timeslot < self.ledger.timeslot else Rejection.DUPLICATE)
            return
        if self.ledger is not None:
            self.previous_energy_kwh = float(np.sum(self.ledger.energy_kwh))
            self.previous_timeslot = self.ledger.timeslot
        self.ledger = msg
        if self.training is not None:
            self.training.on_ledger(msg, self.eva_id)
        self.try_act()

    def try_act(self) -> None:
        grid, ledger = self.grid, self.ledger
        if grid is None or ledger is None or grid.timeslot != ledger.timeslot or grid.timeslot <= self.acted_for:
            return
        if self.training is not None and not self.training.ready(grid.day):
            return  # no policy version to act with yet: try_act runs again when one arrives
        k = grid.timeslot
        self.acted_for = k
        columns = ledger_arrays(ledger)
        aggregate = slot_steps.eva_aggregate(self.day, columns)
        # |E^k - E^{k-1}|: battery energy all the EVA's EVs moved in slot k-1 (0 before the first slot,
        # and for the first slot after a restart, when the previous ledger is unknown).
        moved_kwh = (float(np.sum(ledger.energy_kwh)) - self.previous_energy_kwh
                     if k > 0 and self.previous_timeslot == k - 1 else 0.0)
        needed = slot_steps.ledger_needs_kwh(self.day, columns) if self.policy.observation_kind == "scale_free" else None

        def observation() -> np.ndarray:
            if self.policy.observation_kind == "scale_free":
                return slot_steps.scale_free_agent_observation(self.day, self.policy.day_context, self.eva_id, k,
                                                               grid.grid_load_history_kw, columns, aggregate, moved_kwh,
                                                               needed)
            return slot_steps.agent_observation(grid.grid_load_history_kw, grid.tariff_per_kwh, aggregate.energy_kwh,
                                             moved_kwh)

        if self.training is None:
            action = self.policy.action(
                observation, lambda: slot_steps.agent_deadline_inputs(self.day, self.policy.tariff_tilt,
                                                                   self.policy.discharge_band, k, columns, needed))
            action, version = float(np.clip(action, -1.0, 1.0)), self.policy.version
        else:
            action, version = self.training.act(k, observation())
        msg = EvaSetpoint()
        msg.timeslot, msg.stamp_ns, msg.sender, msg.eva_id, msg.day = k, now_ns(), self.name, self.eva_id, grid.day
        msg.action = action
        if self.policy.action_range == "feasible":
            msg.power_kw = slot_steps.action_to_power_kw(action, aggregate.feasible_low_kw, aggregate.feasible_high_kw)
        else:
            msg.power_kw = slot_steps.action_to_power_kw(action, aggregate.power_min_kw, aggregate.power_max_kw)
        msg.policy_version = version
        self.trust.sign(msg)
        self.setpoint_pub.publish(msg)
        self.diagnostics.count("setpoints_sent")
        if self.training is not None:
            self.training.on_proposal(self.eva_id, k, msg.power_kw)

"""ev_battery: per-EV rclpy nodes (many per process) and the batched per-EVA EV fleet node.

Per-EV mode: node /eva_<i>/ev_<id> takes its entry of the EVA's /eva_<i>/ev_setpoints
(EvSetpointArray; the host process receives it once for all its EV nodes, SharedSlotData) and
publishes /eva_<i>/ev_<id>/state (EvState): at start the state for slot 0, then after each applied
setpoint the state for the next slot (the EV contract, docs/graph.md). Batched mode: one node per
EVA, /eva_<i>/ev_states (EvStateArray) and /eva_<i>/ev_setpoints. The battery itself is
v2g_ros.graph.ev_logic.EvBatteries (core models); invalid setpoints are rejected and counted.
"""

from __future__ import annotations

import json
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from v2g_interfaces.msg import (EvSetpointArray, EvState, EvStateArray, GridState, NodeDiagnostics,
                                PosProposal, PosVote)

from v2g_ros.graph import topics
from v2g_ros.graph.ev_logic import EvBatteries
from v2g_ros.graph.lockstep import Diagnostics
from v2g_ros.graph.messages import (diagnostics_message, ev_state_array, ev_state_messages, find_sorted_ids,
                                    ledger_arrays, now_ns)
from v2g_ros.graph.pos_participant import Call, PosParticipant, SlotContextCache, VoteOut
from v2g_ros.graph.signing import Trust
from v2g_ros.core.days import DayModel
from v2g_ros.graph.validation import EvLimits, Rejection, validate_ev_setpoint, validate_ev_setpoint_columns


def _limits(batteries: EvBatteries, n: int) -> EvLimits:
    return EvLimits(int(batteries.eva_ids[n]), float(batteries.capacity_kwh[n]),
                    float(batteries.p_charge_hw_kw[n]), float(batteries.p_discharge_hw_kw[n]))


def _timeslot_rejection(msg_timeslot: int, current: int) -> Rejection | None:
    if msg_timeslot < current:
        return Rejection.STALE
    if msg_timeslot > current:
        return Rejection.FUTURE
    return None


def _sender_rejection(sender: str, eva_id: int) -> Rejection | None:
    """EV setpoints are taken from the EVA's allocator only."""
    return None if sender == topics.allocator_name(eva_id) else Rejection.UNKNOWN_SENDER


@dataclass(frozen=True)
class RoundMessage:
    """A decoded PosProposal from the round topic: a call (no ev_ids) or a block."""

    timeslot: int
    eva_id: int
    sender: str
    round: int
    proposer_ev_id: int
    setpoint_kw: float
    ev_ids: np.ndarray
    power_kw: np.ndarray
    digest: int
    rejection: Rejection | None = None  # its signature is not its owner's (the allocator's, the proposer's)


@dataclass(frozen=True)
class SetpointArray:
    """A decoded EvSetpointArray: each EV's power by its id (None: ev_id and power_kw differ in length)."""

    timeslot: int
    eva_id: int
    sender: str
    power_by_ev: dict[int, float] | None
    rejection: Rejection | None = None  # its signature is not the allocator's


@dataclass(frozen=True)
class SetpointEntry:
    """One EV's entry of a setpoint array, in the fields validate_ev_setpoint reads."""

    eva_id: int
    ev_id: int
    power_kw: float


class SharedSlotData:
    """What the EV nodes of one process share: the broadcasts of their EVA (the setpoint array; for
    the PoS rounds the slot context, round calls and blocks), received once and decoded once, and
    the SlotContextCache built on them.

    The host process holds one subscription per broadcast topic and hands every message to each
    of its EV nodes in turn (subscribe()), instead of one subscription per EV node: DDS delivered
    each broadcast to each of the 127 readers of an EVA's host process separately (a sample, a
    listener wake-up and an acknowledgement per reader, ~0.3 ms of CPU each on this machine), 3-4
    broadcasts per EV node and slot, more than half of a 509-EV step (bench_graph.py --phases).
    Each node still takes its own part: it checks the message, takes its own setpoint entry or role,
    and publishes its own state, proposal and vote on its own publishers. Identical bytes are the
    identical message: what each node receives is what its own subscription would deliver."""

    def __init__(self, day: DayModel, eva_id: int, trust: Trust | None = None, diagnostics: Diagnostics | None = None):
        self.eva_id = eva_id
        self.contexts = SlotContextCache(day, eva_id)
        self._last: dict[type, tuple[bytes, object]] = {}
        # Each broadcast's signature is checked once, with its decoding, for all the process's EV nodes.
        self.trust, self.diagnostics = trust or Trust(None), diagnostics
        self.allocator = topics.allocator_name(eva_id)

    def subscribe(self, node: Node, ev_nodes: list) -> None:
        """Receive the EVA's broadcasts on `node` and hand each to every one of `ev_nodes`."""
        def to_all(handler_name: str):
            handlers = [getattr(ev, handler_name) for ev in ev_nodes]

            def deliver(raw: bytes) -> None:
                for handler in handlers:
                    handler(raw)
            return deliver

        node.create_subscription(EvStateArray, topics.pos_context(self.eva_id), to_all("on_context"),
                                 topics.LOCKSTEP_READER_QOS, raw=True)
        node.create_subscription(PosProposal, topics.pos_round(self.eva_id), to_all("on_round_message"),
                                 topics.ROUND_QOS, raw=True)
        node.create_subscription(EvSetpointArray, topics.ev_setpoints(self.eva_id), to_all("on_setpoints"),
                                 topics.LOCKSTEP_READER_QOS, raw=True)

    def _decode_once(self, raw: bytes, msg_type: type, convert):
        last = self._last.get(msg_type)
        if last is None or last[0] != raw:
            last = (raw, convert(deserialize_message(raw, msg_type)))
            self._last[msg_type] = last
        return last[1]

    def decode_context(self, raw: bytes) -> tuple[int, int, str, dict, Rejection | None]:
        """(timeslot, eva_id, sender, ledger arrays, signature rejection) of a serialized EvStateArray."""
        return self._decode_once(raw, EvStateArray, lambda msg: (int(msg.timeslot), int(msg.eva_id), msg.sender,
                                                                 ledger_arrays(msg),
                                                                 self.trust.check(msg, self.allocator, self.diagnostics)))

    def decode_setpoints(self, raw: bytes) -> SetpointArray:
        def convert(msg) -> SetpointArray:
            ev_ids, power = list(msg.ev_id), list(msg.power_kw)
            # The first entry of an EV counts (a repeated id is not a second setpoint).
            by_ev = dict(reversed(list(zip(ev_ids, power)))) if len(ev_ids) == len(power) else None
            return SetpointArray(int(msg.timeslot), int(msg.eva_id), msg.sender, by_ev,
                                 self.trust.check(msg, self.allocator, self.diagnostics))
        return self._decode_once(raw, EvSetpointArray, convert)

    def decode_round(self, raw: bytes) -> RoundMessage:
        def convert(msg) -> RoundMessage:
            # A call is the allocator's, a block its proposer's (relayed unchanged by the allocator).
            owner = (self.allocator if len(msg.ev_ids) == 0 else
                     topics.ev_sender_names(self.eva_id, int(msg.proposer_ev_id))[0])
            return RoundMessage(
                int(msg.timeslot), int(msg.eva_id), msg.sender, int(msg.consensus_round), int(msg.proposer_ev_id),
                float(msg.setpoint_kw), np.asarray(msg.ev_ids, dtype=np.int64), np.asarray(msg.power_kw, dtype=float),
                int(msg.digest), self.trust.check(msg, owner, self.diagnostics))
        return self._decode_once(raw, PosProposal, convert)


class EvBatteryNode(Node):
    """One EV: its own name, namespace and topics; holds that EV's SOC/SOP/SOH."""

    def __init__(self, day: DayModel, fleet_index: int, diagnostics: Diagnostics, byzantine: bool = False,
                 shared: SharedSlotData | None = None, trust: Trust | None = None, **node_options):
        fleet = day.scenario.fleet
        self.ev_id = int(fleet.ev_id[fleet_index])
        self.eva_id = int(fleet.eva_index[fleet_index])
        super().__init__(topics.ev_node_name(self.ev_id), namespace=topics.eva_namespace(self.eva_id),
                         **node_options)
        self.battery = EvBatteries(day, np.array([fleet_index]))
        self.limits = _limits(self.battery, 0)
        self.diagnostics = diagnostics
        self.state_pub = self.create_publisher(EvState, topics.ev_state(self.eva_id, self.ev_id), topics.LOCKSTEP_QOS)
        # The EVA's broadcasts (its setpoint array; the PoS rounds of pos_participant.py: the slot's
        # public data, the round calls and blocks), received by the process for all its EV nodes
        # (`shared`, SharedSlotData.subscribe) or, alone, by this node itself.
        own_broadcasts = shared is None
        self.trust = trust or Trust(None)
        self.shared = SharedSlotData(day, self.eva_id, self.trust, diagnostics) if own_broadcasts else shared
        self.participant = PosParticipant(day, self.eva_id, self.ev_id, byzantine, self.shared.contexts)
        self.name = self.get_fully_qualified_name()
        self.trust.host(self.name)
        self.allocator = topics.allocator_name(self.eva_id)  # shares the MAC key of this EV's states and votes
        self.proposal_pub = self.create_publisher(PosProposal, topics.pos_proposal(self.eva_id), topics.ROUND_WRITER_QOS)
        self.vote_pub = self.create_publisher(PosVote, topics.pos_vote(self.eva_id), topics.ROUND_WRITER_QOS)
        if own_broadcasts:
            self.shared.subscribe(self, [self])
        self.publish_state()

    def on_context(self, raw: bytes) -> None:
        timeslot, eva_id, sender, ledger, signature_rejection = self.shared.decode_context(raw)
        rejection = (Rejection.WRONG_EVA if eva_id != self.eva_id else
                     Rejection.UNKNOWN_SENDER if sender != topics.allocator_name(self.eva_id) else signature_rejection)
        if rejection is not None:
            self.diagnostics.count(rejection)
            return
        self.send(self.participant.on_ledger(timeslot, ledger))

    def on_round_message(self, raw: bytes) -> None:
        msg = self.shared.decode_round(raw)
        if msg.eva_id != self.eva_id or msg.rejection is not None:
            self.diagnostics.count(Rejection.WRONG_EVA if msg.eva_id != self.eva_id else msg.rejection)
            return
        if msg.ev_ids.size == 0:  # the allocator's call for the round
            if msg.sender != topics.allocator_name(self.eva_id):
                self.diagnostics.count(Rejection.UNKNOWN_SENDER)
                return
            self.send(self.participant.on_call(Call(msg.timeslot, msg.round, msg.proposer_ev_id, msg.setpoint_kw)))
        elif msg.sender == topics.ev_sender_names(self.eva_id, msg.proposer_ev_id)[0]:  # a block: the proposer's
            self.send(self.participant.on_proposal(msg.timeslot, msg.round, msg.proposer_ev_id, msg.setpoint_kw,
                                                   msg.ev_ids, msg.power_kw, msg.digest))
        else:
            self.diagnostics.count(Rejection.UNKNOWN_SENDER)

    def send(self, outputs: list) -> None:
        for out in outputs:
            if isinstance(out, VoteOut):
                msg = PosVote()
                msg.timeslot, msg.stamp_ns, msg.sender, msg.eva_id = self.participant.timeslot, now_ns(), self.name, self.eva_id
                msg.consensus_round, msg.voter_ev_id, msg.proposal_digest = out.round, self.ev_id, out.digest
                msg.approve, msg.reason = out.approve, out.reason
                self.trust.sign(msg, mac_peer=self.allocator)
                self.vote_pub.publish(msg)
            else:
                msg = PosProposal()
                msg.timeslot, msg.stamp_ns, msg.sender, msg.eva_id = out.timeslot, now_ns(), self.name, self.eva_id
                msg.consensus_round, msg.proposer_ev_id, msg.setpoint_kw = out.round, out.proposer_ev_id, out.setpoint_kw
                msg.ev_ids = [int(e) for e in out.ev_ids]
                msg.power_kw = [float(p) for p in out.power_kw]
                msg.digest = int(out.digest)
                self.trust.sign(msg)  # Ed25519: every EV verifies the relayed block against this EV's key
                self.proposal_pub.publish(msg)  # to the allocator, which relays it as the round's block

    @property
    def finished(self) -> bool:
        return self.battery.day_over

    def state_message(self) -> EvState:
        """The EvState of the current boundary, unsigned."""
        return ev_state_messages(self.battery.report(), self.name)[0]

    def publish_state(self) -> None:
        msg = self.state_message()
        self.trust.sign(msg, mac_peer=self.allocator)
        self.state_pub.publish(msg)

    def on_setpoints(self, raw: bytes) -> None:
        """The EVA's setpoint array: this EV takes its own entry (none: not addressed to it)."""
        msg = self.shared.decode_setpoints(raw)
        if msg.eva_id != self.eva_id or msg.power_by_ev is None:
            self.diagnostics.count(Rejection.WRONG_EVA if msg.eva_id != self.eva_id else Rejection.OUT_OF_RANGE)
            return
        power_kw = msg.power_by_ev.get(self.ev_id)
        if power_kw is None:
            return
        rejection = (validate_ev_setpoint(SetpointEntry(msg.eva_id, self.ev_id, power_kw), self.ev_id, self.eva_id,
                                          self.limits)
                     or _sender_rejection(msg.sender, self.eva_id)
                     or msg.rejection
                     or _timeslot_rejection(msg.timeslot, self.battery.timeslot))
        if rejection is not None:
            self.diagnostics.count(rejection)
            return
        self.apply_setpoint(power_kw)

    def apply_setpoint(self, power_kw: float) -> None:
        """A valid setpoint of the current slot: the battery model applies it (a charger gateway's EV
        hands it to its charger instead, graph/ocpp/gateway_node.py)."""
        self.battery.apply(np.array([power_kw]))
        self.diagnostics.count("setpoints_applied")
        self.publish_state()


class EvFleetNode(Node):
    """Batched mode: all EVs of one EVA in one node and one message per slot each way."""

    def __init__(self, day: DayModel, eva_id: int, diagnostics: Diagnostics, trust: Trust | None = None,
                 **node_options):
        super().__init__(topics.EV_FLEET_NODE, namespace=topics.eva_namespace(eva_id), **node_options)
        self.eva_id = eva_id
        self.trust = trust or Trust(None)
        self.trust.host(self.get_fully_qualified_name())
        self.battery = EvBatteries(day, day.ev_index_of_eva(eva_id))
        # Entries of a setpoint array are found by EV id: the fleet's ids sorted, with their rows.
        self.sorted_rows = np.argsort(self.battery.ev_ids)
        self.sorted_ev_ids = self.battery.ev_ids[self.sorted_rows].astype(np.int64)
        self.diagnostics = diagnostics
        self.state_pub = self.create_publisher(EvStateArray, topics.ev_states_batched(eva_id), topics.LOCKSTEP_QOS)
        self.create_subscription(EvSetpointArray, topics.ev_setpoints(eva_id), self.on_setpoints,
                                 topics.LOCKSTEP_READER_QOS)
        self.publish_state()

    @property
    def finished(self) -> bool:
        return self.battery.day_over

    def publish_state(self) -> None:
        report = self.battery.report()
        msg = ev_state_array(report.timeslot, self.get_fully_qualified_name(), self.eva_id, report)
        self.trust.sign(msg)
        self.state_pub.publish(msg)

    def on_setpoints(self, msg: EvSetpointArray) -> None:
        rejection = None if msg.eva_id == self.eva_id else Rejection.WRONG_EVA
        rejection = rejection or _sender_rejection(msg.sender, self.eva_id)
        rejection = rejection or self.trust.check(msg, msg.sender, self.diagnostics)
        rejection = rejection or _timeslot_rejection(msg.timeslot, self.battery.timeslot)
        if rejection is None and len(msg.ev_id) != len(msg.power_kw):
            rejection = Rejection.OUT_OF_RANGE  # entries without a power (or power without an EV)
        if rejection is not None:
            self.diagnostics.count(rejection)
            return
        # The first entry of an EV counts (a repeated id is not a second setpoint), as in the per-EV
        # path (SharedSlotData.decode_setpoints).
        all_ev_ids = np.asarray(msg.ev_id, dtype=np.int64)
        first = np.sort(np.unique(all_ev_ids, return_index=True)[1])
        ev_ids, power_kw = all_ev_ids[first], np.asarray(msg.power_kw, dtype=float)[first]
        position, known = find_sorted_ids(self.sorted_ev_ids, ev_ids)
        rows = self.sorted_rows[position]
        rejections = validate_ev_setpoint_columns(power_kw, known, self.battery.p_charge_hw_kw[rows],
                                                  self.battery.p_discharge_hw_kw[rows])
        accepted = np.array([reason is None for reason in rejections], dtype=bool)
        for reason in set(rejections[~accepted]):
            self.diagnostics.count(reason, int(np.sum(rejections == reason)))
        power = np.zeros(self.battery.n_ev)  # an EV without a valid setpoint idles this slot
        power[rows[accepted]] = power_kw[accepted]
        self.battery.apply(power)
        self.diagnostics.count("setpoints_applied", int(accepted.sum()))
        self.publish_state()


class EvHostNode(Node):
    """The process's own node: watches the grid state for the day's end and reports diagnostics."""

    def __init__(self, eva_id: int, diagnostics: Diagnostics, result_path: str = "", trust: Trust | None = None,
                 **node_options):
        super().__init__(f"ev_host_{eva_id}", **node_options)
        self.diagnostics = diagnostics
        self.trust = trust or Trust(None)
        self.result_path = result_path
        self.day_ended = False
        self.ev_nodes: list = []  # the EV nodes of this process (EvBatteryNode or EvFleetNode), for describe()
        self.diag_pub = self.create_publisher(NodeDiagnostics, topics.DIAGNOSTICS, topics.ROUND_WRITER_QOS)
        self.create_subscription(GridState, topics.GRID_STATE, self.on_grid, topics.LOCKSTEP_READER_QOS)

    @property
    def finished(self) -> bool:
        return self.day_ended

    def describe(self) -> str:
        """How many of this process's EVs are at which slot (run.py prints it on SIGUSR2)."""
        slots = Counter(int(ev.battery.timeslot) for ev in self.ev_nodes)
        return f"EVs per slot {dict(sorted(slots.items()))}; day ended {self.day_ended}"

    def on_grid(self, msg: GridState) -> None:
        rejection = (Rejection.UNKNOWN_SENDER if msg.sender != topics.DSO_NAME
                     else self.trust.check(msg, topics.DSO_NAME, self.diagnostics))
        if rejection is not None:  # only the DSO ends the day
            self.diagnostics.count(rejection)
            return
        if msg.phase == GridState.PHASE_DAY_END and not self.day_ended:
            self.day_ended = True
            self.write_result()
        if len(msg.eva_power_budget_kw) == 0:  # once per slot
            self.publish_diagnostics(msg.timeslot)

    def write_result(self) -> None:
        if self.result_path:
            Path(self.result_path).write_text(json.dumps(dict(zip(*self.diagnostics.as_lists()))))

    def destroy_node(self) -> None:
        self.write_result()  # also when stopped before the day's end reached this process
        super().destroy_node()

    def publish_diagnostics(self, timeslot: int) -> None:
        rejected = self.diagnostics.rejected_total
        self.diag_pub.publish(diagnostics_message(timeslot, self.get_fully_qualified_name(), bool(rejected),
                                                  f"{rejected} messages rejected", self.diagnostics))

"""The DSO's budget message is an allocator's single source for its EVA state, and the allocation of
slot k waits for both the budget of k and the allocator's own collection of k, in any arrival order.

The agent's setpoint and the DSO's budget come from different writers (DDS orders messages per
writer only), and the DSO can close a phase without an EVA's reports (a timeout), so its opening
and budget for k can reach an allocator still collecting k. Checked here: the decision logic
(lockstep.SetpointGate, validation.validate_grid_budget, lockstep.check_timeout_nesting) as pure
functions, then a real PosAllocatorNode whose callbacks are fed the messages in each order,
in-process and unspun: the order is the test's, not discovery's or the scheduler's.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from v2g_ros.graph.lockstep import SetpointGate, SlotBudget, check_timeout_nesting
from v2g_ros.graph.validation import Rejection, validate_grid_budget

AGENT = "/eva_0/eva_agent"
ALLOCATOR = "/eva_0/pos_allocator"
AGENT_KW, BUDGET_KW = 5.0, 3.0  # the projection cut the agent's 5 kW to 3 kW: a violation
CUT = SlotBudget(BUDGET_KW, AGENT_KW, AGENT, True)


# ---- the gate, pure ------------------------------------------------------------------------
@pytest.mark.parametrize("budget_first", [False, True], ids=["setpoint-first", "budget-first"])
def test_gate_allocates_on_the_budget_and_reports_what_it_says_in_either_order(budget_first):
    gate = SetpointGate(AGENT)
    gate.open(4)
    offers = [lambda: gate.offer_setpoint(4), lambda: gate.offer_budget(4, CUT)]
    for offer in offers[::-1] if budget_first else offers:
        assert offer() is None
    assert gate.ready and gate.take() == CUT
    assert not gate.ready  # taken once


def test_gate_needs_no_agent_setpoint_and_the_dsos_flag_stands():
    gate = SetpointGate(AGENT)
    gate.open(0)
    # An eq. 6 cut shared by several EVAs can flag an EVA whose own power moved by < 1e-6 kW: the
    # DSO's flag is reported, not a comparison of setpoint and budget.
    shared_cut = SlotBudget(2.0 + 5e-7, 2.0, AGENT, True)
    assert gate.offer_budget(0, shared_cut) is None and gate.ready
    assert gate.take().violation


def test_gate_classifies_late_and_early_messages():
    gate = SetpointGate(AGENT)
    gate.open(4)
    assert gate.offer_setpoint(3) is Rejection.STALE  # slot 3 never accepted, and no budget said it was projected
    assert gate.offer_setpoint(5) is Rejection.FUTURE
    assert gate.offer_budget(5, CUT) is Rejection.FUTURE
    assert gate.offer_budget(3, CUT) is Rejection.STALE
    assert gate.offer_setpoint(4) is None
    assert gate.offer_setpoint(4) is Rejection.DUPLICATE
    assert gate.offer_budget(4, CUT) is None
    assert gate.offer_budget(4, CUT) is Rejection.DUPLICATE
    gate.take()
    gate.open(5)  # the next slot starts empty
    assert (gate.opened, gate.held, gate.budget, gate.setpoint_seen) == (False, False, None, False)
    # A late copy of slot 4's accepted setpoint stays a duplicate after slot 5 opened, as in SlotCollector.
    assert gate.offer_setpoint(4) is Rejection.DUPLICATE
    assert gate.offer_budget(4, CUT) is Rejection.DUPLICATE
    with pytest.raises(ValueError, match="timeslots only increase"):
        gate.open(5)


def test_gate_accepts_the_projected_setpoint_arriving_after_its_budget_even_a_slot_later():
    gate = SetpointGate(AGENT)
    gate.open(2)
    gate.offer_budget(2, CUT)  # the DSO had the agent's setpoint before this node did
    gate.take()
    gate.open(3)
    assert gate.offer_setpoint(2) is None  # the one the DSO projected: late here, no rejection
    assert gate.offer_setpoint(2) is Rejection.DUPLICATE


@pytest.mark.parametrize("sender", [ALLOCATOR, ""], ids=["hold-projected", "none-came"])
def test_gate_calls_an_agent_setpoint_stale_when_its_slot_ran_without_it(sender):
    gate = SetpointGate(AGENT)
    gate.open(2)
    gate.offer_budget(2, SlotBudget(1.5, 1.5, sender, sender == ""))
    assert gate.offer_setpoint(2) is Rejection.STALE
    gate.take()
    gate.open(3)
    assert gate.offer_setpoint(2) is Rejection.STALE


def test_gate_hold_and_the_opening():
    gate = SetpointGate(AGENT)
    gate.open(2)
    assert not gate.offer_open(1) and not gate.offer_open(3)  # not this slot's opening
    assert gate.offer_open(2) and not gate.offer_open(2)  # the first copy starts the agent's wait
    gate.hold()
    assert gate.setpoint_seen
    assert gate.offer_setpoint(2) is Rejection.STALE  # genuinely late: the allocator held for it
    with pytest.raises(ValueError, match="a hold only"):
        gate.hold()
    gate.open(3)
    gate.offer_setpoint(3)
    with pytest.raises(ValueError, match="a hold only"):
        gate.hold()


def _grid(budget=(), setpoint=(), sender=(), violation=()):
    return SimpleNamespace(eva_power_budget_kw=list(budget), eva_setpoint_kw=list(setpoint),
                           eva_setpoint_sender=list(sender), eva_violation=list(violation))


@pytest.mark.parametrize("msg, expected", [
    (_grid(), None),  # the opening
    (_grid([1.0, 0.0], [2.0, 0.0], [AGENT, ""], [True, False]), None),
    (_grid([1.0, 0.0], [2.0, 0.0], [ALLOCATOR, ""], [False, True]), None),
    (_grid([1.0, 0.0], [2.0, 0.0], ["", ""], [True, True]), None),
    (_grid([1.0, 0.0, 0.0], [2.0, 0.0], [AGENT, ""], [True, False]), Rejection.OUT_OF_RANGE),
    (_grid([1.0, 0.0], [2.0, 0.0], [AGENT, ""], [True]), Rejection.OUT_OF_RANGE),
    (_grid([], [2.0, 0.0], [AGENT, ""], [True, False]), Rejection.OUT_OF_RANGE),  # an opening with a record
    (_grid([1.0, 0.0]), Rejection.OUT_OF_RANGE),  # a budget without the record
    (_grid([1.0, float("nan")], [2.0, 0.0], [AGENT, ""], [True, False]), Rejection.NON_FINITE),
    (_grid([1.0, 0.0], [float("inf"), 0.0], [AGENT, ""], [True, False]), Rejection.NON_FINITE),
    (_grid([1.0, 0.0], [2.0, 0.0], ["/intruder", ""], [True, False]), Rejection.UNKNOWN_SENDER),
    (_grid([1.0, 0.0], [60.0, 0.0], [AGENT, ""], [True, False]), Rejection.OUT_OF_RANGE),  # beyond the chargers
    (_grid([-60.0, 0.0], [2.0, 0.0], [AGENT, ""], [True, False]), Rejection.OUT_OF_RANGE),
])
def test_grid_budget_validation(msg, expected):
    assert validate_grid_budget(msg, 2, 0, (AGENT, ALLOCATOR, ""), -50.0, 50.0) is expected


# ---- the timeout nesting ---------------------------------------------------------------------
def test_timeout_nesting_of_the_shipped_defaults_holds():
    import yaml

    from graph_harness import REPO

    values = yaml.safe_load((REPO / "config" / "nodes_default.yaml").read_text())["/**"]["ros__parameters"]
    check_timeout_nesting(values["slot_timeout_s"], values["ev_timeout_s"], values["agent_timeout_s"],
                          values["pos_round_timeout_s"], 4, True)  # 40 > 5 + 4 x 5 and > 10


@pytest.mark.parametrize("slot_s, ev_s, agent_s, round_s, topics, message", [
    (25.0, 5.0, 10.0, 5.0, True, r"slot_timeout_s = 25 s must exceed ev_timeout_s = 5 s \+ pos.max_rounds x "
                                 r"pos_round_timeout_s = 4 x 5 s \(= 25 s\)"),
    (10.0, 5.0, 10.0, 5.0, False, r"slot_timeout_s = 10 s must exceed agent_timeout_s = 10 s"),
    (4.0, 5.0, 1.0, 5.0, False, r"must exceed ev_timeout_s = 5 s \(= 5 s\)"),
])
def test_timeout_nesting_violations_name_the_parameters(slot_s, ev_s, agent_s, round_s, topics, message):
    with pytest.raises(ValueError, match=message):
        check_timeout_nesting(slot_s, ev_s, agent_s, round_s, 4, topics)


def test_timeout_nesting_counts_rounds_only_when_they_run_over_topics():
    check_timeout_nesting(6.0, 5.0, 2.0, 5.0, 4, rounds_over_topics=False)
    with pytest.raises(ValueError, match="pos.max_rounds"):
        check_timeout_nesting(6.0, 5.0, 2.0, 5.0, 4, rounds_over_topics=True)


@pytest.mark.parametrize("node", ["pos_allocator", "dso_grid"])
def test_nodes_refuse_to_start_with_timeouts_that_do_not_nest(tmp_path, node):
    pytest.importorskip("v2g_interfaces.msg", reason="v2g_interfaces not built (scripts/bootstrap)")
    import subprocess
    import sys

    from graph_harness import small_config

    argv = [sys.executable, "-m", f"v2g_ros.nodes.{node}", "--ros-args", "-p", f"config:={small_config(tmp_path)}",
            "-p", "slot_timeout_s:=8.0", "-p", "ev_timeout_s:=1.0", "-p", "pos_round_timeout_s:=1.0",
            "-p", "agent_timeout_s:=9.0"]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=120)
    assert done.returncode == 1
    assert f"{node}: ValueError: slot_timeout_s = 8 s must exceed agent_timeout_s = 9 s" in done.stderr


# ---- a real allocator node, its callbacks called in a chosen order ---------------------------
class Captured:
    """Stands in for a publisher: keeps what the node publishes."""

    def __init__(self):
        self.messages = []

    def publish(self, msg) -> None:
        self.messages.append(msg)


@pytest.fixture(scope="module")
def day(tmp_path_factory):
    from graph_harness import small_config

    from v2g_ros.core.config import load_config
    from v2g_ros.core.days import build_day

    return build_day(load_config(small_config(tmp_path_factory.mktemp("cfg"))), 3)


@pytest.fixture
def allocator(day):
    pytest.importorskip("v2g_interfaces.msg", reason="v2g_interfaces not built (scripts/bootstrap)")
    import rclpy

    from v2g_ros.graph.allocator_node import PosAllocatorNode
    from v2g_ros.graph.entry import lean_node_options

    context = rclpy.Context()
    rclpy.init(context=context)
    node = PosAllocatorNode(day, 0, batched=False, ev_timeout_s=5.0, agent_timeout_s=10.0, consensus_mode="local",
                            context=context, **lean_node_options())
    for name in ("eva_state_pub", "ledger_pub", "setpoint_pub", "ev_setpoints_pub", "diag_pub"):
        setattr(node, name, Captured())
    yield node
    node.destroy_node()
    context.try_shutdown()


@pytest.fixture
def evs(day):
    from v2g_ros.graph.ev_logic import EvBatteries

    return EvBatteries(day, day.ev_index_of_eva(0))


def _report_states(node, evs) -> None:
    from v2g_ros.graph import topics
    from v2g_ros.graph.messages import ev_state_messages

    report = evs.report()
    for msg in ev_state_messages(report, [topics.ev_sender_names(0, int(e))[0] for e in report.ev_id]):
        node.on_ev_state(msg)


def _apply_setpoints(node, evs) -> None:
    """The EVs apply the allocator's last EvSetpointArray and report their states of the next slot."""
    entries = node.ev_setpoints_pub.messages[-1]
    power = dict(zip(entries.ev_id, entries.power_kw))
    evs.apply(np.array([power.get(int(e), 0.0) for e in evs.ev_ids]))
    _report_states(node, evs)


def _opening(k: int):
    from v2g_interfaces.msg import GridState

    from v2g_ros.graph import topics

    return GridState(timeslot=k, sender=topics.DSO_NAME, phase=GridState.PHASE_OPEN, grid_load_history_kw=[0.0] * 24)


def _budget(day, k: int, budget: SlotBudget):
    """The DSO's budget GridState(k) with EVA 0's entries from `budget`, the other EVAs at 0 kW."""
    msg = _opening(k)
    others = day.n_eva - 1
    msg.eva_power_budget_kw = [budget.budget_kw] + [0.0] * others
    msg.eva_setpoint_kw = [budget.setpoint_kw] + [0.0] * others
    msg.eva_setpoint_sender = [budget.sender] + [""] * others
    msg.eva_violation = [budget.violation] + [True] * others
    return msg


def _agent_setpoint(k: int, power_kw: float):
    from v2g_interfaces.msg import EvaSetpoint

    return EvaSetpoint(timeslot=k, sender=AGENT, eva_id=0, action=0.5, power_kw=power_kw)


def _play_slot(node, day, evs, k: int, budget: SlotBudget, budget_first: bool) -> None:
    """Slot k from the DSO's opening to the EVs' states of k + 1, the budget before or after the
    agent's setpoint."""
    node.on_grid(_opening(k))
    deliveries = [lambda: node.on_agent_setpoint(_agent_setpoint(k, budget.setpoint_kw)),
                  lambda: node.on_grid(_budget(day, k, budget))]
    for deliver in deliveries[::-1] if budget_first else deliveries:
        deliver()
    assert node.ev_setpoints_pub.messages[-1].timeslot == k  # the budget started the allocation
    _apply_setpoints(node, evs)


@pytest.mark.parametrize("budget_first", [False, True], ids=["setpoint-first", "budget-first"])
def test_allocator_reports_what_the_dso_projected_whatever_the_order(day, allocator, evs, budget_first):
    _report_states(allocator, evs)  # slot 0's states: the ledger goes out, the slot can open
    # Slot 0 with the budget in the chosen order, slot 1 the other way round: the EVA state of
    # each slot carries its own setpoint, and slot 1's setpoint is no duplicate of slot 0's.
    _play_slot(allocator, day, evs, 0, CUT, budget_first)
    _play_slot(allocator, day, evs, 1, SlotBudget(2.0, 2.0, AGENT, False), not budget_first)
    states = allocator.eva_state_pub.messages
    assert [s.timeslot for s in states] == [0, 1]
    assert (states[0].setpoint_kw, states[0].violation) == (AGENT_KW, True)
    assert (states[1].setpoint_kw, states[1].violation) == (2.0, False)
    assert states[0].tracking_error_kw == pytest.approx(states[0].power_kw - AGENT_KW)
    np.testing.assert_array_equal(allocator.setpoint_log[:2], [AGENT_KW, 2.0])
    np.testing.assert_array_equal(allocator.budget_log[:2], [BUDGET_KW, 2.0])
    np.testing.assert_array_equal(allocator.violation_log[:2], [True, False])
    assert allocator.diagnostics.rejected_total == 0
    assert not allocator.setpoint_pub.messages  # no hold: the agent was never silent


def test_budget_before_the_slot_0_collection_closes_waits_for_it(day, allocator, evs):
    # The DSO gave up on EVA 0's slot-0 ledger (its startup timeout) and opened and budgeted slot 0.
    allocator.on_grid(_opening(0))
    allocator.on_grid(_budget(day, 0, SlotBudget(0.0, AGENT_KW, AGENT, True)))
    assert not allocator.ev_setpoints_pub.messages and not allocator.ledger_pub.messages
    assert allocator.agent_timer.is_canceled()  # nothing to hold for: the budget is in
    _report_states(allocator, evs)  # the collection closes: ledger(0), then the allocation on it
    assert [m.timeslot for m in allocator.ledger_pub.messages] == [0]
    assert [m.timeslot for m in allocator.ev_setpoints_pub.messages] == [0]
    assert allocator.setpoint_log[0] == AGENT_KW and allocator.violation_log[0]
    assert allocator.timeslot == 1 and allocator.diagnostics.rejected_total == 0


def test_opening_and_budget_of_k_while_collecting_k_wait_for_the_collection(day, allocator, evs):
    _report_states(allocator, evs)
    allocator.on_grid(_opening(0))
    allocator.on_agent_setpoint(_agent_setpoint(0, AGENT_KW))
    allocator.on_grid(_budget(day, 0, CUT))
    # The EVs apply slot 0's setpoints but have not reported slot 1 yet, and the DSO (its collect
    # phase timed out) has already opened and budgeted slot 1.
    entries = allocator.ev_setpoints_pub.messages[-1]
    power = dict(zip(entries.ev_id, entries.power_kw))
    evs.apply(np.array([power.get(int(e), 0.0) for e in evs.ev_ids]))
    allocator.on_grid(_opening(1))
    assert allocator.agent_timer.is_canceled()  # the hold waits for the collection as well
    slot_1 = SlotBudget(1.0, 1.0, AGENT, False)
    allocator.on_grid(_budget(day, 1, slot_1))
    # Slot 1 is not allocated on slot 0's ledger; EvaState(0) and ledger(1) are not lost.
    assert [m.timeslot for m in allocator.ev_setpoints_pub.messages] == [0]
    assert allocator.pending_close.setpoint_kw == AGENT_KW  # slot 0's record, not overwritten
    _report_states(allocator, evs)
    assert [m.timeslot for m in allocator.eva_state_pub.messages] == [0]
    state_0 = allocator.eva_state_pub.messages[0]
    assert (state_0.setpoint_kw, state_0.violation) == (AGENT_KW, True)
    assert [m.timeslot for m in allocator.ledger_pub.messages] == [0, 1]
    assert [m.timeslot for m in allocator.ev_setpoints_pub.messages] == [0, 1]
    assert np.isfinite(allocator.energy_log[:, 1]).all()  # finish_collection(1) ran
    np.testing.assert_array_equal(allocator.setpoint_log[:2], [AGENT_KW, 1.0])


def test_an_allocator_slots_behind_works_through_the_dsos_later_slots(day, allocator, evs):
    # Cut off during slot 0 (a link down): the DSO closed slots 1 and 2 without this EVA (budgets
    # of 0 kW) and opened slot 3. When the link is back those GridStates arrive before this
    # allocator has its slot-0 budget; they wait for their slots instead of being lost.
    _report_states(allocator, evs)
    allocator.on_grid(_opening(0))
    later = [(1, SlotBudget(0.0, 0.0, "", True)), (2, SlotBudget(0.0, 0.0, "", True))]
    for k, budget in later:
        allocator.on_grid(_opening(k))
        allocator.on_grid(_budget(day, k, budget))
    allocator.on_grid(_opening(3))
    assert allocator.diagnostics.rejected_total == 0 and not allocator.ev_setpoints_pub.messages
    allocator.on_grid(_budget(day, 0, CUT))  # slot 0's budget, resent
    for _ in range(3):  # the EVs apply slot k's setpoints; their states close k + 1's collection
        _apply_setpoints(allocator, evs)
    assert [m.timeslot for m in allocator.ev_setpoints_pub.messages] == [0, 1, 2]
    np.testing.assert_array_equal(allocator.budget_log[:3], [BUDGET_KW, 0.0, 0.0])
    assert allocator.timeslot == 3 and allocator.gate.opened  # slot 3 opened: the agent's wait runs
    assert not allocator.agent_timer.is_canceled() and allocator.diagnostics.rejected_total == 0


def test_an_opening_during_the_collection_starts_the_agents_wait_when_it_closes(day, allocator, evs):
    allocator.on_grid(_opening(0))
    assert allocator.agent_timer.is_canceled()
    _report_states(allocator, evs)
    assert not allocator.agent_timer.is_canceled()
    assert allocator.agent_timer.timer_period_ns == int(allocator.startup_timeout_s * 1e9)  # slot 0


@pytest.mark.parametrize("projected", [AGENT, ALLOCATOR], ids=["dso-took-the-agent", "dso-took-the-hold"])
def test_hold_and_a_late_agent_setpoint_report_what_the_dso_projected(day, allocator, evs, projected):
    _report_states(allocator, evs)
    allocator.on_grid(_opening(0))
    allocator.on_agent_timeout()  # the agent's wait ran out: a hold goes out
    hold = allocator.setpoint_pub.messages[-1]
    assert hold.sender == ALLOCATOR and hold.timeslot == 0 and allocator.gate.held
    allocator.on_agent_setpoint(_agent_setpoint(0, AGENT_KW))  # the agent after all, too late here
    assert allocator.diagnostics.counters[Rejection.STALE.value] == 1
    # The DSO took whichever reached it first; the budget message says which, and that is reported.
    setpoint_kw = AGENT_KW if projected == AGENT else hold.power_kw
    allocator.on_grid(_budget(day, 0, SlotBudget(hold.power_kw, setpoint_kw, projected, projected == AGENT)))
    _apply_setpoints(allocator, evs)
    state = allocator.eva_state_pub.messages[0]
    assert (state.setpoint_kw, state.violation) == (setpoint_kw, projected == AGENT)
    assert allocator.held_log[0] == (projected == ALLOCATOR)
    assert allocator.diagnostics.counters["agent_silent_slots"] == 1


def test_allocator_rejects_bad_grid_states_counted_and_unchanged(day, allocator, evs):
    from v2g_interfaces.msg import GridState

    _report_states(allocator, evs)
    allocator.on_grid(GridState(timeslot=0, sender="/intruder", phase=GridState.PHASE_OPEN,
                                eva_power_budget_kw=[1.0, 0.0, 0.0, 0.0]))
    allocator.on_grid(GridState(timeslot=0, sender="/intruder", phase=GridState.PHASE_DAY_END))
    assert allocator.diagnostics.counters[Rejection.UNKNOWN_SENDER.value] == 2
    short = _budget(day, 0, CUT)
    short.eva_violation = [True]
    non_finite = _budget(day, 0, CUT)
    non_finite.eva_setpoint_kw = [float("nan")] + [0.0] * (day.n_eva - 1)
    forged = _budget(day, 0, SlotBudget(BUDGET_KW, AGENT_KW, "/eva_1/eva_agent", True))
    for msg in (short, non_finite, forged):
        allocator.on_grid(msg)
    counters = allocator.diagnostics.counters
    assert (counters[Rejection.OUT_OF_RANGE.value], counters[Rejection.NON_FINITE.value],
            counters[Rejection.UNKNOWN_SENDER.value]) == (1, 1, 3)
    assert allocator.gate.budget is None and not allocator.finished and not allocator.ev_setpoints_pub.messages


def test_a_repeated_ev_id_in_a_setpoint_array_counts_its_first_entry_in_both_paths(day):
    pytest.importorskip("v2g_interfaces.msg", reason="v2g_interfaces not built (scripts/bootstrap)")
    import rclpy
    from rclpy.serialization import serialize_message
    from v2g_interfaces.msg import EvSetpointArray

    from v2g_ros.graph.ev_nodes import EvFleetNode, SharedSlotData
    from v2g_ros.graph.lockstep import Diagnostics
    from v2g_ros.graph.entry import lean_node_options

    context = rclpy.Context()
    rclpy.init(context=context)
    diagnostics = Diagnostics(["setpoints_applied"])
    fleet = EvFleetNode(day, 0, diagnostics, context=context, **lean_node_options())
    try:
        applied = []
        fleet.battery.apply = applied.append  # the power vector the fleet would apply, by battery row
        first, second = (int(e) for e in fleet.battery.ev_ids[:2])
        msg = EvSetpointArray(timeslot=0, sender=ALLOCATOR, eva_id=0, ev_id=[first, second, first],
                              power_kw=[1.0, 2.0, 3.0])
        fleet.on_setpoints(msg)
        expected = np.zeros(fleet.battery.n_ev)
        expected[:2] = [1.0, 2.0]
        np.testing.assert_array_equal(applied[0], expected)
        assert diagnostics.counters["setpoints_applied"] == 2
        # The per-EV path (each EV node takes its entry from the process's shared decode) agrees.
        assert SharedSlotData(day, 0).decode_setpoints(serialize_message(msg)).power_by_ev == {first: 1.0, second: 2.0}
    finally:
        fleet.destroy_node()
        context.try_shutdown()

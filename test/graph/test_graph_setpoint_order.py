"""The agent's setpoint and the DSO's budget reach an allocator in either order (two writers, which
DDS does not order): the EVA state reports the agent's unprojected setpoint and the violation
judged on it either way, and the next slot's setpoint is not taken for a duplicate.

First the decision logic (lockstep.SetpointGate) as a pure state machine, then a real
PosAllocatorNode whose callbacks are fed the messages in each order, in-process and unspun: the
order is the test's, not discovery's or the scheduler's.
"""

from __future__ import annotations

import numpy as np
import pytest

from v2g_ros.graph.lockstep import SetpointGate
from v2g_ros.graph.validation import Rejection

AGENT_KW, BUDGET_KW = 5.0, 3.0  # the projection cut the agent's 5 kW to 3 kW: a violation


@pytest.mark.parametrize("budget_first", [False, True], ids=["setpoint-first", "budget-first"])
def test_gate_pairs_setpoint_and_budget_in_either_order(budget_first):
    gate = SetpointGate()
    gate.open(4)
    offers = [lambda: gate.offer_setpoint(4, AGENT_KW), lambda: gate.offer_budget(4, BUDGET_KW)]
    first, second = offers[::-1] if budget_first else offers
    assert first() is None and not gate.ready  # half a pair: the allocation waits
    assert second() is None and gate.ready
    assert gate.take() == (AGENT_KW, BUDGET_KW, True)
    assert not gate.ready  # taken once


def test_gate_reports_no_violation_when_the_projection_kept_the_setpoint():
    gate = SetpointGate()
    gate.open(0)
    gate.offer_budget(0, 2.0 + 5e-7)
    gate.offer_setpoint(0, 2.0)
    assert gate.take() == (2.0, 2.0 + 5e-7, False)  # within the projection's 1e-6 kW tolerance


def test_gate_rejects_other_slots_and_second_copies_without_a_change():
    gate = SetpointGate()
    gate.open(4)
    assert gate.offer_setpoint(3, 1.0) is Rejection.STALE
    assert gate.offer_setpoint(5, 1.0) is Rejection.FUTURE
    assert gate.offer_budget(5, 1.0) is Rejection.FUTURE
    assert gate.offer_setpoint(4, AGENT_KW) is None
    assert gate.offer_setpoint(4, 9.0) is Rejection.DUPLICATE
    assert gate.offer_budget(4, BUDGET_KW) is None
    assert gate.offer_budget(4, 7.0) is Rejection.DUPLICATE
    assert gate.take() == (AGENT_KW, BUDGET_KW, True)
    gate.open(5)  # the next slot starts empty
    assert (gate.setpoint_kw, gate.budget_kw, gate.held) == (None, None, False)
    with pytest.raises(ValueError, match="timeslots only increase"):
        gate.open(5)


def test_gate_hold_and_a_setpoint_given_up_on():
    gate = SetpointGate()
    gate.open(2)
    assert gate.offer_setpoint(2, 1.5, held=True) is None and gate.held
    assert gate.offer_setpoint(2, AGENT_KW) is Rejection.DUPLICATE  # the late agent does not replace the hold
    gate.offer_budget(2, 1.5)
    assert gate.take() == (1.5, 1.5, False)
    gate.open(3)
    with pytest.raises(ValueError, match="budget is in"):
        gate.give_up_setpoint()
    gate.offer_budget(3, BUDGET_KW)
    gate.give_up_setpoint()  # the agent died after the DSO had its setpoint
    assert gate.unseen and gate.take() == (BUDGET_KW, BUDGET_KW, False)
    assert gate.offer_setpoint(3, AGENT_KW) is Rejection.STALE  # too late: the slot is allocated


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

    from v2g_ros.graph import physics

    return physics.build_day(small_config(tmp_path_factory.mktemp("cfg")), 3)


@pytest.fixture
def allocator(day):
    pytest.importorskip("v2g_interfaces.msg", reason="v2g_interfaces not built (scripts/bootstrap)")
    import rclpy

    from v2g_ros.graph.allocator_node import PosAllocatorNode
    from v2g_ros.nodes._common import lean_node_options

    context = rclpy.Context()
    rclpy.init(context=context)
    node = PosAllocatorNode(day, 0, batched=False, ev_timeout_s=5.0, agent_timeout_s=10.0, consensus_mode="local",
                            context=context, **lean_node_options())
    for name in ("eva_state_pub", "ledger_pub", "setpoint_pub", "ev_setpoints_pub", "diag_pub"):
        setattr(node, name, Captured())
    yield node
    node.destroy_node()
    context.try_shutdown()


def _report_states(node, evs) -> None:
    from v2g_ros.graph import topics
    from v2g_ros.graph.messages import ev_state_messages

    report = evs.report()
    for msg in ev_state_messages(report, [topics.ev_sender_names(0, int(e))[0] for e in report.ev_id]):
        node.on_ev_state(msg)


def _play_slot(node, evs, k: int, setpoint_kw: float, budget_kw: float, budget_first: bool) -> None:
    """Slot k from the DSO's opening to the EVs' states of k + 1, the budget before or after the setpoint."""
    from v2g_interfaces.msg import EvaSetpoint, GridState

    from v2g_ros.graph import topics

    def grid(budget: list[float]) -> GridState:
        return GridState(timeslot=k, sender=topics.DSO_NAME, phase=GridState.PHASE_OPEN,
                         grid_load_history_kw=[0.0] * 24, eva_power_budget_kw=budget)

    setpoint = EvaSetpoint(timeslot=k, sender=topics.agent_name(0), eva_id=0, action=0.5, power_kw=setpoint_kw)
    budget = grid([budget_kw, 0.0, 0.0, 0.0])
    node.on_grid(grid([]))
    for deliver in ([lambda: node.on_grid(budget), lambda: node.on_agent_setpoint(setpoint)] if budget_first else
                    [lambda: node.on_agent_setpoint(setpoint), lambda: node.on_grid(budget)]):
        deliver()
    entries = node.ev_setpoints_pub.messages[-1]
    assert entries.timeslot == k  # the allocation went out once both were in
    power = dict(zip(entries.ev_id, entries.power_kw))
    evs.apply(np.array([power.get(int(e), 0.0) for e in evs.ev_ids]))
    _report_states(node, evs)


@pytest.mark.parametrize("budget_first", [False, True], ids=["setpoint-first", "budget-first"])
def test_allocator_reports_the_agents_setpoint_whatever_the_order(day, allocator, budget_first):
    from v2g_ros.graph.ev_logic import EvBatteries

    evs = EvBatteries(day, day.ev_index_of_eva(0))
    _report_states(allocator, evs)  # slot 0's states: the ledger goes out, the slot can open
    # Slot 0 with the budget in the chosen order, slot 1 the other way round: the EVA state of
    # each slot carries its own agent setpoint, and slot 1's setpoint is no duplicate of slot 0's.
    _play_slot(allocator, evs, 0, AGENT_KW, BUDGET_KW, budget_first)
    _play_slot(allocator, evs, 1, 2.0, 2.0, not budget_first)
    states = allocator.eva_state_pub.messages
    assert [s.timeslot for s in states] == [0, 1]
    assert (states[0].setpoint_kw, states[0].violation) == (AGENT_KW, True)
    assert (states[1].setpoint_kw, states[1].violation) == (2.0, False)
    assert states[0].tracking_error_kw == pytest.approx(states[0].power_kw - AGENT_KW)
    np.testing.assert_array_equal(allocator.setpoint_log[:2], [AGENT_KW, 2.0])
    np.testing.assert_array_equal(allocator.budget_log[:2], [BUDGET_KW, 2.0])
    assert allocator.diagnostics.rejected_total == 0
    assert not allocator.setpoint_pub.messages  # no hold: the agent was never silent


def test_allocator_rejects_a_grid_state_from_another_sender(day, allocator):
    from v2g_interfaces.msg import GridState

    from v2g_ros.graph.ev_logic import EvBatteries

    _report_states(allocator, EvBatteries(day, day.ev_index_of_eva(0)))
    allocator.on_grid(GridState(timeslot=0, sender="/intruder", phase=GridState.PHASE_OPEN,
                                eva_power_budget_kw=[1.0, 0.0, 0.0, 0.0]))
    allocator.on_grid(GridState(timeslot=0, sender="/intruder", phase=GridState.PHASE_DAY_END))
    assert allocator.diagnostics.counters[Rejection.UNKNOWN_SENDER.value] == 2
    assert allocator.gate.budget_kw is None and not allocator.finished

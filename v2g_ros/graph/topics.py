"""Topic names and QoS profiles of the graph, one place for every node and docs/graph.md.

QoS choices (all topics RELIABLE: a lost lockstep message would stall a slot until its timeout):
- TRANSIENT_LOCAL, keep-last LOCKSTEP_DEPTH writers and keep-all readers on every lockstep topic (grid
  state, EVA state and setpoint, ledger, EV state and setpoint, PoS context, batched arrays): a late
  joiner (a restarted agent, an EV host whose subscription matched after the first publication)
  gets the recent messages at once instead of waiting a slot, and a reader slower than the writer
  (a recorder, docs/bags.md) does not lose a message that the next one follows closely (GridState
  OPEN, then OPEN with the budget): a reliable keep-last-1 writer would replace it before it was
  delivered. Stale copies are recognised by their timeslot, so replaying old ones is always safe.
  LOCKSTEP_DEPTH keeps a whole day on every lockstep topic (the busiest, the DSO's GridState, has
  2 K + 1 messages: two per slot and the day end), so that a late joiner such as a recorder, which
  subscribes to each topic only once it has discovered it (docs/bags.md), still gets the day from
  slot 0: with 10 a recorder that found its topics after slot 10 of a fast day lost slots 0-9
  (test/bag/test_bag_graph.py). Its cost is memory only (a 128-EV ledger is ~15 kB).
- On the PoS round topics (round, proposal, vote, commit) and diagnostics the readers are
  VOLATILE, keep-last ROUND_DEPTH: each message only means something inside its round; a round
  that misses messages ends by its own timeout and the allocator retries or falls back. A writer
  sends at most two messages per round (the allocator's call and relayed block), so 8 covers a
  slot's 4 rounds. Their writers (ROUND_WRITER_QOS) are TRANSIENT_LOCAL, keep-last
  ROUND_WRITER_DEPTH, a whole day of any one writer's messages (the allocator's round topic, the
  busiest, has at most 2 x pos.max_rounds x K = 160 on the default day): the graph's volatile
  readers get nothing old, while a recorder (transient-local reader) that matched a writer late,
  or lags it by many messages on a loaded machine, still gets every message (docs/bags.md). The
  allocator's vote and proposal readers collect one message from each of up to an EVA's EVs in a
  burst: keep-last COLLECT_DEPTH there, above any EVA size, or a burst would push votes out.
- The round topology is one-to-many or many-to-one only (docs/graph.md, "PoS rounds over topics"):
  N EV writers to one allocator reader, one allocator writer to N EV readers. A topic that every
  EV node both wrote and read would match N x N endpoints (~1.7 MB and heartbeat traffic per
  EV node at 128 EVs per process).
"""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

def _reliable_keep_last(durability: DurabilityPolicy, depth: int) -> QoSProfile:
    return QoSProfile(reliability=ReliabilityPolicy.RELIABLE, durability=durability, history=HistoryPolicy.KEEP_LAST,
                      depth=depth)


# A day of 2 K + 1 GridStates for K up to 31 slots (the default scenario has K = 20; a longer day
# keeps its last 64 messages per topic, and a late joiner then misses its first slots).
LOCKSTEP_DEPTH = 64
LOCKSTEP_QOS = _reliable_keep_last(DurabilityPolicy.TRANSIENT_LOCAL, LOCKSTEP_DEPTH)
# Readers keep every sample until it is taken (KEEP_ALL): a burst (a stray message, a flood of
# forged ones, docs/security.md) delays the one the lockstep waits for but cannot push it out; a
# full reader refuses samples and the reliable writer resends them. Every sample is checked on its
# signature and timeslot anyway.
LOCKSTEP_READER_QOS = QoSProfile(
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
    history=HistoryPolicy.KEEP_ALL,
)
ROUND_DEPTH = 8
ROUND_QOS = _reliable_keep_last(DurabilityPolicy.VOLATILE, ROUND_DEPTH)
ROUND_WRITER_DEPTH = 256
ROUND_WRITER_QOS = _reliable_keep_last(DurabilityPolicy.TRANSIENT_LOCAL, ROUND_WRITER_DEPTH)
COLLECT_DEPTH = 4096
COLLECT_QOS = _reliable_keep_last(DurabilityPolicy.VOLATILE, COLLECT_DEPTH)

# Training over topics (v2g_ros.training.trainer_node, the eva_agents with trainer:=true; docs/bags.md).
TRAINER_TRANSITIONS = "/trainer/transitions"
TRAINER_POLICY = "/trainer/policy"
TRAINER_METRICS = "/trainer/metrics"

DSO_NAME = "/dso_grid"  # the only sender of the grid state
GRID_STATE = "/grid/state"
DSO_INDICES = "/grid/indices"
DIAGNOSTICS = "/diagnostics"


def agent_name(eva_id: int) -> str:
    """Fully qualified name of EVA eva_id's agent: the only sender its setpoints are taken from
    (besides its allocator's hold)."""
    return f"{eva_namespace(eva_id)}/eva_agent"


def allocator_name(eva_id: int) -> str:
    return f"{eva_namespace(eva_id)}/pos_allocator"


EV_FLEET_NODE = "ev_fleet"


def ev_fleet_name(eva_id: int) -> str:
    """Fully qualified name of EVA eva_id's batched EV node (the only sender of its EvStateArray)."""
    return f"{eva_namespace(eva_id)}/{EV_FLEET_NODE}"


def ev_sender_names(eva_id: int, ev_id: int) -> tuple[str, str]:
    """Who may report EV ev_id's state: its per-EV node or its EVA's batched fleet node."""
    return f"{eva_namespace(eva_id)}/{ev_node_name(ev_id)}", ev_fleet_name(eva_id)


def eva_namespace(eva_id: int) -> str:
    return f"/eva_{eva_id}"


def ev_node_name(ev_id: int) -> str:
    return f"ev_{ev_id:04d}"


def eva_setpoint(eva_id: int) -> str:
    return f"{eva_namespace(eva_id)}/setpoint"


def eva_state(eva_id: int) -> str:
    return f"{eva_namespace(eva_id)}/state"


def ev_state(eva_id: int, ev_id: int) -> str:
    return f"{eva_namespace(eva_id)}/{ev_node_name(ev_id)}/state"


def ev_states_batched(eva_id: int) -> str:
    return f"{eva_namespace(eva_id)}/ev_states"


def ev_setpoints(eva_id: int) -> str:
    """EvSetpointArray from the allocator to all the EVA's EVs (per-EV nodes and the batched fleet):
    one message per slot, each EV takes its own entry."""
    return f"{eva_namespace(eva_id)}/ev_setpoints"


def pos_round(eva_id: int) -> str:
    """PosProposal from the allocator to every EV node: the round's call (empty ev_ids), then the
    block: the proposer's proposal, relayed unchanged (its sender and digest are the proposer's)."""
    return f"{eva_namespace(eva_id)}/pos/round"


def pos_proposal(eva_id: int) -> str:
    """PosProposal from the round's proposer EV to the allocator."""
    return f"{eva_namespace(eva_id)}/pos/proposal"


def pos_vote(eva_id: int) -> str:
    return f"{eva_namespace(eva_id)}/pos/vote"


def pos_commit(eva_id: int) -> str:
    return f"{eva_namespace(eva_id)}/pos/commit"


def eva_ledger(eva_id: int) -> str:
    """EvStateArray: every EV state of the EVA for the slot (the PoS SlotContext's public data);
    at timeslot K it is the day report with the SOH after the day."""
    return f"{eva_namespace(eva_id)}/ledger"


def pos_context(eva_id: int) -> str:
    """EvStateArray: the slot's ledger as the PoS rounds' public data, broadcast once per slot to
    every EV node of the EVA (each finds its own role in it: proposer, committee member, neither)."""
    return f"{eva_namespace(eva_id)}/pos/context"


def graph_topic_plan(ev_ids_by_eva: dict[int, list[int]], batched: bool, rounds: bool = True
                     ) -> list[tuple[str, str, QoSProfile]]:
    """Every topic the graph's nodes publish on: (name, 'v2g_interfaces/msg/Type', the writers' QoS).
    ev_ids_by_eva: each EVA's EV ids (the day's fleet); rounds: per-EV PoS rounds over topics
    (consensus topics, not batched). A recorder subscribes to these before the graph starts."""
    lock, round_qos = LOCKSTEP_QOS, ROUND_WRITER_QOS
    plan = [(GRID_STATE, "GridState", lock), (DSO_INDICES, "DsoIndices", lock), (DIAGNOSTICS, "NodeDiagnostics", round_qos)]
    for g, ev_ids in sorted(ev_ids_by_eva.items()):
        plan += [(eva_setpoint(g), "EvaSetpoint", lock), (eva_state(g), "EvaState", lock),
                 (eva_ledger(g), "EvStateArray", lock), (ev_setpoints(g), "EvSetpointArray", lock)]
        if batched:
            plan.append((ev_states_batched(g), "EvStateArray", lock))
            continue
        plan += [(ev_state(g, e), "EvState", lock) for e in ev_ids]
        if rounds:
            plan += [(pos_context(g), "EvStateArray", lock), (pos_round(g), "PosProposal", round_qos),
                     (pos_proposal(g), "PosProposal", round_qos), (pos_vote(g), "PosVote", round_qos),
                     (pos_commit(g), "PosCommit", round_qos)]
    return [(name, f"v2g_interfaces/msg/{type_name}", qos) for name, type_name, qos in plan]

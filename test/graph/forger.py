"""A forger on a running graph's domain (the forgery tests): a node that watches the DSO's slot
openings and, for the current slot, publishes messages in the names of the graph's nodes, signed
with an attacker's key set (or not at all), and replays genuine messages it recorded.

    python test/graph/forger.py --attacker-keys DIR --run-keys DIR --day-file F --rate MSG_PER_S --kinds K,...

Kinds (each forged for the slot the DSO opened last, round-robin at --rate):
  budget      GridState OPEN from /dso_grid with EVA 0's budget at its charger total
  day_end     GridState DAY_END from /dso_grid
  setpoints   EvSetpointArray from /eva_0/pos_allocator: every EV of EVA 0 at its charger limit
  eva_setpoint EvaSetpoint from /eva_0/eva_agent at EVA 0's charger total
  proposal    PosProposal from EV 0 (as proposer) on the proposal topic and as a block on the round topic
  votes       PosVote of every EV of EVA 0, in its name, approving the forged proposal
  replay      the genuine budget and setpoint array of an earlier slot, as recorded (stale), and a
              copy relabelled as the current slot (its signature no longer matches)
  flood       GridState budgets from /dso_grid with random signature bytes (nothing to cache)
After --duration-s or at SIGINT it prints `sent <count> <seconds>` (and then exits at SIGINT).
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import time


def main() -> int:
    import numpy as np
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.serialization import deserialize_message
    import v2g_interfaces.msg as msgs

    from v2g_ros.core.days import load_day
    from v2g_ros.core.keys import KeySet
    from v2g_ros.graph import topics
    from v2g_ros.graph.entry import lean_node_options
    from v2g_ros.graph.signing import Trust

    parser = argparse.ArgumentParser()
    parser.add_argument("--attacker-keys", required=True)
    parser.add_argument("--run-keys", required=True, help="the run's key set: only its public keys are read")
    parser.add_argument("--day-file", required=True)
    parser.add_argument("--rate", type=float, required=True)
    parser.add_argument("--kinds", required=True)
    parser.add_argument("--duration-s", type=float, default=0.0, help="stop sending after this long (0: at SIGINT)")
    options = parser.parse_args()
    kinds = options.kinds.split(",")
    day = load_day(options.day_file)
    fleet = day.scenario.fleet
    index = day.ev_index_of_eva(0)
    ev_ids = [int(e) for e in fleet.ev_id[index]]
    charge_kw = [float(p) for p in fleet.p_charge_max_kw[index]]
    eva_total_kw = float(sum(charge_kw))
    ev_names = [topics.ev_sender_names(0, e)[0] for e in ev_ids]
    attacker = Trust(KeySet.load(options.attacker_keys),
                     [topics.DSO_NAME, topics.allocator_name(0), topics.agent_name(0), *ev_names])

    public = Trust(KeySet.load(options.run_keys))  # tells the DSO's genuine messages from forged ones
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=int(os.environ["ROS_DOMAIN_ID"]))
    node = rclpy.create_node("forger", context=context, **lean_node_options())
    executor = EventsExecutor(context=context)
    executor.add_node(node)
    lock, rounds = topics.LOCKSTEP_QOS, topics.ROUND_QOS
    publishers = {
        "grid": node.create_publisher(msgs.GridState, topics.GRID_STATE, lock),
        "setpoints": node.create_publisher(msgs.EvSetpointArray, topics.ev_setpoints(0), lock),
        "eva_setpoint": node.create_publisher(msgs.EvaSetpoint, topics.eva_setpoint(0), lock),
        "proposal": node.create_publisher(msgs.PosProposal, topics.pos_proposal(0), rounds),
        "round": node.create_publisher(msgs.PosProposal, topics.pos_round(0), rounds),
        "vote": node.create_publisher(msgs.PosVote, topics.pos_vote(0), rounds),
    }
    state = {"slot": 0, "stop": False}
    recorded: dict[str, dict[int, bytes]] = {"budget": {}, "setpoints": {}}

    def on_grid(raw: bytes) -> None:
        msg = deserialize_message(raw, msgs.GridState)
        if public.check(msg, topics.DSO_NAME) is not None:
            return
        if msg.phase == msgs.GridState.PHASE_OPEN and len(msg.eva_power_budget_kw) == 0:
            state["slot"] = max(state["slot"], msg.timeslot)
        elif msg.phase == msgs.GridState.PHASE_OPEN:
            recorded["budget"].setdefault(msg.timeslot, raw)

    def on_setpoints(raw: bytes) -> None:
        msg = deserialize_message(raw, msgs.EvSetpointArray)
        if public.check(msg, topics.allocator_name(0)) is None:
            recorded["setpoints"].setdefault(msg.timeslot, raw)

    node.create_subscription(msgs.GridState, topics.GRID_STATE, on_grid, topics.LOCKSTEP_READER_QOS, raw=True)
    node.create_subscription(msgs.EvSetpointArray, topics.ev_setpoints(0), on_setpoints, topics.LOCKSTEP_READER_QOS,
                             raw=True)

    def budget(k: int) -> msgs.GridState:
        n_eva = day.n_eva
        return msgs.GridState(timeslot=k, stamp_ns=time.time_ns(), sender=topics.DSO_NAME, phase=msgs.GridState.PHASE_OPEN,
                              grid_load_history_kw=[0.0] * 24, eva_power_budget_kw=[eva_total_kw] + [0.0] * (n_eva - 1),
                              eva_setpoint_sender=[topics.agent_name(0)] + [""] * (n_eva - 1),
                              eva_setpoint_kw=[eva_total_kw] + [0.0] * (n_eva - 1), eva_violation=[False] * n_eva)

    def forged(kind: str, k: int, round_index: int) -> list[tuple[str, object]]:
        if kind == "budget":
            msg = budget(k)
            attacker.sign(msg)
            return [("grid", msg)]
        if kind == "flood":
            msg = budget(k)
            msg.signature = os.urandom(64)
            return [("grid", msg)]
        if kind == "day_end":
            msg = msgs.GridState(timeslot=k, stamp_ns=time.time_ns(), sender=topics.DSO_NAME,
                                 phase=msgs.GridState.PHASE_DAY_END, grid_load_history_kw=[0.0] * 24)
            attacker.sign(msg)
            return [("grid", msg)]
        if kind == "setpoints":
            msg = msgs.EvSetpointArray(timeslot=k, stamp_ns=time.time_ns(), sender=topics.allocator_name(0), eva_id=0,
                                       ev_id=ev_ids, power_kw=charge_kw)
            attacker.sign(msg)
            return [("setpoints", msg)]
        if kind == "eva_setpoint":
            msg = msgs.EvaSetpoint(timeslot=k, stamp_ns=time.time_ns(), sender=topics.agent_name(0), eva_id=0,
                                   power_kw=eva_total_kw, action=1.0)
            attacker.sign(msg)
            return [("eva_setpoint", msg)]
        if kind == "proposal":
            from v2g_ros.core.pos.consensus import make_proposal

            proposal = make_proposal(0, k, round_index, ev_ids[0], eva_total_kw, np.asarray(ev_ids), np.asarray(charge_kw))
            msg = msgs.PosProposal(timeslot=k, stamp_ns=time.time_ns(), sender=ev_names[0], eva_id=0,
                                   consensus_round=round_index, proposer_ev_id=ev_ids[0], setpoint_kw=eva_total_kw,
                                   ev_ids=ev_ids, power_kw=charge_kw, digest=int(proposal.digest))
            attacker.sign(msg)
            return [("proposal", msg), ("round", msg)]
        if kind == "votes":
            from v2g_ros.core.pos.consensus import make_proposal

            digest = int(make_proposal(0, k, round_index, ev_ids[0], eva_total_kw, np.asarray(ev_ids),
                                       np.asarray(charge_kw)).digest)
            out = []
            for name, ev_id in zip(ev_names, ev_ids):
                msg = msgs.PosVote(timeslot=k, stamp_ns=time.time_ns(), sender=name, eva_id=0,
                                   consensus_round=round_index, voter_ev_id=ev_id, proposal_digest=digest, approve=True)
                attacker.sign(msg, mac_peer=topics.allocator_name(0))
                out.append(("vote", msg))
            return out
        if kind == "replay":
            out = []
            for name, topic, msg_type in (("budget", "grid", msgs.GridState), ("setpoints", "setpoints",
                                                                               msgs.EvSetpointArray)):
                earlier = [slot for slot in recorded[name] if slot < k]
                if earlier:
                    raw = recorded[name][max(earlier)]
                    out.append((topic, raw))  # the genuine message, bytes as recorded: stale
                    relabelled = deserialize_message(raw, msg_type)
                    relabelled.timeslot = k  # the same signature on the current slot: does not verify
                    out.append((topic, relabelled))
            return out
        raise ValueError(f"unknown kind {kind!r}")

    signal.signal(signal.SIGINT, lambda *_: state.update(stop=True))
    signal.signal(signal.SIGTERM, lambda *_: state.update(stop=True))
    print("ready", flush=True)
    sent, started, step = 0, time.monotonic(), 0
    period_s = 1.0 / options.rate
    next_at = started
    while not state["stop"]:
        executor.spin_once(timeout_sec=0.0)
        now = time.monotonic()
        if options.duration_s and now - started > options.duration_s:
            break
        if now < next_at:
            time.sleep(min(next_at - now, 0.01))
            continue
        kind = kinds[step % len(kinds)]
        for topic, msg in forged(kind, state["slot"], (step // len(kinds)) % day.pos_params.max_rounds):
            publishers[topic].publish(msg)
            sent += 1
        step += 1
        next_at += period_s
        if next_at < now - 1.0:  # behind by more than a second: do not burst to catch up
            next_at = now
    elapsed_s = time.monotonic() - started
    print(f"sent {sent} {elapsed_s:.3f}", flush=True)
    while not state["stop"]:
        time.sleep(0.1)
    executor.shutdown()
    node.destroy_node()
    context.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())

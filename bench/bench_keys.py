"""Benchmark of the message signatures (core keys.py, graph/signing.py): the CPU cost of signing
and checking one message (canonical encoding included) with Ed25519 and with the per-EV HMAC, and
what one 509-EV slot of per-EV messages (each EV's EvState and PosVote, signed by the EV, checked
by its allocator) would cost with each scheme. bench_graph.py's 509 and 509unsigned cases measure
the whole graph with signatures on and off.

Run: .venv/bin/python bench/bench_keys.py   (best of 5 repeats, process CPU time)
"""

from __future__ import annotations

import hashlib
import hmac
import tempfile
import time
import timeit
from pathlib import Path

COMMAND = ".venv/bin/python bench/bench_keys.py"
N_EV = 509


def microseconds(call, number: int) -> float:
    # CPU time of this process, not wall time: the machine is shared, and descheduled time is not ours.
    return min(timeit.repeat(call, number=number, repeat=5, timer=time.process_time)) / number * 1e6


def run() -> list[dict]:
    import v2g_interfaces.msg as msgs
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

    from v2g_ros.core import keys
    from v2g_ros.graph.signing import Trust

    ev, allocator = "/eva_0/ev_0000", "/eva_0/pos_allocator"
    with tempfile.TemporaryDirectory() as directory:
        key_set = keys.KeySet.load(keys.init_key_set(Path(directory), [], {0: [(ev, 0)]}, {0: allocator}))
        signer, checker = Trust(key_set, [ev]), Trust(key_set, [allocator])
    state = msgs.EvState(timeslot=7, sender=ev, ev_id=0, soc=0.5, energy_kwh=12.0, capacity_kwh=24.0, stake_kwh=0.6)
    encoder = keys.CanonicalEncoder("EvState", msgs.EvState.get_fields_and_field_types())
    data = encoder.encode(state)
    ed_key = Ed25519PrivateKey.generate()
    ed_signature = ed_key.sign(data)
    mac_key = checker.identities[allocator].mac_keys[ev]
    signer.sign(state, mac_peer=allocator)
    per_message = {
        "canonical encoding of an EvState": microseconds(lambda: encoder.encode(state), 2000),
        "Ed25519 sign (EvState bytes)": microseconds(lambda: ed_key.sign(data), 1000),
        "Ed25519 verify (EvState bytes)": microseconds(lambda: ed_key.public_key().verify(ed_signature, data), 500),
        "HMAC-SHA256 of the EvState bytes": microseconds(lambda: hmac.new(mac_key, data, hashlib.sha256).digest(), 5000),
        "EvState signed + checked with the per-EV MAC (graph/signing.Trust)":
            microseconds(lambda: (signer.sign(state, mac_peer=allocator),
                                  checker.check(state, ev, verifier=allocator)), 2000),
    }
    rows = [{"benchmark": "signatures", "figure": figure, "value": value, "unit": "us/message", "command": COMMAND}
            for figure, value in per_message.items()]
    encode_us = per_message["canonical encoding of an EvState"]
    ed25519_us = 2 * encode_us + per_message["Ed25519 sign (EvState bytes)"] + per_message["Ed25519 verify (EvState bytes)"]
    mac_us = per_message["EvState signed + checked with the per-EV MAC (graph/signing.Trust)"]
    for scheme, us in (("Ed25519", ed25519_us), ("HMAC", mac_us)):
        rows.append({"benchmark": "signatures", "figure": f"{N_EV} EVs x (EvState + PosVote) per slot, {scheme}",
                     "value": 2 * N_EV * us / 1000.0, "unit": "ms CPU/slot", "command": COMMAND})
    return rows


if __name__ == "__main__":
    for row in run():
        print(f"{row['figure']:<72} {row['value']:>10.2f} {row['unit']}")

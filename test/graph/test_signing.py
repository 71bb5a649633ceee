"""Signatures of the graph's messages (core keys.py, graph/signing.py) without a graph: every signed
type round-trips through CDR and still verifies; each forgery (another key, a changed field, a
replayed slot, a vote in a member's name, no signature) is refused and counted per claimed sender."""

from __future__ import annotations

import stat

import pytest

msgs = pytest.importorskip("v2g_interfaces.msg", reason="v2g_interfaces not built (scripts/bootstrap)")

from v2g_ros.core.config import load_config  # noqa: E402
from v2g_ros.core.days import build_day  # noqa: E402
from v2g_ros.core.keys import PRIVATE_DIR, PUBLIC_FILE, KeySet  # noqa: E402
from v2g_ros.graph.lockstep import Diagnostics  # noqa: E402
from v2g_ros.graph.signing import TRAINER_NAME, Trust, make_key_set  # noqa: E402
from v2g_ros.graph.validation import Rejection  # noqa: E402

DSO, ALLOCATOR, AGENT, EV_0, EV_1 = "/dso_grid", "/eva_0/pos_allocator", "/eva_0/eva_agent", "/eva_0/ev_0000", "/eva_0/ev_0001"


@pytest.fixture(scope="module")
def key_sets(tmp_path_factory):
    """(the run's key set, an attacker's key set for the same graph)."""
    from graph_harness import small_config

    directory = tmp_path_factory.mktemp("keys")
    day = build_day(load_config(small_config(directory)), 3)
    return KeySet.load(make_key_set(directory / "run", day)), KeySet.load(make_key_set(directory / "attacker", day))


def roundtrip(msg):
    """The message as a receiver decodes it (arrays come back as array.array or numpy)."""
    from rclpy.serialization import deserialize_message, serialize_message

    return deserialize_message(serialize_message(msg), type(msg))


def budget(sender=DSO, timeslot=4, budget_kw=(50.0, 1.0, 2.0, 3.0)):
    return msgs.GridState(timeslot=timeslot, sender=sender, day=2, phase=msgs.GridState.PHASE_OPEN,
                          grid_load_history_kw=[float(i) for i in range(24)], eva_power_budget_kw=list(budget_kw),
                          eva_setpoint_sender=[AGENT, "", "", ""], eva_setpoint_kw=[1.0, 2.0, 3.0, 4.0],
                          eva_violation=[False, True, False, False])


SIGNED = [  # (message, its owner, the verifier hosting the MAC key for MAC types)
    (budget(), DSO, None),
    (msgs.GridState(timeslot=20, sender=DSO, phase=msgs.GridState.PHASE_DAY_END), DSO, None),
    (msgs.DsoIndices(timeslot=20, sender=DSO, eva_violations=[1, 2, 0, 0], total_cost=12.5), DSO, None),
    (msgs.EvSetpointArray(timeslot=3, sender=ALLOCATOR, ev_id=[0, 1], power_kw=[6.0, -2.5]), ALLOCATOR, None),
    (msgs.EvStateArray(timeslot=3, sender=ALLOCATOR, ev_id=[0, 1], soc=[0.5, 0.6], plugged_in=[True, False]),
     ALLOCATOR, None),
    (msgs.PosCommit(timeslot=3, sender=ALLOCATOR, ev_ids=[0, 1], power_kw=[1.0, 2.0], proposal_digest=2**63 + 5),
     ALLOCATOR, None),
    (msgs.EvaSetpoint(timeslot=3, sender=AGENT, power_kw=12.0, action=0.25), AGENT, None),
    (msgs.EvaState(timeslot=3, sender=ALLOCATOR, power_kw=10.0), ALLOCATOR, None),
    (msgs.PolicyUpdate(timeslot=-1, sender="trainer", version=3, weights=bytes(range(256)), sha256="ab"),
     TRAINER_NAME, None),
    (msgs.PosProposal(timeslot=3, sender=EV_0, proposer_ev_id=0, ev_ids=[0, 1], power_kw=[1.0, 2.0], digest=9),
     EV_0, None),
    (msgs.EvState(timeslot=3, sender=EV_0, ev_id=0, soc=0.4, stake_kwh=0.3), EV_0, ALLOCATOR),
    (msgs.PosVote(timeslot=3, sender=EV_0, voter_ev_id=0, proposal_digest=9, approve=True), EV_0, ALLOCATOR),
]


@pytest.mark.parametrize("msg, owner, verifier", SIGNED, ids=[type(m).__name__ for m, _, _ in SIGNED])
def test_every_signed_type_verifies_after_cdr_and_refuses_another_key_or_a_changed_field(key_sets, msg, owner,
                                                                                          verifier):
    run, attacker = key_sets
    signer, checker = Trust(run, [owner]), Trust(run, [verifier] if verifier else [])
    signer.sign(msg, mac_peer=ALLOCATOR, identity=owner)
    received = roundtrip(msg)
    assert checker.check(received, owner, verifier=verifier) is None

    forged = roundtrip(msg)
    Trust(attacker, [owner]).sign(forged, mac_peer=ALLOCATOR, identity=owner)  # the attacker's own key
    assert checker.check(forged, owner, verifier=verifier) is Rejection.BAD_SIGNATURE

    replayed = roundtrip(msg)  # an earlier slot's message passed off as a later slot's
    replayed.timeslot += 1
    assert checker.check(replayed, owner, verifier=verifier) is Rejection.BAD_SIGNATURE

    unsigned = roundtrip(msg)
    unsigned.signature = []
    assert checker.check(unsigned, owner, verifier=verifier) is Rejection.UNSIGNED


def test_a_forged_budget_is_counted_per_claimed_sender_and_reason(key_sets):
    run, attacker = key_sets
    forged = budget(budget_kw=(3200.0, 0.0, 0.0, 0.0))
    Trust(attacker, [DSO]).sign(forged)
    diagnostics = Diagnostics()
    allocator = Trust(run, [ALLOCATOR])
    assert allocator.check(roundtrip(forged), DSO, diagnostics) is Rejection.BAD_SIGNATURE
    assert allocator.check(roundtrip(budget()), DSO, diagnostics) is Rejection.UNSIGNED
    assert diagnostics.counters[f"rejected_bad_signature{DSO}"] == 1
    assert diagnostics.counters[f"rejected_unsigned{DSO}"] == 1


def test_a_vote_in_a_members_name_does_not_verify(key_sets):
    run, _ = key_sets
    # EV 1 holds a valid key of its own and signs a vote that names EV 0 as the voter and sender.
    vote = msgs.PosVote(timeslot=3, sender=EV_0, voter_ev_id=0, proposal_digest=9, approve=True)
    ev_1 = Trust(run, [EV_1])
    ev_1.sign(vote, mac_peer=ALLOCATOR, identity=EV_1)
    assert Trust(run, [ALLOCATOR]).check(roundtrip(vote), EV_0, verifier=ALLOCATOR) is Rejection.BAD_SIGNATURE


def test_a_proposal_signed_by_another_ev_does_not_verify_as_the_proposers(key_sets):
    run, _ = key_sets
    proposal = msgs.PosProposal(timeslot=3, sender=EV_0, proposer_ev_id=0, ev_ids=[0, 1], power_kw=[6.0, 6.0])
    Trust(run, [EV_1]).sign(proposal, identity=EV_1)
    assert Trust(run).check(roundtrip(proposal), EV_0) is Rejection.BAD_SIGNATURE


def test_private_files_are_owner_only_and_keys_stay_out_of_reprs(key_sets):
    run, _ = key_sets
    private_dir = run.directory / PRIVATE_DIR
    assert stat.S_IMODE(private_dir.stat().st_mode) == 0o700
    modes = {stat.S_IMODE(path.stat().st_mode) for path in private_dir.iterdir()}
    assert modes == {0o600}
    identity = run.private(ALLOCATOR)
    secret = identity.mac_keys[EV_0].hex()
    assert secret not in repr(identity) and secret not in (run.directory / PUBLIC_FILE).read_text()
    assert run.enrolled[0] == frozenset(range(6))  # EVA 0's EVs, ids 0..5, enrolled with the allocator


def test_security_off_signs_nothing_and_accepts_everything():
    off = Trust(None)
    msg = budget()
    off.sign(msg)
    assert len(msg.signature) == 0 and off.check(msg, DSO) is None


def test_a_node_without_keys_refuses_to_start_and_security_off_says_so(tmp_path):
    import subprocess
    import sys

    from graph_harness import small_config

    argv = [sys.executable, "-m", "v2g_ros.nodes.dso_grid", "--ros-args", "-p", f"config:={small_config(tmp_path)}"]
    refused = subprocess.run(argv, capture_output=True, text=True, timeout=120)
    assert refused.returncode == 1
    assert "dso_grid: ValueError: parameter keys is empty" in refused.stderr
    insecure = subprocess.Popen([*argv, "-p", "security:=false", "-p", "startup_timeout_s:=1000.0"],
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        lines = []
        while not lines or "spinning" not in lines[-1]:
            lines.append(insecure.stdout.readline())
            assert lines[-1], lines
    finally:
        insecure.terminate()
        insecure.wait(timeout=30)
    assert sum(line.startswith("SECURITY OFF:") for line in lines) == 1


def test_an_ev_states_defaults_used_bits_are_signed(key_sets):
    run, _ = key_sets
    msg = msgs.EvState(timeslot=3, sender=EV_0, ev_id=0, soc=0.4,
                       defaults_used=msgs.EvState.DEFAULT_DEPARTURE | msgs.EvState.DEFAULT_SOC)
    Trust(run, [EV_0]).sign(msg, mac_peer=ALLOCATOR, identity=EV_0)
    checker = Trust(run, [ALLOCATOR])
    assert checker.check(roundtrip(msg), EV_0, verifier=ALLOCATOR) is None
    hidden = roundtrip(msg)  # a gateway EV passing the day's defaults off as its charger's word
    hidden.defaults_used = 0
    assert checker.check(hidden, EV_0, verifier=ALLOCATOR) is Rejection.BAD_SIGNATURE

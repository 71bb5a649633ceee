"""Signing and checking the graph's messages with the run's key set (core keys.py; docs/security.md).

A process makes one Trust from its `keys` and `security` parameters: the public keys of every
identity, the private identities of the nodes it hosts. Each node signs what it publishes
(`sign`, keyed by the message's sender name) and checks each message it acts on against the key
of the identity that owns it (`check`) before the message may occupy a lockstep slot; a failure is
a Rejection, counted per claimed sender in the node's diagnostics. Trust(None) (security off, or a
node built in-process by a test) signs nothing and accepts everything.
"""

from __future__ import annotations

from pathlib import Path

from v2g_ros.core import keys
from v2g_ros.core.days import DayModel
from v2g_ros.graph import topics
from v2g_ros.graph.validation import Rejection

KEYS_DIR = "keys"  # a run's fresh key set, inside its log dir
TRAINER_NAME = "/trainer"


def graph_identities(day: DayModel) -> tuple[list[str], dict[int, list[tuple[str, int]]], dict[int, str]]:
    """(own-key identities, per EVA its EVs as (node name, EV id), per EVA its allocator) of a day's graph."""
    fleet = day.scenario.fleet
    identities = [topics.DSO_NAME, TRAINER_NAME]
    evs, allocators = {}, {}
    for g in range(day.n_eva):
        identities += [topics.agent_name(g), topics.ev_fleet_name(g)]
        allocators[g] = topics.allocator_name(g)
        evs[g] = [(topics.ev_sender_names(g, int(e))[0], int(e)) for e in fleet.ev_id[day.ev_index_of_eva(g)]]
    return identities, evs, allocators


def make_key_set(directory: str | Path, day: DayModel, also_trusted=None) -> Path:
    """A fresh key set of the day's graph (also_trusted: name -> public key hex kept from elsewhere)."""
    identities, evs, allocators = graph_identities(day)
    if also_trusted:
        identities = [name for name in identities if name not in also_trusted]
    return keys.init_key_set(directory, identities, evs, allocators, also_trusted)


class Trust:
    """What one process signs with and checks against; None: security off (nothing signed or checked)."""

    def __init__(self, key_set: keys.KeySet | None, hosted: list[str] = ()):
        self.key_set = key_set
        self.identities = {name: key_set.private(name) for name in hosted} if key_set is not None else {}
        self._encoders: dict[type, keys.CanonicalEncoder] = {}

    @property
    def enabled(self) -> bool:
        return self.key_set is not None

    def host(self, name: str) -> None:
        """Load the private identity of one more node of this process (an EV node)."""
        if self.key_set is not None and name not in self.identities:
            self.identities[name] = self.key_set.private(name)

    def _encoder(self, msg) -> keys.CanonicalEncoder:
        encoder = self._encoders.get(type(msg))
        if encoder is None:
            encoder = keys.CanonicalEncoder(type(msg).__name__, type(msg).get_fields_and_field_types())
            self._encoders[type(msg)] = encoder
        return encoder

    def sign(self, msg, mac_peer: str | None = None, identity: str | None = None) -> None:
        """Sign msg as identity (default its sender; a node of this process); MAC_TYPES with the MAC
        key shared with mac_peer."""
        if self.key_set is None:
            return
        encoder = self._encoder(msg)
        peer = mac_peer if encoder.type_name in keys.MAC_TYPES else None
        msg.signature = keys.sign_bytes(self.identities[identity or msg.sender], encoder.encode(msg), peer)

    def check(self, msg, owner: str, diagnostics=None, verifier: str | None = None) -> Rejection | None:
        """None when msg carries owner's valid signature (a MAC_TYPES message: the MAC owner shares
        with verifier, a node of this process); else the Rejection, also counted per owner."""
        if self.key_set is None:
            return None
        encoder = self._encoder(msg)
        signature = bytes(msg.signature)
        data = encoder.encode(msg)
        if not signature:
            rejection = Rejection.UNSIGNED
        elif encoder.type_name in keys.MAC_TYPES:
            mac_key = self.identities[verifier].mac_keys.get(owner)
            ok = mac_key is not None and keys.verify_mac(mac_key, signature, data)
            rejection = None if ok else Rejection.BAD_SIGNATURE
        else:
            public_key = self.key_set.public_key(owner)
            ok = public_key is not None and keys.verify_ed25519(public_key, signature, data)
            rejection = None if ok else Rejection.BAD_SIGNATURE
        if rejection is not None and diagnostics is not None:
            diagnostics.count(f"{rejection.value}{owner}")
        return rejection


def process_trust(values: dict, hosted: list[str]) -> Trust:
    """The Trust of a graph process from its `keys` and `security` parameters (ValueError naming them)."""
    if not values["security"]:
        print("SECURITY OFF: messages are neither signed nor checked; any process on the ROS domain can "
              "command this node (docs/security.md)", flush=True)
        return Trust(None)
    if not values["keys"]:
        raise ValueError("parameter keys is empty: give the run's key set (v2g keys init DIR) or security:=off")
    return Trust(keys.KeySet.load(values["keys"]), hosted)

"""The graph's key set and message signatures (docs/security.md), no ROS import.

A key set is a directory made once per run (`v2g keys init DIR`, or `v2g bringup` in its log dir):
- `public_keys.json`: every identity's Ed25519 public key by node name (the DSO, each allocator,
  agent and batched EV fleet node, the trainer, each EV) and, per EVA, its enrolled EV ids (the
  EVs whose states and votes its allocator counts, as their stake is counted);
- `private/<name>.json` (mode 0600), one per identity: its Ed25519 private key and, for an EV and
  its allocator, the HMAC-SHA256 key the two share (an allocator's file holds one per EV of its EVA).
A deployment gives each host `public_keys.json` and the private files of the identities it runs.

What is signed is the canonical encoding of a message's decoded fields (never its CDR bytes, whose
padding rclpy leaves uninitialised): a domain tag, the message type, the day index, then every field
but `signature` in declaration order, each by its declared ROS type. The timeslot is a field, so a
replay of an earlier slot carries that slot and is stale at the receiver; a replay from another
day or of another type fails the check.

Two schemes: Ed25519 for every message anyone may verify (a recorded bag is evidence); HMAC-SHA256
for the two per-EV messages of every slot, EvState and PosVote, whose only reader is the EV's
allocator (MAC_TYPES: the cost of Ed25519 per EV and slot is in BENCHMARKS.md). A MAC proves the
message to the allocator only: the allocator holds the same key, so a third party cannot tell an
EV's vote from one its allocator made up.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import struct
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey
from cryptography.hazmat.primitives.serialization import Encoding, NoEncryption, PrivateFormat, PublicFormat

from v2g_ros.core.errors import ConfigError

PUBLIC_FILE = "public_keys.json"
PRIVATE_DIR = "private"
FORMAT = "v2g-keys-1"
DOMAIN_TAG = b"v2g_ros signed message v1\x00"
MAC_TYPES = frozenset({"EvState", "PosVote"})  # per-EV messages read by the EV's allocator only
ED25519_SIGNATURE_BYTES = 64
MAC_BYTES = 32

_SCALARS = {"boolean": "?", "octet": "B", "uint8": "B", "int8": "b", "char": "B", "uint16": "H", "int16": "h",
            "uint32": "I", "int32": "i", "uint64": "Q", "int64": "q", "float": "f", "double": "d"}
_ARRAY_DTYPES = {"boolean": "?", "octet": "u1", "uint8": "u1", "int8": "i1", "char": "u1", "uint16": "<u2",
                 "int16": "<i2", "uint32": "<u4", "int32": "<i4", "uint64": "<u8", "int64": "<i8",
                 "float": "<f4", "double": "<f8"}
_LENGTH = struct.Struct("<I")


def _element_type(ros_type: str) -> tuple[str, bool]:
    """('double', True) for 'sequence<double>', 'double[24]', 'sequence<double, 8>'; ('double', False) for 'double'."""
    if ros_type.startswith("sequence<"):
        return ros_type[len("sequence<"):-1].split(",")[0].strip(), True
    if ros_type.endswith("]"):
        return ros_type[:ros_type.index("[")], True
    return ros_type, False


def _encoder(ros_type: str):
    element, is_array = _element_type(ros_type)
    if element.startswith("string") or element.startswith("wstring"):
        def encode_string(value: str) -> bytes:
            data = value.encode("utf-8")
            return _LENGTH.pack(len(data)) + data
        if not is_array:
            return encode_string
        return lambda values: _LENGTH.pack(len(values)) + b"".join(encode_string(v) for v in values)
    if element not in _SCALARS:
        raise ValueError(f"field type {ros_type!r}: not a primitive type, cannot be signed")
    if not is_array:
        packer = struct.Struct("<" + _SCALARS[element])
        return packer.pack
    dtype = np.dtype(_ARRAY_DTYPES[element])

    def encode_array(values) -> bytes:
        data = np.asarray(values, dtype=dtype)
        return _LENGTH.pack(data.size) + data.tobytes()
    return encode_array


class CanonicalEncoder:
    """The canonical bytes of one message type, from (field name, ROS type) pairs in declaration order."""

    def __init__(self, type_name: str, fields: Mapping[str, str]):
        self.type_name = type_name
        self.fields = [(name, _encoder(ros_type)) for name, ros_type in fields.items() if name != "signature"]
        self._prefix = DOMAIN_TAG + type_name.encode() + b"\x00"

    def encode(self, msg: Any) -> bytes:
        """The bytes a signature covers: tag, type, every field but the signature."""
        parts = [self._prefix]
        parts += [encode(getattr(msg, name)) for name, encode in self.fields]
        return b"".join(parts)


def file_name(identity: str) -> str:
    """The private file of a node name: '/eva_0/pos_allocator' -> 'eva_0.pos_allocator.json'."""
    return identity.strip("/").replace("/", ".") + ".json"


@dataclass(frozen=True)
class PrivateIdentity:
    """One identity's secrets: its signing key and the MAC keys it shares (peer name -> key)."""

    name: str
    signing_key: Ed25519PrivateKey
    mac_keys: Mapping[str, bytes]

    def __repr__(self) -> str:  # never print key material (logs, tracebacks)
        return f"PrivateIdentity({self.name!r}, {len(self.mac_keys)} MAC keys)"


class KeySet:
    """The public half of a key set, and the private identities this process loaded from it."""

    def __init__(self, directory: Path, public_keys: Mapping[str, Ed25519PublicKey],
                 enrolled: Mapping[int, frozenset[int]]):
        self.directory = directory
        self.public_keys = public_keys
        self.enrolled = enrolled  # EVA id -> the EV ids enrolled in its ledger

    @classmethod
    def load(cls, directory: str | Path) -> KeySet:
        directory = Path(directory)
        path = directory / PUBLIC_FILE
        try:
            raw = json.loads(path.read_text())
        except FileNotFoundError:
            raise ConfigError(f"{path}: no such file; make a key set with `v2g keys init {directory}`") from None
        except json.JSONDecodeError as error:
            raise ConfigError(f"{path}: not JSON ({error.msg} at line {error.lineno})") from None
        if raw.get("format") != FORMAT:
            raise ConfigError(f"{path}: format {raw.get('format')!r}, expected {FORMAT!r}")
        try:
            public = {name: Ed25519PublicKey.from_public_bytes(bytes.fromhex(text))
                      for name, text in raw["ed25519"].items()}
        except (ValueError, KeyError, AttributeError) as error:
            raise ConfigError(f"{path}: key 'ed25519': must map node names to 64 hex digits ({error})") from None
        enrolled = {int(eva): frozenset(int(e) for e in evs) for eva, evs in raw.get("enrolled_evs", {}).items()}
        return cls(directory, public, enrolled)

    def private(self, identity: str) -> PrivateIdentity:
        path = self.directory / PRIVATE_DIR / file_name(identity)
        try:
            raw = json.loads(path.read_text())
            signing_key = Ed25519PrivateKey.from_private_bytes(bytes.fromhex(raw["ed25519"]))
            mac_keys = {peer: bytes.fromhex(text) for peer, text in raw.get("mac", {}).items()}
        except FileNotFoundError:
            raise ConfigError(f"{path}: no private key for {identity} in this key set") from None
        except (ValueError, KeyError, TypeError, json.JSONDecodeError):
            raise ConfigError(f"{path}: key 'ed25519' / 'mac': not a private key file of {FORMAT}") from None
        return PrivateIdentity(identity, signing_key, mac_keys)

    def public_key(self, identity: str) -> Ed25519PublicKey | None:
        return self.public_keys.get(identity)

    def public_hex(self, identity: str) -> str:
        return self.public_keys[identity].public_bytes(Encoding.Raw, PublicFormat.Raw).hex()


def sign_bytes(identity: PrivateIdentity, data: bytes, mac_peer: str | None = None) -> bytes:
    """Ed25519 signature of data, or (mac_peer given) the HMAC-SHA256 keyed with the peer's shared key."""
    if mac_peer is None:
        return identity.signing_key.sign(data)
    return hmac.new(identity.mac_keys[mac_peer], data, hashlib.sha256).digest()


def verify_ed25519(public_key: Ed25519PublicKey, signature: bytes, data: bytes) -> bool:
    if len(signature) != ED25519_SIGNATURE_BYTES:
        return False
    try:
        public_key.verify(signature, data)
    except InvalidSignature:
        return False
    return True


def verify_mac(key: bytes, signature: bytes, data: bytes) -> bool:
    return len(signature) == MAC_BYTES and hmac.compare_digest(hmac.new(key, data, hashlib.sha256).digest(), signature)


def _raw_private(key: Ed25519PrivateKey) -> str:
    return key.private_bytes(Encoding.Raw, PrivateFormat.Raw, NoEncryption()).hex()


def _raw_public(key: Ed25519PrivateKey) -> str:
    return key.public_key().public_bytes(Encoding.Raw, PublicFormat.Raw).hex()


def _write_private(path: Path, content: dict) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as file:
        json.dump(content, file)


def init_key_set(directory: str | Path, identities: Iterable[str], evs: Mapping[int, Sequence[tuple[str, int]]],
                 allocator_of: Mapping[int, str], also_trusted: Mapping[str, str] | None = None) -> Path:
    """Write a fresh key set into directory (which must not hold one).

    identities: the node names with a key pair of their own (DSO, agents, allocators, fleet nodes,
    trainer); evs: per EVA id its EVs as (node name, EV id); allocator_of: per EVA id its allocator's
    name, with which each of its EVs shares a MAC key; also_trusted: public keys (name -> hex) of
    identities whose private key lives in another key set (a session's trainer)."""
    directory = Path(directory)
    if (directory / PUBLIC_FILE).exists():
        raise ConfigError(f"{directory / PUBLIC_FILE}: a key set exists already; choose an empty directory")
    private_dir = directory / PRIVATE_DIR
    private_dir.mkdir(parents=True, exist_ok=True)
    os.chmod(private_dir, 0o700)
    public: dict[str, str] = dict(also_trusted or {})
    allocator_macs: dict[str, dict[str, str]] = {}
    for name in identities:
        if name in allocator_of.values():
            continue  # written below with its EVs' MAC keys
        key = Ed25519PrivateKey.generate()
        public[name] = _raw_public(key)
        _write_private(private_dir / file_name(name), {"ed25519": _raw_private(key)})
    for eva_id, members in evs.items():
        allocator = allocator_of[eva_id]
        macs = allocator_macs.setdefault(allocator, {})
        for ev_name, _ev_id in members:
            key, mac = Ed25519PrivateKey.generate(), os.urandom(MAC_BYTES).hex()
            public[ev_name] = _raw_public(key)
            macs[ev_name] = mac
            _write_private(private_dir / file_name(ev_name), {"ed25519": _raw_private(key), "mac": {allocator: mac}})
    for allocator in allocator_of.values():
        key = Ed25519PrivateKey.generate()
        public[allocator] = _raw_public(key)
        _write_private(private_dir / file_name(allocator), {"ed25519": _raw_private(key),
                                                            "mac": allocator_macs.get(allocator, {})})
    enrolled = {str(eva_id): sorted(int(ev_id) for _name, ev_id in members) for eva_id, members in evs.items()}
    (directory / PUBLIC_FILE).write_text(json.dumps({"format": FORMAT, "ed25519": public, "enrolled_evs": enrolled},
                                                    indent=1))
    return directory

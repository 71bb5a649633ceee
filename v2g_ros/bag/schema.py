"""Message definition text for MCAP schemas, built the way rosbag2 builds it.

rosbag2's MCAP storage plugin (rosbag2_storage_mcap, message_definition_cache.cpp) stores one
schema per message type with encoding ``ros2msg`` whose data is the type's .msg text followed by
every dependency's text, each introduced by a line of 80 ``=`` and a ``MSG: pkg/Type`` line,
dependencies visited depth first in sorted order, each once. Readers (the mcap ROS 2 decoder,
rosbags' typestore) rebuild the types from that text alone, so a bag stays decodable without the
package that produced it. The .msg files come from the repo's ``msg_defs/msg`` (package
v2g_interfaces) and, for other packages, from ``share/<pkg>/msg`` under AMENT_PREFIX_PATH.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path

OWN_INTERFACE_PACKAGE = "v2g_interfaces"
DEFINITION_SEPARATOR = "=" * 80 + "\n"
_TYPE_NAME = re.compile(r"^([a-zA-Z][a-zA-Z0-9_]*)/(?:msg/)?([a-zA-Z][a-zA-Z0-9_]*)$")
# Same field-type pattern as rosbag2: the first token of a line, optionally followed by [..].
_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_PRIMITIVES = frozenset(
    "bool byte char float32 float64 int8 uint8 int16 uint16 int32 uint32 int64 uint64 string".split()
)


class DefinitionNotFoundError(LookupError):
    """A .msg file for a type (or one of its dependencies) is in none of the searched folders."""


def repo_msg_dir() -> Path:
    """The repo's msg_defs/msg folder (the source of truth for v2g_interfaces)."""
    return Path(__file__).resolve().parents[2] / "msg_defs" / "msg"


def canonical_type_name(type_name: str) -> str:
    """'pkg/Type' or 'pkg/msg/Type' -> 'pkg/msg/Type' (the form rosbag2 stores as schema name)."""
    match = _TYPE_NAME.match(type_name)
    if match is None:
        raise ValueError(f"message type {type_name!r} is not of the form pkg/msg/Type")
    return f"{match.group(1)}/msg/{match.group(2)}"


@dataclass
class MessageDefinitionLibrary:
    """Finds .msg texts and assembles rosbag2's full definition text; caches both, and the type hashes."""

    own_msg_dir: Path = field(default_factory=repo_msg_dir)
    _texts: dict[str, str] = field(default_factory=dict)
    _hashes: dict[str, str] = field(default_factory=dict)  # a hash parses the text (~0.1 s): once per type

    def msg_path(self, type_name: str) -> Path:
        package, _, short_name = canonical_type_name(type_name).split("/")
        candidates = []
        if package == OWN_INTERFACE_PACKAGE:
            candidates.append(self.own_msg_dir / f"{short_name}.msg")
        for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
            if prefix:
                candidates.append(Path(prefix) / "share" / package / "msg" / f"{short_name}.msg")
        for candidate in candidates:
            if candidate.is_file():
                return candidate
        searched = ", ".join(str(c) for c in candidates) or "(AMENT_PREFIX_PATH is empty)"
        raise DefinitionNotFoundError(f"no .msg definition for {type_name}; searched {searched}")

    def msg_text(self, type_name: str) -> str:
        key = canonical_type_name(type_name)
        if key not in self._texts:
            self._texts[key] = self.msg_path(key).read_text(encoding="utf-8")
        return self._texts[key]

    def full_text(self, type_name: str) -> str:
        """The concatenated definition text rosbag2 writes as the schema data of ``type_name``."""
        seen: set[str] = set()

        def append_recursive(name: str, package: str, depth: int) -> str:
            if depth <= 0:
                raise DefinitionNotFoundError(f"definition of {type_name} nests deeper than 50 levels")
            text = self.msg_text(name)
            result = text
            for dependency in sorted(_dependencies(text, package)):
                if dependency not in seen:
                    seen.add(dependency)
                    result += "\n" + DEFINITION_SEPARATOR + f"MSG: {dependency}\n"
                    result += append_recursive(dependency, dependency.split("/")[0], depth - 1)
            return result

        return append_recursive(type_name, canonical_type_name(type_name).split("/")[0], 50)

    def type_hash_rihs01(self, type_name: str) -> str:
        """RIHS01 type hash computed by rosbags' typestore from the same .msg text."""
        from rosbags.typesys import get_types_from_msg
        from rosbags.typesys.store import Typestore

        key = canonical_type_name(type_name)
        if key not in self._hashes:
            store = Typestore()
            store.register(get_types_from_msg(self.full_text(key), key))
            self._hashes[key] = store.hash_rihs01(key)
        return self._hashes[key]


def _dependencies(text: str, package: str) -> set[str]:
    found = set()
    for match in _FIELD_TYPE.finditer(_strip_comments(text)):
        field_type = match.group(1)
        if field_type in _PRIMITIVES:
            continue
        found.add(field_type if "/" in field_type else f"{package}/{field_type}")
    return found


def _strip_comments(text: str) -> str:
    return "\n".join(line.split("#", 1)[0] for line in text.splitlines())


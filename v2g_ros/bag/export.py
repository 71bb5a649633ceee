"""Exporting one topic of a bag to CSV: one row per message, nested fields flattened.

Columns: ``log_time_ns``, ``publish_time_ns``, then every field, nested messages joined with
dots (``states.soc``). Arrays either as one JSON column (``arrays="json"``, the default: every
row has the same columns whatever the lengths) or one column per element (``arrays="columns"``,
``grid_load_history_kw.0`` ...; rows of shorter arrays leave the extra columns empty). Decoded
with the schemas stored in the bag, so types this workspace does not know export too.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

from v2g_ros.bag.reader import Bag, BagError, data_fields, decode_cdr, to_plain

ARRAY_MODES = ("json", "columns")


def flatten(message, arrays: str = "json") -> dict:
    """One decoded rosbags message as a flat {column: value} mapping."""
    row: dict = {}

    def visit(prefix: str, value) -> None:
        if hasattr(value, "__dataclass_fields__"):
            for name in data_fields(value):
                visit(f"{prefix}.{name}" if prefix else name, getattr(value, name))
        elif hasattr(value, "tolist") or isinstance(value, list):
            if arrays == "json":
                row[prefix] = json.dumps(to_plain(value))
            else:
                for index, element in enumerate(value.tolist() if hasattr(value, "tolist") else value):
                    visit(f"{prefix}.{index}", element)
        else:
            row[prefix] = value

    visit("", message)
    return row


def export_topic_csv(bag: Bag, topic: str, output: Path, arrays: str = "json") -> int:
    """Write ``topic`` to ``output`` (refuses to overwrite); returns the number of rows."""
    if arrays not in ARRAY_MODES:
        raise ValueError(f"arrays={arrays!r} is not one of {ARRAY_MODES}")
    names = {t.name: t for t in bag.topics}
    if topic not in names:
        raise BagError(f"{bag.location.mcap_path}: no topic {topic}; topics: {', '.join(sorted(names))}")
    output = Path(output)
    if output.exists():
        raise BagError(f"{output} exists already; not overwriting it")
    typestore = bag.typestore()
    rows, columns = [], {"log_time_ns": None, "publish_time_ns": None}
    for _, type_name, message in bag.iter_raw([topic]):
        row = {"log_time_ns": message.log_time, "publish_time_ns": message.publish_time}
        try:
            decoded = decode_cdr(typestore, message.data, type_name)
        except BagError as error:
            raise BagError(f"{bag.location.mcap_path}: topic {topic}, message at log time {message.log_time} ns: "
                           f"{error}") from None
        row.update(flatten(decoded, arrays))
        columns.update(dict.fromkeys(row))
        rows.append(row)
    output.parent.mkdir(parents=True, exist_ok=True)
    with open(output, "x", newline="", encoding="utf-8") as stream:
        writer = csv.DictWriter(stream, fieldnames=list(columns))
        writer.writeheader()
        writer.writerows(rows)
    return len(rows)

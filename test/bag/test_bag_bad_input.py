"""Truncated, corrupt, foreign and non-MCAP input to `v2g bag info|export|replay`: exit status 2,
a message naming the file, the problem and what can be recovered, never a traceback; reindex;
a bag of types this workspace does not know is listed and exported from its stored schemas."""

from __future__ import annotations

import argparse
import csv
import sqlite3

import pytest

pytest.importorskip("v2g_interfaces.msg", reason="v2g_interfaces is not built (scripts/bootstrap)")

from bag_test_support import write_sample_bag  # noqa: E402

from v2g_ros.bag.reader import open_bag  # noqa: E402
from v2g_ros.bag.recovery import reindex  # noqa: E402
from v2g_ros.bag.exits import EXIT_BAD_INPUT  # noqa: E402
from v2g_ros.commands import bag as bag_command  # noqa: E402


def run_cli(*argv: str) -> int:
    parser = argparse.ArgumentParser()
    bag_command.add_arguments(parser)
    return bag_command.run(parser.parse_args(list(argv)))


def expect_failure(capsys, *argv: str) -> str:
    assert run_cli(*argv) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return err


def commands_on(path, tmp_path):
    return [("info", str(path)), ("export", str(path), "--topic", "/grid/state", "-o", str(tmp_path / "o.csv")),
            ("replay", str(path))]


def truncated_bag(tmp_path, n_slots=400):
    bag_dir = tmp_path / "killed"
    write_sample_bag(bag_dir, n_slots=n_slots, chunk_size_bytes=16 * 1024)
    mcap = bag_dir / "killed_0.mcap"
    data = mcap.read_bytes()
    mcap.write_bytes(data[: len(data) * 2 // 3])
    (bag_dir / "metadata.yaml").unlink()
    return bag_dir


def test_bag_truncated_bag_fails_with_recovery_advice(tmp_path, capsys):
    bag_dir = truncated_bag(tmp_path)
    for argv in commands_on(bag_dir, tmp_path):
        err = expect_failure(capsys, *argv)
        assert "killed_0.mcap" in err and "truncated" in err
        assert "messages on 2 topics" in err and f"v2g bag reindex {bag_dir}" in err


def test_bag_reindex_recovers_truncated_bag(tmp_path, capsys):
    from rosbags.highlevel import AnyReader

    bag_dir = truncated_bag(tmp_path)
    expected = open_bag(bag_dir, require_complete=False).report
    assert 0 < expected.message_count < 800
    assert run_cli("reindex", str(bag_dir)) == 0
    bag = open_bag(bag_dir)
    assert bag.warnings == [] and bag.report.complete
    assert bag.report.message_count == expected.message_count
    assert (bag_dir / "killed_0.mcap.orig").exists()
    with AnyReader([bag_dir]) as reader:
        assert reader.message_count == expected.message_count
    # the recovered messages are the first ones recorded, intact, in order
    slots = [m.log_time for _, _, m in bag.iter_raw(["/grid/state"])]
    assert slots == [1_000_000_000 + 2 * k * 1_000_000 for k in range(len(slots))]
    assert run_cli("reindex", str(bag_dir)) == 0
    assert "nothing to do" in capsys.readouterr().out


def test_bag_corrupt_chunk_is_named_and_others_recovered(tmp_path, capsys):
    bag_dir = tmp_path / "corrupt"
    write_sample_bag(bag_dir, n_slots=400, chunk_size_bytes=16 * 1024, compression="none")
    mcap = bag_dir / "corrupt_0.mcap"
    data = bytearray(mcap.read_bytes())
    middle = len(data) // 2
    data[middle : middle + 64] = bytes(64)  # zero a run of bytes inside a chunk: its CRC fails
    mcap.write_bytes(bytes(data))
    for argv in commands_on(bag_dir, tmp_path):
        err = expect_failure(capsys, *argv)
        assert "corrupt_0.mcap" in err and "damaged" in err and "crc" in err.lower() and "reindex" in err
    result = reindex(bag_dir)
    assert result.rewritten and len(result.damaged) == 1
    recovered = open_bag(bag_dir).report
    assert 700 < recovered.message_count < 800  # every chunk but the damaged one


def test_bag_foreign_mcap_is_refused(tmp_path, capsys):
    from mcap.writer import Writer

    path = tmp_path / "foreign.mcap"
    with open(path, "wb") as stream:
        writer = Writer(stream)
        writer.start(profile="", library="someone else")
        schema = writer.register_schema("Point", "jsonschema", b"{}")
        channel = writer.register_channel("/points", "json", schema)
        writer.add_message(channel, log_time=1, data=b'{"x": 1}', publish_time=1)
        writer.finish()
    for argv in commands_on(path, tmp_path):
        err = expect_failure(capsys, *argv)
        assert "foreign.mcap" in err and "not a rosbag2 bag" in err and "json" in err


@pytest.mark.parametrize("content", [b"", b"hello world, not a bag\n" * 10])
def test_bag_not_mcap_is_refused(tmp_path, capsys, content):
    path = tmp_path / "notes.mcap"
    path.write_bytes(content)
    for argv in commands_on(path, tmp_path):
        assert "not an MCAP file" in expect_failure(capsys, *argv)


def test_bag_sqlite_bag_is_named_as_such(tmp_path, capsys):
    path = tmp_path / "old.db3"
    sqlite3.connect(path).execute("create table topics (id integer)").connection.commit()
    assert "SQLite" in expect_failure(capsys, "info", str(path))
    assert "no such file" in expect_failure(capsys, "info", str(tmp_path / "missing"))


def test_bag_unknown_types_listed_and_exported_from_stored_schema(tmp_path, capsys):
    """A bag from another system: type other_msgs/msg/Reading is nowhere in this workspace."""
    import numpy as np
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    text = "int32 sensor_id\nfloat64[] values_kw\nstring label\n"
    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(text, "other_msgs/msg/Reading"))
    reading = store.types["other_msgs/msg/Reading"]
    from v2g_ros.bag.writer import BagWriter, TopicSpec

    bag_dir = tmp_path / "other"
    with BagWriter(bag_dir) as writer:
        writer.add_topic(TopicSpec("/sensor", "other_msgs/msg/Reading", type_hash=store.hash_rihs01(
            "other_msgs/msg/Reading")), schema_text=text)
        for i in range(3):
            data = store.serialize_cdr(reading(sensor_id=i, values_kw=np.array([i, 2.5 * i]), label=f"s{i}"),
                                       "other_msgs/msg/Reading")
            writer.write("/sensor", bytes(data), log_time_ns=10 + i)
    assert run_cli("info", str(bag_dir)) == 0
    assert "/sensor" in (out := capsys.readouterr().out) and "other_msgs/msg/Reading" in out
    target = tmp_path / "sensor.csv"
    assert run_cli("export", str(bag_dir), "--topic", "/sensor", "-o", str(target), "--arrays", "columns") == 0
    rows = list(csv.DictReader(target.open()))
    assert [r["label"] for r in rows] == ["s0", "s1", "s2"] and float(rows[2]["values_kw.1"]) == 5.0
    err = expect_failure(capsys, "replay", str(bag_dir))
    assert "other_msgs/msg/Reading" in err and "not installed" in err


def test_bag_bringup_record_refuses_an_existing_bag_before_starting_anything(capsys, tmp_path):
    from v2g_ros.commands import bringup

    existing = tmp_path / "day_bag"
    write_sample_bag(existing)
    parser = argparse.ArgumentParser()
    bringup.add_arguments(parser)
    args = parser.parse_args(["--record", str(existing), "--log-dir", str(tmp_path / "logs"), "--domain-id", "0"])
    assert bringup.run(args) == 1
    err = capsys.readouterr().err
    assert f"--record {existing}: exists; the recorder never overwrites a bag" in err and "Traceback" not in err
    assert not (tmp_path / "logs" / "recorder.log").exists()  # no process was started

"""Truncated, corrupt, foreign and non-MCAP input to `v2g bag info|export|replay`: exit status 2,
a message naming the file, the problem and what can be recovered, never a traceback; reindex;
a bag of types this workspace does not know is listed and exported from its stored schemas."""

from __future__ import annotations

import argparse
import csv
import sqlite3

import pytest

pytest.importorskip("v2g_interfaces.msg", reason="v2g_interfaces is not built (scripts/bootstrap)")

from bag_test_support import sample_messages, write_sample_bag  # noqa: E402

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


def chunk_layout(mcap_path):
    """Per chunk of an intact bag, in file order: (chunk start, message index offsets, messages per topic)."""
    from mcap.reader import make_reader
    from mcap.stream_reader import StreamReader, breakup_chunk
    from mcap.records import Chunk, Message

    with open(mcap_path, "rb") as stream:
        summary = make_reader(stream).get_summary()
    topics = {cid: channel.topic for cid, channel in summary.channels.items()}
    chunks = sorted(summary.chunk_indexes, key=lambda index: index.chunk_start_offset)
    with open(mcap_path, "rb") as stream:
        records = [r for r in StreamReader(stream, emit_chunks=True).records if isinstance(r, Chunk)]
    layout = []
    for index, chunk in zip(chunks, records):
        counts: dict[str, int] = {}
        for record in breakup_chunk(chunk):
            if isinstance(record, Message):
                counts[topics[record.channel_id]] = counts.get(topics[record.channel_id], 0) + 1
        layout.append((index.chunk_start_offset, sorted(index.message_index_offsets.values()), counts))
    return layout


def damage_bag(bag_dir):
    """A 400-slot bag (800 messages, uncompressed 16 KiB chunks) damaged in three known places:
    chunk 1's first message index record gets an impossible length, chunk 4's content a wrong
    byte (its CRC fails), chunk 6 loses its opcode. Returns (layout, the two lost chunks)."""
    write_sample_bag(bag_dir, n_slots=400, chunk_size_bytes=16 * 1024, compression="none")
    mcap = next(bag_dir.glob("*.mcap"))
    layout = chunk_layout(mcap)
    data = bytearray(mcap.read_bytes())
    data[layout[1][1][0] + 1 : layout[1][1][0] + 9] = b"\xff" * 8
    middle = (layout[4][0] + layout[5][0]) // 2
    data[middle] ^= 0xFF
    data[layout[6][0]] = 0x00
    mcap.write_bytes(bytes(data))
    return layout, (4, 6)


def expected_counts(layout, lost, last_chunk=None):
    kept = [counts for i, (_, _, counts) in enumerate(layout[:last_chunk]) if i not in lost]
    return {topic: sum(c.get(topic, 0) for c in kept) for topic in ("/grid/state", "/eva_1/ev_states")}


def test_bag_scan_resyncs_after_damaged_records_and_counts_exactly(tmp_path, capsys):
    bag_dir = tmp_path / "damaged"
    layout, lost = damage_bag(bag_dir)
    assert len(layout) > 8
    expected = expected_counts(layout, lost)
    report = open_bag(bag_dir, require_complete=False).report
    assert {t: report.message_counts[c] for c, t in ((c, ch.topic) for c, ch in report.channels.items())} == expected
    assert report.message_count == sum(expected.values()) < 800
    assert report.intact_chunks == len(layout) - 2 and report.chunk_count == len(layout)
    assert [entry.split(" (")[0] for entry in report.damaged_chunks] == [
        f"chunk at byte {layout[i][0]}" for i in lost]
    assert len(report.damaged_records) == 2 and report.footer_seen and not report.complete
    assert f"in {len(layout) - 2} intact chunks" in report.recoverable()
    err = expect_failure(capsys, "info", str(bag_dir))
    assert "damaged: 2 chunks lost" in err and f"{sum(expected.values())} messages on 2 topics" in err
    result = reindex(bag_dir)
    assert result.rewritten and result.message_count == sum(expected.values())
    assert open_bag(bag_dir).report.message_count == sum(expected.values())


def test_bag_scan_resyncs_without_summary(tmp_path):
    """A killed recorder leaves no summary: resync finds the next chunk by its framing alone."""
    bag_dir = tmp_path / "killed"
    layout, lost = damage_bag(bag_dir)
    mcap = next(bag_dir.glob("*.mcap"))
    data = mcap.read_bytes()
    mcap.write_bytes(data[: layout[8][0] + 100])  # cut inside chunk 8
    (bag_dir / "metadata.yaml").unlink()
    report = open_bag(bag_dir, require_complete=False).report
    expected = expected_counts(layout, lost, last_chunk=8)
    assert report.message_count == sum(expected.values())
    assert report.intact_chunks == 6 and len(report.damaged_chunks) == 2
    assert report.truncated_at == layout[8][0] and not report.footer_seen


def test_bag_unparsable_schema_is_named_with_file_and_topic(tmp_path, capsys):
    from rclpy.serialization import serialize_message

    from v2g_ros.bag.writer import BagWriter, TopicSpec

    bag_dir = tmp_path / "bad_schema"
    with BagWriter(bag_dir) as writer:
        writer.add_topic(TopicSpec("/grid/state", "v2g_interfaces/msg/GridState", type_hash="RIHS01_" + "0" * 64),
                         schema_text="int32 timeslot\nfloat64[ grid_load_history_kw\n")
        writer.write("/grid/state", serialize_message(sample_messages(1)[0][2]), log_time_ns=10)
    assert run_cli("info", str(bag_dir)) == 0  # listing needs no decoding
    capsys.readouterr()
    for argv in (("export", str(bag_dir), "--topic", "/grid/state", "-o", str(tmp_path / "o.csv")),
                 ("replay", str(bag_dir), "--lockstep", "--wait-for", "/grid/state")):
        err = expect_failure(capsys, *argv)
        assert len(err.strip().splitlines()) == 1
        assert ("bad_schema_0.mcap: topic /grid/state: the stored schema of v2g_interfaces/msg/GridState does not "
                "parse as a ROS 2 message definition (cannot parse at character") in err
        assert "float64[ grid_load_history_kw" in err


def mismatched_bag(bag_dir):
    """/grid/state as GridState: 5 real messages, one cut short and one written with another
    definition of GridState (what a bag of an older interface version holds)."""
    from rclpy.serialization import serialize_message
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    from v2g_ros.bag.writer import BagWriter, TopicSpec

    old_text = "int32 timeslot\nstring note\n"
    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(old_text, "old_msgs/msg/GridState"))
    old = store.serialize_cdr(store.types["old_msgs/msg/GridState"](timeslot=7, note="x" * 40), "old_msgs/msg/GridState")
    grids = [m for topic, _, m in sample_messages(5) if topic == "/grid/state"]
    payloads = [serialize_message(m) for m in grids]
    payloads.insert(2, payloads[0][:30])
    payloads.append(bytes(old))
    with BagWriter(bag_dir) as writer:
        writer.add_topic(TopicSpec("/grid/state", "v2g_interfaces/msg/GridState"))
        for i, data in enumerate(payloads):
            writer.write("/grid/state", data, log_time_ns=1_000 + i)
    return len(payloads)


def test_bag_replay_refuses_messages_that_do_not_decode_as_the_installed_type(tmp_path, capsys):
    bag_dir = tmp_path / "mismatch"
    total = mismatched_bag(bag_dir)
    err = expect_failure(capsys, "replay", str(bag_dir))
    assert "mismatch_0.mcap: messages that do not decode as the installed type: topic /grid/state: 2 of 7" in err
    assert "first at log time 1002 ns" in err and "--skip-undecodable" in err
    from v2g_ros.bag.player import PlaySettings, playable_items

    items, skipped = playable_items(open_bag(bag_dir), PlaySettings(skip_undecodable=True))
    assert skipped == {"/grid/state": 2} and len(items) == total - 2
    assert [item.log_time_ns for item in items] == [1000, 1001, 1003, 1004, 1005]


def test_bag_messages_whose_channel_record_was_lost_are_counted_apart(tmp_path, capsys):
    """The writer puts schema and channel records in the chunk of their first message: a damaged
    first chunk of a killed recording takes them along, and the later messages name unknown channels."""
    bag_dir = tmp_path / "orphans"
    write_sample_bag(bag_dir, n_slots=400, chunk_size_bytes=16 * 1024, compression="none")
    mcap = bag_dir / "orphans_0.mcap"
    layout = chunk_layout(mcap)
    data = bytearray(mcap.read_bytes())
    data[layout[0][0] + 200] ^= 0xFF
    mcap.write_bytes(bytes(data[: layout[8][0] + 100]))
    (bag_dir / "metadata.yaml").unlink()
    orphans = sum(sum(counts.values()) for _, _, counts in layout[1:8])
    err = expect_failure(capsys, "info", str(bag_dir))
    assert (f"Recoverable: 0 messages on 0 topics in 7 intact chunks are readable between log times "
            f"{1_000_000_000 + 1_000_000 * sum(layout[0][2].values())}") in err
    assert f"{orphans} more messages are on channels whose channel record was lost with the damage" in err
    before = mcap.read_bytes()
    err = expect_failure(capsys, "reindex", str(bag_dir))
    assert f"the channel records of all {orphans} readable messages were lost" in err
    assert mcap.read_bytes() == before and not (bag_dir / "orphans_0.mcap.orig").exists()


def test_bag_export_names_file_topic_and_message_that_does_not_decode(tmp_path, capsys):
    bag_dir = tmp_path / "mismatch"
    mismatched_bag(bag_dir)
    err = expect_failure(capsys, "export", str(bag_dir), "--topic", "/grid/state", "-o", str(tmp_path / "g.csv"))
    assert "mismatch_0.mcap: topic /grid/state, message at log time 1002 ns: v2g_interfaces/msg/GridState: payload" in err
    assert not (tmp_path / "g.csv").exists()

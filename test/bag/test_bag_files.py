"""Bags written by v2g_ros.bag.writer, read back with mcap's ROS 2 decoder, rosbags' AnyReader
and our reader; schema text, metadata.yaml, export to CSV, overwrite refusal."""

from __future__ import annotations

import csv
import json

import pytest
import yaml

pytest.importorskip("v2g_interfaces.msg", reason="v2g_interfaces is not built (scripts/bootstrap)")

from bag_test_support import write_sample_bag  # noqa: E402

from v2g_ros.bag.export import export_topic_csv  # noqa: E402
from v2g_ros.bag.reader import decode_cdr, open_bag  # noqa: E402
from v2g_ros.bag.schema import DEFINITION_SEPARATOR, MessageDefinitionLibrary, repo_msg_dir  # noqa: E402
from v2g_ros.bag.writer import BagExistsError, BagWriter  # noqa: E402


def test_bag_schema_text_is_rosbag2_concatenation():
    library = MessageDefinitionLibrary()
    # v2g_interfaces has no nested types (EvStateArray is arrays of primitives): std_msgs' nests twice.
    std_msg_dir = library.msg_path("std_msgs/msg/Float64MultiArray").parent
    own, layout, dimension = ((std_msg_dir / f"{name}.msg").read_text()
                              for name in ("Float64MultiArray", "MultiArrayLayout", "MultiArrayDimension"))
    assert library.full_text("std_msgs/msg/Float64MultiArray") == (
        own + "\n" + DEFINITION_SEPARATOR + "MSG: std_msgs/MultiArrayLayout\n" + layout
        + "\n" + DEFINITION_SEPARATOR + "MSG: std_msgs/MultiArrayDimension\n" + dimension)
    # a type without dependencies is its file verbatim
    assert library.full_text("v2g_interfaces/GridState") == (repo_msg_dir() / "GridState.msg").read_text()
    assert library.full_text("v2g_interfaces/EvStateArray") == (repo_msg_dir() / "EvStateArray.msg").read_text()


def test_bag_written_bag_is_rosbag2_mcap(tmp_path):
    from mcap.reader import make_reader

    bag_dir = tmp_path / "day"
    write_sample_bag(bag_dir, n_slots=4)
    assert sorted(p.name for p in bag_dir.iterdir()) == ["day_0.mcap", "metadata.yaml"]
    with open(bag_dir / "day_0.mcap", "rb") as stream:
        reader = make_reader(stream)
        header, summary = reader.get_header(), reader.get_summary()
    assert header.profile == "ros2"
    assert {s.name: s.encoding for s in summary.schemas.values()} == {
        "v2g_interfaces/msg/GridState": "ros2msg", "v2g_interfaces/msg/EvStateArray": "ros2msg"}
    library = MessageDefinitionLibrary()
    for schema in summary.schemas.values():
        assert schema.data.decode() == library.full_text(schema.name)
    for channel in summary.channels.values():
        assert channel.message_encoding == "cdr"
        assert set(channel.metadata) == {"offered_qos_profiles", "topic_type_hash"}
        assert channel.metadata["topic_type_hash"].startswith("RIHS01_")
    assert summary.statistics.message_count == 8
    info = yaml.safe_load((bag_dir / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9 and info["storage_identifier"] == "mcap"
    assert info["relative_file_paths"] == ["day_0.mcap"] and info["message_count"] == 8
    assert info["starting_time"]["nanoseconds_since_epoch"] == 1_000_000_000
    assert info["duration"]["nanoseconds"] == 7_000_000
    assert {t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]} == {
        "/grid/state": 4, "/eva_1/ev_states": 4}


def test_bag_mcap_ros2_decoder_reads_every_message(tmp_path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    bag_dir = tmp_path / "day"
    published = write_sample_bag(bag_dir, n_slots=6)
    with open(bag_dir / "day_0.mcap", "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        decoded = [(channel.topic, ros_msg) for _, channel, _, ros_msg in reader.iter_decoded_messages()]
    assert len(decoded) == len(published)
    for (topic, ros_msg), (published_topic, _, message) in zip(decoded, published):
        assert topic == published_topic and ros_msg.timeslot == message.timeslot
    assert list(decoded[2][1].grid_load_history_kw) == [float(1 + i) for i in range(24)]
    assert decoded[3][1].soc[2] == 0.5 and decoded[3][1].ev_id[1] == 101


def test_bag_rosbags_anyreader_reads_every_message(tmp_path):
    from rosbags.highlevel import AnyReader

    bag_dir = tmp_path / "day"
    published = write_sample_bag(bag_dir, n_slots=6)
    with AnyReader([bag_dir]) as reader:  # opens through metadata.yaml; checks every type hash
        assert reader.message_count == len(published)
        rows = [(c.topic, decode_cdr(reader.typestore, raw, c.msgtype)) for c, _, raw in reader.messages()]
    assert [topic for topic, _ in rows] == [topic for topic, _, _ in published]
    assert rows[4][1].base_load_kw == 1502.0 and list(rows[4][1].eva_power_budget_kw) == [20.0, 20.0]
    assert list(rows[5][1].plugged_in) == [False, True, False]


def test_bag_refuses_to_overwrite(tmp_path):
    bag_dir = tmp_path / "day"
    write_sample_bag(bag_dir, n_slots=1)
    before = (bag_dir / "day_0.mcap").read_bytes()
    with pytest.raises(BagExistsError, match="never overwritten"):
        BagWriter(bag_dir).open()
    (tmp_path / "empty_dir").mkdir()
    with pytest.raises(BagExistsError):
        BagWriter(tmp_path / "empty_dir").open()
    assert (bag_dir / "day_0.mcap").read_bytes() == before


def test_bag_open_reports_topics_counts_and_times(tmp_path):
    bag_dir = tmp_path / "day"
    write_sample_bag(bag_dir, n_slots=3)
    bag = open_bag(bag_dir)
    assert bag.warnings == []
    assert [(t.name, t.type_name, t.message_count) for t in bag.topics] == [
        ("/grid/state", "v2g_interfaces/msg/GridState", 3), ("/eva_1/ev_states", "v2g_interfaces/msg/EvStateArray", 3)]
    assert (bag.report.start_ns, bag.report.end_ns) == (1_000_000_000, 1_005_000_000)
    assert open_bag(bag_dir / "day_0.mcap").report.message_count == 6  # the file itself works too


def test_bag_export_csv_json_arrays(tmp_path):
    bag_dir = tmp_path / "day"
    write_sample_bag(bag_dir, n_slots=3)
    out = tmp_path / "grid.csv"
    assert export_topic_csv(open_bag(bag_dir), "/grid/state", out) == 3
    rows = list(csv.DictReader(out.open()))
    assert rows[1]["log_time_ns"] == str(1_000_000_000 + 2 * 1_000_000)
    assert float(rows[1]["base_load_kw"]) == 1501.0 and rows[1]["sender"] == "dso_grid"
    assert json.loads(rows[2]["grid_load_history_kw"])[23] == 25.0
    assert json.loads(rows[2]["eva_power_budget_kw"]) == [20.0, 20.0]
    with pytest.raises(Exception, match="exists already"):
        export_topic_csv(open_bag(bag_dir), "/grid/state", out)


def test_bag_export_csv_index_columns_for_arrays(tmp_path):
    bag_dir = tmp_path / "day"
    write_sample_bag(bag_dir, n_slots=2)
    out = tmp_path / "states.csv"
    export_topic_csv(open_bag(bag_dir), "/eva_1/ev_states", out, arrays="columns")
    rows = list(csv.DictReader(out.open()))
    assert len(rows) == 2
    assert rows[0]["ev_id.2"] == "102" and float(rows[0]["soc.1"]) == 0.375
    assert rows[1]["plugged_in.1"] == "True" and not any("__msgtype__" in column for column in rows[0])

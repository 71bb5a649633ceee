"""Node parameters are declared with a ParameterDescriptor (type, description, range) that matches
what --help lists, and a bad value fails with one line naming the parameter and the rule."""

from __future__ import annotations

import pytest

pytest.importorskip("rclpy")

from rcl_interfaces.msg import ParameterType  # noqa: E402

from v2g_ros.graph.entry import NodeParameter, lean_node_options, parse_node_args  # noqa: E402

EVA_ID = NodeParameter("eva_id", 0, "index of the EVA", minimum=0)
TIMEOUT = NodeParameter("slot_timeout_s", 40.0, "longest wait, s")
POSITIVE_WAIT = NodeParameter("ev_timeout_s", 5.0, "wait, s", minimum=0.0, above_minimum=True)
PACING = NodeParameter("slot_period_s", 0.0, "pacing, s", minimum=0.0)


def declared(parameter: NodeParameter, override: str | None):
    """parameter.declare on a node started with `-p name:=override` (None: no override)."""
    import rclpy
    from rclpy.node import Node

    args = ["test", "--ros-args"] + (["-p", f"{parameter.name}:={override}"] if override is not None else [])
    context = rclpy.Context()
    rclpy.init(args=args, context=context)
    try:
        node = Node("parameter_test", context=context, **lean_node_options())
        try:
            return parameter.declare(node)
        finally:
            node.destroy_node()
    finally:
        context.try_shutdown()


def test_descriptor_carries_type_description_and_range():
    descriptor = EVA_ID.descriptor()
    assert descriptor.type == ParameterType.PARAMETER_INTEGER and descriptor.description == "index of the EVA"
    assert descriptor.integer_range[0].from_value == 0
    assert TIMEOUT.descriptor().type == ParameterType.PARAMETER_DOUBLE and not TIMEOUT.descriptor().integer_range
    assert NodeParameter("ev_ids", [-1], "ids").descriptor().type == ParameterType.PARAMETER_INTEGER_ARRAY


def test_declare_returns_the_override_or_the_default():
    assert declared(EVA_ID, "3") == 3
    assert declared(EVA_ID, None) == 0
    assert declared(TIMEOUT, "2.5") == 2.5


@pytest.mark.parametrize("parameter, value, rule", [(EVA_ID, "-1", "must be an integer >= 0"),
                                                    (TIMEOUT, "abc", "must be a double")])
def test_a_bad_value_names_the_parameter_and_the_rule(parameter, value, rule):
    with pytest.raises(ValueError, match=f"parameter {parameter.name}: {rule}"):
        declared(parameter, value)


def test_help_lists_type_range_and_default(capsys):
    with pytest.raises(SystemExit):
        parse_node_args(["--help"], "a node", (EVA_ID, TIMEOUT, POSITIVE_WAIT, PACING), prog="node")
    out = capsys.readouterr().out
    assert "index of the EVA (integer, >= 0, default: 0)" in out
    assert "longest wait, s (double, default: 40.0)" in out
    assert "wait, s (double, > 0.0, default: 5.0)" in out
    assert "pacing, s (double, >= 0.0, default: 0.0)" in out


def test_a_double_range_is_a_floating_point_range_from_the_minimum_up():
    for parameter in (POSITIVE_WAIT, PACING):
        (interval,) = parameter.descriptor().floating_point_range
        assert (interval.from_value, interval.to_value, interval.step) == (0.0, float("inf"), 0.0)
        assert not parameter.descriptor().integer_range
    assert not TIMEOUT.descriptor().floating_point_range


def test_a_double_range_accepts_its_minimum_unless_the_value_must_exceed_it():
    assert declared(PACING, "0.0") == 0.0
    assert declared(POSITIVE_WAIT, "0.25") == 0.25
    with pytest.raises(ValueError, match=r"parameter ev_timeout_s: must be a double > 0.0 \(got 0.0\)"):
        declared(POSITIVE_WAIT, "0.0")
    with pytest.raises(ValueError, match=r"parameter ev_timeout_s: must be a double > 0.0 \("):
        declared(POSITIVE_WAIT, "-1.0")
    with pytest.raises(ValueError, match=r"parameter slot_period_s: must be a double >= 0.0 \("):
        declared(PACING, "-0.5")


@pytest.mark.parametrize("executable", ["dso_grid", "pos_allocator"])
def test_every_timeout_of_the_nodes_must_be_positive(executable):
    import subprocess
    import sys

    help_text = subprocess.run([sys.executable, "-m", "v2g_ros.nodes", executable, "--help"], capture_output=True,
                               text=True, check=True).stdout
    lines = [line.split() for line in help_text.splitlines() if "_timeout_s " in line]
    timeouts = {words[0] for words in lines if "(double," in words and words[words.index("(double,") + 1] == ">"}
    expected = {"slot_timeout_s", "ev_timeout_s", "agent_timeout_s", "pos_round_timeout_s", "startup_timeout_s"}
    assert timeouts == expected and len(lines) == len(expected)

"""Node parameters are declared with a ParameterDescriptor (type, description, range) that matches
what --help lists, and a bad value fails with one line naming the parameter and the rule."""

from __future__ import annotations

import pytest

pytest.importorskip("rclpy")

from rcl_interfaces.msg import ParameterType  # noqa: E402

from v2g_ros.graph.entry import NodeParameter, lean_node_options, parse_node_args  # noqa: E402

EVA_ID = NodeParameter("eva_id", 0, "index of the EVA", minimum=0)
TIMEOUT = NodeParameter("slot_timeout_s", 40.0, "longest wait, s")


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
        parse_node_args(["--help"], "a node", (EVA_ID, TIMEOUT), prog="node")
    out = capsys.readouterr().out
    assert "index of the EVA (integer, >= 0, default: 0)" in out
    assert "longest wait, s (double, default: 40.0)" in out

"""Shared entry helpers for the v2g_ros node executables (the spinning is graph/run.py's).

- `parse_node_args` splits the command line the ROS way: everything after `--ros-args` (up to a
  lone `--`) is for rclpy (`-p name:=value`, `-r from:=to`, `--params-file f.yaml`, ...), the rest
  is for the node's own argparse options. `--help` works anywhere, also inside the ROS section,
  and lists the node's ROS parameters.
- `lean_node_options` gives the rclpy Node keyword arguments for hosting hundreds of nodes in one
  process (no parameter services, no rosout publisher, no type-description service).
- `stoppable_node` runs one node in its own process (the recorder, the trainer): rclpy without its
  signal handlers, SIGINT / SIGTERM only set a stop flag, so the caller's loop ends and its cleanup
  (closing a bag) runs before the node and rclpy shut down.
"""

from __future__ import annotations

import argparse
import ast
import math
import sys
import textwrap
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

HELP_FLAGS = ("-h", "--help")
HELP_WIDTH = 100
# Parameter every rclpy node reads from its overrides: False skips the ~/get_type_description service.
START_TYPE_DESCRIPTION_SERVICE_PARAM = "start_type_description_service"


INT64_MAX = 2**63 - 1  # the top of a ROS integer parameter's range


@dataclass(frozen=True)
class NodeParameter:
    """A ROS parameter a node declares, listed in its --help. Its type is its default's; minimum
    (integers and doubles) is the lowest value the node accepts, or the bound every value must
    exceed when above_minimum (a timeout > 0 s: ROS ranges include their ends, so the node checks
    that itself)."""

    name: str
    default: Any
    description: str
    minimum: int | float | None = None
    above_minimum: bool = False

    def bound(self) -> str:
        """The range in words: ">= 0", "> 0.0"; "" without a minimum."""
        if self.minimum is None:
            return ""
        return f"{'>' if self.above_minimum else '>='} {self.minimum}"

    def rule(self) -> str:
        """The accepted values in words: "a double > 0.0", "an integer >= 0"."""
        kind = self.type_name()
        return f"{'an' if kind[0] in 'aeiou' else 'a'} {kind}" + (f" {self.bound()}" if self.bound() else "")

    def type_name(self) -> str:
        if isinstance(self.default, bool):
            return "bool"
        if isinstance(self.default, (list, tuple)):
            return "integer array"
        return {int: "integer", float: "double", str: "string"}[type(self.default)]

    def descriptor(self):
        """The rcl_interfaces ParameterDescriptor: type, description and range (what --help says)."""
        from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType

        kinds = {"bool": ParameterType.PARAMETER_BOOL, "integer": ParameterType.PARAMETER_INTEGER,
                 "double": ParameterType.PARAMETER_DOUBLE, "string": ParameterType.PARAMETER_STRING,
                 "integer array": ParameterType.PARAMETER_INTEGER_ARRAY}
        descriptor = ParameterDescriptor(name=self.name, type=kinds[self.type_name()], description=self.description)
        if self.minimum is None:
            return descriptor
        if descriptor.type == ParameterType.PARAMETER_INTEGER:
            lowest = self.minimum + 1 if self.above_minimum else self.minimum
            descriptor.integer_range = [IntegerRange(from_value=lowest, to_value=INT64_MAX, step=1)]
        elif descriptor.type == ParameterType.PARAMETER_DOUBLE:  # step 0: any value in the range
            descriptor.floating_point_range = [FloatingPointRange(from_value=float(self.minimum), to_value=math.inf,
                                                                  step=0.0)]
        return descriptor

    def declare(self, node) -> Any:
        """Declare on node with its descriptor; the value (a -p override or the default).
        A value of the wrong type or outside the range raises ValueError naming the parameter."""
        from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException

        try:
            value = node.declare_parameter(self.name, self.default, self.descriptor()).value
        except (InvalidParameterTypeException, InvalidParameterValueException) as error:
            raise ValueError(f"parameter {self.name}: must be {self.rule()} ({error})") from None
        if self.above_minimum and self.minimum is not None and not value > self.minimum:
            raise ValueError(f"parameter {self.name}: must be {self.rule()} (got {value})")
        return value


@dataclass
class NodeArgs:
    """The result of `parse_node_args`."""

    options: argparse.Namespace  # the node's own (non-ROS) options
    ros_args: list[str] = field(default_factory=list)  # full argv for rclpy.init(args=...)


def _strip_ros_args(argv: list[str]) -> tuple[list[str], bool]:
    """(argv without the ROS section, whether a help flag stood inside the ROS section)."""
    from rclpy._rclpy_pybind11 import UnknownROSArgsError
    from rclpy.utilities import remove_ros_args

    try:
        return list(remove_ros_args(argv)), False
    except UnknownROSArgsError as error:
        unknown = ast.literal_eval(error.args[0])
        if unknown and all(arg in HELP_FLAGS for arg in unknown):
            without_help = [arg for arg in argv if arg not in HELP_FLAGS]
            return list(remove_ros_args(without_help)), True
        raise SystemExit(
            f"{argv[0]}: unknown ROS argument(s) {unknown} after --ros-args; "
            "ROS arguments are -p name:=value, -r from:=to, --params-file FILE, --log-level LEVEL; "
            "end the ROS section with `--` before the node's own options"
        ) from None


def _parameter_epilog(parameters: Sequence[NodeParameter]) -> str:
    lines = ["ROS parameters (set with --ros-args -p name:=value or --params-file FILE):"]
    if not parameters:
        lines.append("  (none)")
    width = max((len(p.name) for p in parameters), default=0)
    for parameter in parameters:
        bound = f", {parameter.bound()}" if parameter.bound() else ""
        lines.append(f"  {parameter.name:<{width}}  {parameter.description} ({parameter.type_name()}{bound}, "
                     f"default: {parameter.default!r})")
    lines += [
        "",
        "ROS arguments follow --ros-args: -p name:=value, -r from:=to (remap), --params-file FILE,",
        "--log-level LEVEL; a lone -- ends them.",
    ]
    return "\n".join(lines)


def parse_node_args(
    argv: Sequence[str] | None,
    description: str,
    parameters: Sequence[NodeParameter] = (),
    prog: str | None = None,
    add_options: Callable[[argparse.ArgumentParser], None] | None = None,
) -> NodeArgs:
    """Parse a node's command line.

    argv: the arguments after the program name, as for argparse (None: sys.argv[1:]). `add_options`
    may add the node's own argparse options. --help prints the description, the options and the
    ROS `parameters`, then exits 0 (SystemExit, as argparse does). The returned ros_args (program
    name first) go to rclpy.init(args=...).
    """
    program = prog or Path(sys.argv[0]).name or "node"
    full_argv = [program, *(sys.argv[1:] if argv is None else argv)]
    user_argv, help_in_ros_section = _strip_ros_args(full_argv)
    parser = argparse.ArgumentParser(
        prog=program,
        description="\n\n".join(textwrap.fill(paragraph, width=HELP_WIDTH) for paragraph in description.split("\n\n")),
        epilog=_parameter_epilog(parameters),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    if add_options is not None:
        add_options(parser)
    if help_in_ros_section:
        parser.print_help()
        raise SystemExit(0)
    options = parser.parse_args(user_argv[1:])
    return NodeArgs(options=options, ros_args=full_argv)


def lean_node_options(parameter_overrides: Iterable[Any] = ()) -> dict[str, Any]:
    """Keyword arguments for rclpy.node.Node that keep a node cheap when hundreds share a process.

    parameter_overrides: rclpy Parameter objects (they win over --ros-args values; command-line
    -p values still reach the node through the global arguments and declare_parameter).
    """
    from rclpy.parameter import Parameter

    overrides = [Parameter(START_TYPE_DESCRIPTION_SERVICE_PARAM, Parameter.Type.BOOL, False)]
    overrides += [p for p in parameter_overrides if p.name != START_TYPE_DESCRIPTION_SERVICE_PARAM]
    return {
        "start_parameter_services": False,
        "enable_rosout": False,
        "parameter_overrides": overrides,
    }


@dataclass
class StopRequest:
    """Set by SIGINT / SIGTERM inside `stoppable_node`."""

    requested: bool = False


@contextmanager
def stoppable_node(node_name: str, ros_args: list[str] | None = None) -> Iterator[tuple[Any, Any, StopRequest]]:
    """(node, EventsExecutor, stop request) for one node in this process; spin while not
    stop.requested. On the way out the executor, the node and rclpy shut down and the previous
    signal handlers come back."""
    import signal

    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.signals import SignalHandlerOptions

    stop = StopRequest()

    def request_stop(_signum, _frame) -> None:
        stop.requested = True

    rclpy.init(args=ros_args, signal_handler_options=SignalHandlerOptions.NO)
    previous = {sig: signal.signal(sig, request_stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    node = rclpy.create_node(node_name, start_parameter_services=False)
    executor = EventsExecutor()
    executor.add_node(node)
    try:
        yield node, executor, stop
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
        for sig, handler in previous.items():
            signal.signal(sig, handler)

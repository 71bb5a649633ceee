"""The `v2g` command: one entry point for simulating, evaluating, training and running v2g_ros.

Each subcommand lives in v2g_ros/commands/<name>.py, which exposes `add_arguments(parser)`,
`run(args) -> int` and a docstring whose first line is the subcommand's one-line help. Modules are
imported only when their subcommand runs (or for --help), so `v2g simulate` does not pay for torch
or rclpy imports it does not need.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from v2g_ros import __version__

SUBCOMMANDS = ("simulate", "evaluate", "train", "heldout", "bringup", "bag", "keys")  # v2g_ros/commands/<name>.py each

DESCRIPTION = """\
v2g_ros reproduces MHVCS, a hierarchical vehicle-to-grid coordination of EV aggregators (EVAs):
the EVAs choose their aggregate power with multi-agent constrained policy optimisation (MACPO),
a Proof-of-Stake-inspired allocator splits it over the EVs, and battery SOC/SOP/SOH models keep
every EV within its limits. It runs in process (vectorised days) or as a ROS 2 graph."""

EPILOG = """\
Run `v2g <subcommand> --help` for the options of one subcommand.
The ROS 2 nodes are separate executables: `ros2 run v2g_ros <node> --help` (or `<node> --help`
with scripts/env), nodes: dso_grid eva_agent pos_allocator ev_battery trainer recorder player
ocpp_gateway ocpp_station_sim."""


def _module_name(subcommand: str) -> str:
    return f"v2g_ros.commands.{subcommand}"


def _one_line_help(module) -> str:
    doc = (module.__doc__ or "").strip()
    return doc.splitlines()[0] if doc else ""


def _add_placeholder(subparsers, subcommand: str, why: str) -> None:
    subparsers.add_parser(subcommand, help=why, add_help=False).add_argument("rest", nargs=argparse.REMAINDER)


def _add_subcommand(subparsers, subcommand: str, listing_all: bool) -> None:
    """Add `subcommand` from its module.

    When listing every subcommand (`v2g --help`), a module that fails to import is listed with its
    error instead of breaking the help of the others; run on its own, the error propagates.
    """
    try:
        module = importlib.import_module(_module_name(subcommand))
    except Exception as error:
        if not listing_all:
            raise
        _add_placeholder(subparsers, subcommand, f"(cannot be loaded: {type(error).__name__}: {error})")
        return
    subparser = subparsers.add_parser(
        subcommand,
        help=_one_line_help(module),
        description=(module.__doc__ or "").strip(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    module.add_arguments(subparser)
    subparser.set_defaults(run=module.run)


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The `v2g` parser; with `only`, just that subcommand's module is imported and added."""
    parser = argparse.ArgumentParser(
        prog="v2g",
        description=DESCRIPTION,
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"v2g_ros {__version__}")
    subparsers = parser.add_subparsers(dest="subcommand", metavar="SUBCOMMAND", required=True)
    for subcommand in [only] if only else SUBCOMMANDS:
        _add_subcommand(subparsers, subcommand, listing_all=only is None)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args_list = list(sys.argv[1:] if argv is None else argv)
    chosen = next((arg for arg in args_list if not arg.startswith("-")), None)
    # Import only the module of the subcommand asked for; all of them for `v2g --help` and errors.
    parser = build_parser(only=chosen if chosen in SUBCOMMANDS else None)
    args = parser.parse_args(args_list)
    return int(args.run(args))


if __name__ == "__main__":
    sys.exit(main())

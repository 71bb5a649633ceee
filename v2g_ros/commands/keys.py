"""Make the graph's key set: Ed25519 keys of every node, per-EV MAC keys (docs/security.md).

  v2g keys init DIR [--config C] [--seed S]    a fresh key set for the day's graph into DIR
  v2g keys sros2 DIR [--config C] [--domain-id D]   SROS2 governance and per-process permissions XML

DIR gets public_keys.json (every node's public key, each EVA's enrolled EVs) and private/ (one
file per node, mode 0600). Give the nodes the directory (`-p keys:=DIR`, or `v2g bringup --keys
DIR`); a deployment copies public_keys.json and each host's own private files. `v2g bringup`
makes a fresh key set per run in its log dir unless given one.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from v2g_ros.core.errors import ConfigError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="keys_command", required=True, metavar="{init,sros2}")
    init = sub.add_parser("init", help="write a fresh key set for the graph of a config's day")
    init.add_argument("directory", type=Path, help="directory for the key set (must not hold one)")
    init.add_argument("--config", default="", help="scenario YAML (default: config/scenario_default.yaml)")
    init.add_argument("--seed", type=int, default=-1, help="day seed (default: the config's seed)")
    sros2 = sub.add_parser("sros2", help="write SROS2 governance and per-process permissions (DDS-Security, full ROS)")
    sros2.add_argument("directory", type=Path, help="directory for governance.xml and <process>/permissions.xml")
    sros2.add_argument("--config", default="", help="scenario YAML (default: config/scenario_default.yaml)")
    sros2.add_argument("--domain-id", type=int, default=None, help="the ROS domain (default: any)")


def run(args: argparse.Namespace) -> int:
    from v2g_ros.core.config import load_config

    if args.keys_command == "sros2":
        from v2g_ros.graph.sros2 import write_policy

        try:
            written = write_policy(args.directory, load_config(args.config or None).n_eva, args.domain_id)
        except ConfigError as error:
            print(f"v2g keys: {error}", file=sys.stderr)
            return 2
        print(f"v2g keys: {len(written)} SROS2 policy files in {args.directory} (sign them with the keystore's "
              "permissions CA: docs/security.md)")
        return 0
    from v2g_ros.core.days import build_day
    from v2g_ros.graph.signing import make_key_set

    try:
        config = load_config(args.config or None)
        day = build_day(config, args.seed if args.seed >= 0 else config.seed)
        directory = make_key_set(args.directory, day)
    except ConfigError as error:
        print(f"v2g keys: {error}", file=sys.stderr)
        return 2
    n_ev = day.scenario.fleet.ev_id.size
    print(f"v2g keys: key set for {day.n_eva} EVAs and {n_ev} EVs in {directory} (private keys in "
          f"{directory / 'private'}, mode 0600)")
    return 0

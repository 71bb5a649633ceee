"""Benchmark of the graph's transports: discovery time, step latency and discovery traffic per
transport setting, on one host and on namespaced hosts (graph/netns.py: the DSO and the agents on
host "control", each EVA's allocator and EV host on host "site_<g>", veth links on a bridge).

Placements and settings (graph/transport.py): single host with localhost and with a discovery
server on 127.0.0.1; namespaced hosts with network (unicast initial peers) and with a discovery
server on host control. Every host runs `v2g bringup` (with --plan/--host when namespaced).

Discovery time: from starting the bringups to the DSO opening slot 0 (every process started,
discovered its peers and reported; a probe node on host control sees the opening). A step is one
slot, opening to opening (bench_graph.py). Traffic: the packets and bytes every host sent over its
link (its bridge port's counters), until slot 0 opened (discovery, with the first ledgers) and over
the whole day; on one host the traffic stays on the machine's loopback, shared with everything else
on it, and is not counted. Policy: uncontrolled (no checkpoint import: the start-up is discovery).

    scripts/env python bench/bench_multihost.py [--cases 509,10000b] [--settings single-localhost,...]

Needs root and `ip` for the namespaced settings (skipped with the reason otherwise).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

from bench_graph import CASES, _config  # noqa: E402

from v2g_ros.graph import launch, netns, transport  # noqa: E402
from v2g_ros.graph.probe import GraphProbe  # noqa: E402

SETTINGS = ("single-localhost", "single-discovery-server", "namespaced-network", "namespaced-discovery-server")
COMMAND = "scripts/env python bench/bench_multihost.py --cases {case} --settings {setting}"
DAY_TIMEOUT_S = 1800.0
BRINGUP = [sys.executable, "-m", netns.BRINGUP_MODULE]


def _links_sent(lab) -> tuple[int, int]:
    counters = [lab.link_counters(host) for host in lab.host_names]
    return sum(c["sent_packets"] for c in counters), sum(c["sent_bytes"] for c in counters)


def run_case(case: str, setting: str) -> dict:
    eva_sizes, batched, parameters = CASES[case]
    n_eva = len(eva_sizes)
    work = Path(tempfile.mkdtemp(prefix=f"bench_multihost_{case}_{setting}_"))
    params_file = work / "nodes.yaml"
    params_file.write_text(yaml.safe_dump({"/**": {"ros__parameters": parameters}}))
    domain_id = launch.claim_domain_id()
    options = ["--config", str(_config(work, eva_sizes)), "--policy", "uncontrolled", "--params-file", str(params_file),
               "--day-timeout-s", str(DAY_TIMEOUT_S), *(["--batched"] if batched else [])]
    placement, kind = setting.split("-", 1)
    lab = None
    bringups: dict[str, subprocess.Popen] = {}
    probe = None
    result = {"case": case, "setting": setting, "n_ev": sum(eva_sizes), "batched": batched, "error": None,
              "logs": str(work), "load_average": os.getloadavg()[0]}
    try:
        if placement == "namespaced":
            lab = netns.LabNetwork(["control", *(f"site_{g}" for g in range(n_eva))]).create()
            plan_path = work / "plan.yaml"
            plan_path.write_text(yaml.safe_dump(lab.graph_plan(kind, domain_id, n_eva)))
            control = lab.addresses["control"]
            probe_setting = (transport.Transport(kind, control, tuple(lab.addresses.values())) if kind == transport.NETWORK
                             else transport.Transport(kind, control, servers=(f"{control}:{transport.DEFAULT_SERVER_PORT}",)))
            probe = GraphProbe(domain_id, setting=probe_setting, command_prefix=tuple(lab.host_command("control", [])))
            started = time.monotonic()
            bringups = lab.start_bringups(plan_path, options, work / "hosts")
        else:
            probe_setting = transport.Transport(kind, servers=(f"{transport.LOOPBACK_ADDRESS}:{transport.DEFAULT_SERVER_PORT}",)
                                                if kind == transport.DISCOVERY_SERVER else ())
            probe = GraphProbe(domain_id, setting=probe_setting)
            started = time.monotonic()
            with open(work / "bringup.log", "w") as log:
                argv = [*BRINGUP, "--transport", kind, "--domain-id", str(domain_id), "--log-dir", str(work / "logs"),
                        *options]
                bringups["single"] = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        at_open = None
        while any(p.poll() is None for p in bringups.values()) and time.monotonic() - started < DAY_TIMEOUT_S:
            probe.spin_once(0.2)
            if lab is not None and at_open is None and probe.open_slot >= 0:
                at_open = _links_sent(lab)
        codes = {host: p.poll() for host, p in bringups.items()}
        if any(code != 0 for code in codes.values()):
            result["error"] = f"bringup exit codes {codes}"
        opened = [probe.opened_at[k] for k in sorted(probe.opened_at)]
        steps_ms = np.diff(opened) * 1000.0 if len(opened) > 1 else np.array([np.nan])
        result.update(discovery_s=(opened[0] - started) if opened else float("nan"),
                      step_median_ms=float(np.median(steps_ms)), step_p95_ms=float(np.percentile(steps_ms, 95)))
        if lab is not None:
            day = _links_sent(lab)
            at_open = at_open or (float("nan"), float("nan"))
            result.update(startup_packets=at_open[0], startup_kb=at_open[1] / 1e3, day_packets=day[0], day_mb=day[1] / 1e6)
    finally:
        for p in bringups.values():
            if p.poll() is None:
                p.send_signal(2)
                try:
                    p.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    p.kill()
        if probe is not None:
            probe.close()
        if lab is not None:
            lab.remove()
    result["load_average"] = max(result["load_average"], os.getloadavg()[0])
    return result


def rows_for(result: dict) -> list[dict]:
    mode = "batched" if result["batched"] else "per-EV PoS rounds"
    label = (f"transport {result['setting']}, {result['n_ev']} EVs {mode} "
             f"(load average {result['load_average']:.0f} on {os.cpu_count()} cores)")
    command = COMMAND.format(case=result["case"], setting=result["setting"])
    figures = [("discovery (launch to slot 0)", "discovery_s", "s"), ("step latency median", "step_median_ms", "ms"),
               ("step latency p95", "step_p95_ms", "ms"), ("packets sent until slot 0", "startup_packets", "packets"),
               ("bytes sent until slot 0", "startup_kb", "kB"), ("packets sent over the day", "day_packets", "packets"),
               ("bytes sent over the day", "day_mb", "MB")]
    return [{"benchmark": label, "figure": figure, "value": float(result[key]), "unit": unit, "command": command}
            for figure, key, unit in figures if key in result]


def run(cases: tuple[str, ...] = ("509", "10000b"), settings: tuple[str, ...] = SETTINGS) -> list[dict]:
    reason = netns.available()
    rows = []
    for case in cases:
        for setting in settings:
            if setting.startswith("namespaced") and reason:
                print(f"{setting}: skipped, {reason}", file=sys.stderr)
                continue
            result = run_case(case, setting)
            if result["error"]:
                print(f"{case} {setting}: {result['error']} (logs in {result['logs']})", file=sys.stderr)
                continue
            rows += rows_for(result)
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", default="509,10000b", help=f"comma-separated, of {sorted(CASES)}")
    parser.add_argument("--settings", default=",".join(SETTINGS), help=f"comma-separated, of {', '.join(SETTINGS)}")
    options = parser.parse_args()
    for row in run(tuple(options.cases.split(",")), tuple(options.settings.split(","))):
        print(f"{row['benchmark']:70s} {row['figure']:30s} {row['value']:12.1f} {row['unit']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

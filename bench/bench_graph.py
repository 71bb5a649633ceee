"""Benchmark of the ROS 2 graph: startup time, step latency (median, p95), total RSS and the whole
day's time, for 509 EVs per-EV mode (the default scenario), 2,000 EVs per-EV and 10,000 batched.

A step is one slot: the time between the DSO opening slot k and opening slot k+1 (the agents'
decisions, the DSO's projection, the PoS split and every EV's report in between), seen by a probe
node in this process. Startup: from launching the processes to the DSO opening slot 0. RSS: the
largest sum over all graph processes' resident set sizes (/proc/<pid>/status VmRSS) sampled during
the day; it counts shared libraries once per process, so PSS (smaps_rollup) is reported beside it.
Graph CPU per step: the CPU seconds of all graph processes between the first and the last slot
opening the probe saw, per slot: the cost of a step whatever else loads the machine. Policy: the shipped checkpoint when
present, else the documented `uncontrolled` fallback.

    .venv/bin/python bench/bench_graph.py [--cases 509,2000,10000b] [--phases]

--phases also prints where a step goes: per slot, the time from the slot's opening until the last
EVA's agent setpoint, the DSO's budget, the last allocator's first PoS round call, its commit and
its ledger of the next slot (every EV state in), medians over the day (the probe subscribes to
those topics raw, so it decodes nothing). V2G_GRAPH_PROFILE_DIR=<dir> adds a cProfile per node
process (graph/run.py).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from v2g_ros.commands import bringup  # noqa: E402
from v2g_ros.core.config import load_config  # noqa: E402
from v2g_ros.graph import launch  # noqa: E402
from v2g_ros.graph.run import cpu_seconds  # noqa: E402

CASES = {  # name: (EVs per EVA, batched, extra node parameters)
    "509": ((128, 127, 127, 127), False, {}),
    "509local": ((128, 127, 127, 127), False, {"consensus": "local"}),  # per-EV nodes, no PoS rounds
    # The 509 case with security off: no message signed or checked, what the signatures cost (docs/security.md).
    "509unsigned": ((128, 127, 127, 127), False, {}),
    # 500 EV nodes per host process take ~1-2 min to create on a loaded machine: slot 0 waits longer.
    "2000": ((500, 500, 500, 500), False, {"startup_timeout_s": 600.0}),
    "10000b": ((2500, 2500, 2500, 2500), True, {}),
}
COMMAND = ".venv/bin/python bench/bench_graph.py --cases {case}"


def _memory_kb(pid: int, file: str, key: str) -> int:
    """One kB figure of /proc/<pid>/<file> (VmRSS of status, Pss of smaps_rollup); 0 once gone."""
    try:
        for line in Path(f"/proc/{pid}/{file}").read_text().splitlines():
            if line.startswith(key):
                return int(line.split()[1])
    except (FileNotFoundError, ProcessLookupError):
        pass
    return 0


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process so far (/proc/<pid>/stat); 0 once gone."""
    try:
        return cpu_seconds(Path(f"/proc/{pid}/stat"))
    except (FileNotFoundError, ProcessLookupError):
        return 0.0


def _config(directory: Path, eva_sizes: tuple[int, ...]) -> Path:
    raw = yaml.safe_load((REPO / "config" / "scenario_default.yaml").read_text())
    raw["fleet"]["n_ev"], raw["fleet"]["eva_sizes"] = int(sum(eva_sizes)), list(eva_sizes)
    path = directory / f"scenario_{sum(eva_sizes)}.yaml"
    path.write_text(yaml.safe_dump(raw))
    return path


PHASES = ("setpoint", "budget", "round", "commit", "ledger")


def phase_medians_ms(probe, n_eva: int) -> dict[str, float]:
    """Median over the slots of each phase's end (the last EVA's first message), ms after the
    slot's opening; the ledger of slot k+1 ends slot k's collection."""
    slots = sorted(probe.opened_at)[:-1]
    offsets: dict[str, list[float]] = {phase: [] for phase in PHASES + ("next open",)}
    for k in slots:
        for phase in PHASES:
            slot = k + 1 if phase == "ledger" else k
            evas = [0] if phase == "budget" else range(n_eva)
            times = [probe.phase_at.get((phase, g, slot)) for g in evas]
            if all(t is not None for t in times):
                offsets[phase].append((max(times) - probe.opened_at[k]) * 1000.0)
        if k + 1 in probe.opened_at:
            offsets["next open"].append((probe.opened_at[k + 1] - probe.opened_at[k]) * 1000.0)
    return {phase: float(np.median(values)) for phase, values in offsets.items() if values}


def run_case(name: str, phases: bool = False) -> dict:
    from v2g_ros.graph.agent_node import default_checkpoint_path
    from v2g_ros.graph.probe import GraphProbe

    eva_sizes, batched, parameters = CASES[name]
    domain_id = launch.claim_domain_id()
    work = Path(tempfile.mkdtemp(prefix=f"bench_graph_{name}_"))
    params_file = work / "nodes.yaml"
    params_file.write_text(yaml.safe_dump({"/**": {"ros__parameters": parameters}}))
    policy = "checkpoint" if default_checkpoint_path().is_file() else "uncontrolled"
    parser = argparse.ArgumentParser()
    bringup.add_arguments(parser)
    argv = ["--config", str(_config(work, eva_sizes)), "--policy", policy, "--log-dir", str(work / "logs"),
            "--domain-id", str(domain_id), "--day-timeout-s", "1800", "--params-file", str(params_file)]
    argv += ["--security", "off"] if name.endswith("unsigned") else []
    args = parser.parse_args(argv + (["--batched"] if batched else []))
    config = load_config(args.config)
    n_eva = launch.prepare(config, args.seed if args.seed >= 0 else config.seed, Path(args.log_dir))
    processes = launch.graph_processes(args, n_eva, Path(args.log_dir))
    env = launch.graph_environment(domain_id)
    probe = GraphProbe(domain_id, phase_evas=len(eva_sizes) if phases else 0)
    peak_rss_kb, peak_pss_kb, error = 0, 0, None
    cpu_s: dict[str, float] = {}
    cpu_at_open_s: dict[int, float] = {}
    rss_mb: dict[str, float] = {}
    started = time.monotonic()
    load_average = os.getloadavg()[0]
    try:
        launch.start(processes, env)
        dso = processes[0].process
        while dso.poll() is None and time.monotonic() - started < args.day_timeout_s:
            probe.spin_once(0.2)
            rss_kb = {p.name: _memory_kb(p.process.pid, "status", "VmRSS:") for p in processes}
            peak_rss_kb = max(peak_rss_kb, sum(rss_kb.values()))
            # PSS shares each shared page (libraries) among its users: the graph's real footprint.
            peak_pss_kb = max(peak_pss_kb, sum(_memory_kb(p.process.pid, "smaps_rollup", "Pss:") for p in processes))
            for p in processes:  # the last figures before a process exits: where CPU and memory went
                cpu_s[p.name] = max(cpu_s.get(p.name, 0.0), _cpu_s(p.process.pid))
                rss_mb[p.name] = max(rss_mb.get(p.name, 0.0), rss_kb[p.name] / 1024.0)
            if probe.open_slot >= 0:  # CPU when each slot is first seen open (after start-up's work)
                cpu_at_open_s.setdefault(probe.open_slot, sum(cpu_s.values()))
            failed = [p.name for p in processes if p.process.poll() not in (None, 0)]
            if failed:
                error = f"nodes failed: {failed}"
                break
        day_s = time.monotonic() - started
        if dso.returncode != 0 and error is None:
            error = f"dso_grid exited with {dso.returncode}"
    finally:
        launch.stop(processes, 10.0)
        probe.close()
    opened = [probe.opened_at[k] for k in sorted(probe.opened_at)]
    steps_ms = np.diff(opened) * 1000.0 if len(opened) > 1 else np.array([np.nan])
    # CPU of all graph processes per slot after start-up: what a step costs whatever the machine's
    # load (wall-clock steps on 2 shared cores are at least half of it).
    first, last = (min(cpu_at_open_s), max(cpu_at_open_s)) if cpu_at_open_s else (0, 0)
    cpu_per_step_ms = ((cpu_at_open_s[last] - cpu_at_open_s[first]) / (last - first) * 1000.0
                       if last > first else float("nan"))
    return {
        "case": name, "n_ev": sum(eva_sizes), "batched": batched, "policy": policy, "error": error,
        "startup_s": (opened[0] - started) if opened else float("nan"),
        "step_median_ms": float(np.median(steps_ms)), "step_p95_ms": float(np.percentile(steps_ms, 95)),
        "cpu_per_step_ms": cpu_per_step_ms,
        "rss_total_mb": peak_rss_kb / 1024.0, "pss_total_mb": peak_pss_kb / 1024.0, "day_s": day_s, "logs": str(work / "logs"),
        "cpu_s": cpu_s, "rss_mb": rss_mb, "load_average": max(load_average, os.getloadavg()[0]),
        "phases_ms": phase_medians_ms(probe, len(eva_sizes)) if phases else {}, "steps_ms": steps_ms.tolist(),
    }


def rows_for(result: dict) -> list[dict]:
    mode = "batched" if result["batched"] else "per-EV" + (" local split" if result["case"].endswith("local") else " PoS rounds")
    mode += ", security off" if result["case"].endswith("unsigned") else ""
    # Two cores shared with other users: the load says how far the figures are from an idle machine.
    label = f"graph {result['n_ev']} EVs {mode} (load average {result['load_average']:.0f} on {os.cpu_count()} cores)"
    command = COMMAND.format(case=result["case"])
    return [
        {"benchmark": label, "figure": "startup time", "value": result["startup_s"], "unit": "s", "command": command},
        {"benchmark": label, "figure": "step latency median", "value": result["step_median_ms"], "unit": "ms",
         "command": command},
        {"benchmark": label, "figure": "step latency p95", "value": result["step_p95_ms"], "unit": "ms", "command": command},
        {"benchmark": label, "figure": "graph CPU per step", "value": result["cpu_per_step_ms"], "unit": "ms",
         "command": command},
        {"benchmark": label, "figure": "total RSS", "value": result["rss_total_mb"], "unit": "MB", "command": command},
        {"benchmark": label, "figure": "total PSS", "value": result["pss_total_mb"], "unit": "MB", "command": command},
        {"benchmark": label, "figure": "day (launch to indices)", "value": result["day_s"], "unit": "s",
         "command": command},
    ]


def run(cases: tuple[str, ...] = ("509", "509unsigned", "509local", "2000", "10000b"), phases: bool = False) -> list[dict]:
    rows = []
    for name in cases:
        result = run_case(name, phases)
        if result["error"]:
            print(f"{name}: {result['error']} (logs in {result['logs']})", file=sys.stderr)
        cpu = ", ".join(f"{node} {seconds:.1f}" for node, seconds in sorted(result["cpu_s"].items()))
        print(f"{name}: CPU seconds per process over the day: {cpu}", file=sys.stderr)
        rss = ", ".join(f"{node} {mb:.0f}" for node, mb in sorted(result["rss_mb"].items()))
        print(f"{name}: peak RSS MB per process: {rss}", file=sys.stderr)
        if phases:
            timeline = ", ".join(f"{phase} {ms:.0f}" for phase, ms in result["phases_ms"].items())
            print(f"{name}: median ms after the slot's opening: {timeline}", file=sys.stderr)
            print(f"{name}: steps ms: {' '.join(f'{ms:.0f}' for ms in result['steps_ms'])}", file=sys.stderr)
        rows += rows_for(result)
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", default="509,509unsigned,509local,2000,10000b", help=f"comma-separated, of {sorted(CASES)}")
    parser.add_argument("--phases", action="store_true", help="also print when each phase of a slot ends")
    options = parser.parse_args()
    for row in run(tuple(options.cases.split(",")), options.phases):
        print(f"{row['benchmark']:40s} {row['figure']:26s} {row['value']:10.1f} {row['unit']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

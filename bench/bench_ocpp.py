"""Benchmark of the OCPP gateway at the default day's scale: 509 simulated stations (one
ocpp_station_sim process, OCPP 2.1) against one ocpp_gateway process hosting every EVA's EVs, the
DSO on the wall clock (`v2g bringup --chargers ocpp`, per-EV nodes, PoS rounds over topics,
uncontrolled policy).

Figures: whether the day completed, stations dropped (links lost, EV timeouts at the allocators),
the share of profiles answered within one slot, the setpoint-to-profile latency (from the EV node
taking its setpoint to the charger's answer to the SetChargingProfile: p50, p95, max) against the
slot's wall-clock length, the CPU seconds per slot and peak RSS (VmHWM) of the gateway and
simulator processes.

Run: scripts/env python bench/bench_ocpp.py [--time-scale 600]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
COMMAND = "scripts/env python bench/bench_ocpp.py"
TIME_SCALE = 600.0  # an hourly slot in 6 s of wall clock: the 509-EV per-EV graph's slot fits in it


def peak_rss_mb(pid: int) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


def run_day(time_scale: float) -> dict:
    from v2g_ros.commands import bringup
    from v2g_ros.core.config import load_config
    from v2g_ros.graph import launch
    from v2g_ros.graph.run import cpu_seconds

    log_dir = Path(tempfile.mkdtemp(prefix="bench_ocpp_"))
    parser = argparse.ArgumentParser()
    bringup.add_arguments(parser)
    args = parser.parse_args(["--policy", "uncontrolled", "--chargers", "ocpp", "--time-scale", str(time_scale),
                              "--log-dir", str(log_dir)])
    config = load_config()
    n_eva = launch.prepare(config, config.seed, log_dir)
    processes = launch.graph_processes(args, n_eva, log_dir, bringup.ocpp_parameters(args))
    watched = {p.name: p for p in processes if p.name in ("ocpp_gateway", "ocpp_station_sim")}
    env = launch.graph_environment(None)
    rss = {name: 0.0 for name in watched}
    cpu_s = {name: 0.0 for name in watched}
    loads = []
    started = time.monotonic()
    try:
        launch.start(processes, env)
        deadline = started + 2 * 3600.0 * config.time.n_slots / time_scale + 600.0
        while time.monotonic() < deadline and processes[0].process.poll() is None:
            for name, process in watched.items():
                rss[name] = max(rss[name], peak_rss_mb(process.process.pid))
                try:
                    cpu_s[name] = cpu_seconds(Path(f"/proc/{process.process.pid}/stat"))
                except OSError:
                    pass
            loads.append(os.getloadavg()[0])
            time.sleep(0.5)
        error = None if processes[0].process.poll() == 0 else "the day did not complete"
    finally:
        launch.stop(processes, 10.0)
    result = {"error": error, "logs": str(log_dir), "rss_mb": rss, "cpu_s": cpu_s, "n_slots": config.time.n_slots,
              "wall_s": time.monotonic() - started,
              "load_average": float(np.mean(loads)) if loads else float("nan")}
    if error is None:
        dso = json.loads((log_dir / "dso_result.json").read_text())
        gateway = json.loads((log_dir / "ev_host_0.json").read_text())
        timeouts = 0
        for g in range(n_eva):
            allocator = np.load(log_dir / f"eva_{g}.npz")
            timeouts += int(dict(zip(allocator["counter_names"], allocator["counter_values"]))["ev_timeouts"])
        result |= {"latency_s": np.array(gateway["profile_latency_s"]), "gateway": gateway, "ev_timeouts": timeouts,
                   "timed_out_slots": len(dso["timed_out_slots"]), "n_ev": int(config.fleet.n_ev)}
    return result


def run(time_scale: float = TIME_SCALE) -> list[dict]:
    result = run_day(time_scale)
    command = COMMAND if time_scale == TIME_SCALE else f"{COMMAND} --time-scale {time_scale:g}"
    name = f"ocpp gateway, 509 stations (load average {result['load_average']:.0f} on {os.cpu_count()} cores)"

    def row(figure: str, value: float, unit: str) -> dict:
        return {"benchmark": name, "figure": figure, "value": value, "unit": unit, "command": command}

    if result["error"]:
        print(f"{result['error']} (logs in {result['logs']})", file=sys.stderr)
        return [row("day completed", 0, "bool")]
    latency = result["latency_s"]
    slot_s = 3600.0 / time_scale
    gateway = result["gateway"]
    return [
        row("day completed", 1, "bool"),
        row("stations", result["n_ev"], "stations"),
        row("links lost", gateway["stations_lost"], "stations"),
        row("EV timeouts (allocators)", result["ev_timeouts"], "EV slots"),
        row("DSO slot timeouts", result["timed_out_slots"], "phases"),
        row("profiles sent", gateway["profiles_sent"], "profiles"),
        row("profiles rejected", gateway["profiles_rejected"], "profiles"),
        row("setpoint-to-profile p50", float(np.percentile(latency, 50)) * 1000.0, "ms"),
        row("setpoint-to-profile p95 (target < 1 s)", float(np.percentile(latency, 95)) * 1000.0, "ms"),
        row("setpoint-to-profile max", float(latency.max()) * 1000.0, "ms"),
        row("slot wall-clock length", slot_s * 1000.0, "ms"),
        row("profiles answered within one slot", float(np.mean(latency < slot_s)) * 100.0, "%"),
        row("gateway CPU per slot", result["cpu_s"]["ocpp_gateway"] / result["n_slots"] * 1000.0, "ms"),
        row("simulator CPU per slot", result["cpu_s"]["ocpp_station_sim"] / result["n_slots"] * 1000.0, "ms"),
        row("gateway peak RSS", result["rss_mb"]["ocpp_gateway"], "MB"),
        row("simulator peak RSS", result["rss_mb"]["ocpp_station_sim"], "MB"),
        row("day wall time", result["wall_s"], "s"),
    ]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--time-scale", type=float, default=TIME_SCALE, help="simulated s per wall-clock s")
    options = parser.parse_args()
    for row in run(options.time_scale):
        print(f"{row['figure']:30s} {row['value']:10.1f} {row['unit']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

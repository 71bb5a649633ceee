"""launch/v2g_graph.launch.py is the launch plan's text (v2g_ros.graph.launch.ros_launch_file) for the
default scenario, and that plan is the process list bringup starts."""

from __future__ import annotations

import argparse
import ast
from pathlib import Path

from v2g_ros.core.config import load_config
from v2g_ros.graph import launch

REPO = Path(__file__).resolve().parents[2]


def test_the_shipped_launch_file_is_the_plan():
    shipped = (REPO / "launch" / "v2g_graph.launch.py").read_text()
    assert shipped == launch.ros_launch_file(load_config().n_eva), \
        "launch/v2g_graph.launch.py differs from the plan: regenerate it with python -m v2g_ros.graph.launch"
    ast.parse(shipped)


def test_launch_file_and_bringup_start_the_same_nodes(tmp_path):
    text = launch.ros_launch_file(2)
    args = argparse.Namespace(seed=5, config="", params_file=[], batched=False, policy="checkpoint", checkpoint="")
    processes = launch.graph_processes(args, 2, tmp_path, {"dso_grid": {"day": 1}})
    assert [p.name for p in processes] == [n.name for n in launch.graph_nodes(2)]
    assert "N_EVA = 2 " in text and "for eva_id in range(N_EVA):" in text
    started = [p.argv[p.argv.index("--ros-args") - 1] for p in processes]
    launched = [line.split('executable="')[1].split('"')[0] for line in text.splitlines() if 'executable="' in line]
    assert started == [launched[0]] + launched[1:] * 2  # dso_grid, then the per-EVA nodes for EVA 0 and 1
    agent = next(p for p in processes if p.name == "eva_agent_1").argv
    assert ["-p", "eva_id:=1"] == agent[agent.index("eva_id:=1") - 1:agent.index("eva_id:=1") + 1]
    assert "day:=1" in processes[0].argv and "result_path:=" + str(tmp_path / "dso_result.json") in processes[0].argv


def test_ocpp_evas_put_those_evas_behind_the_gateway_and_the_others_on_ev_battery_nodes(tmp_path):
    import pytest

    from v2g_ros.core.errors import ConfigError

    args = argparse.Namespace(seed=5, config="", params_file=[], batched=False, policy="zero", checkpoint="",
                              security="off", chargers="ocpp", ocpp_evas="0,2")
    ocpp = {"ocpp_gateway": {"port": 9100, "time_scale": 600.0}}
    processes = {p.name: p.argv for p in launch.graph_processes(args, 3, tmp_path, ocpp)}
    assert [name for name in processes if name.startswith("ev_host_")] == ["ev_host_1"]
    assert "eva_ids:=[0, 2]" in processes["ocpp_gateway"]
    sim = processes["ocpp_station_sim"]
    assert sim[sim.index("--eva-ids") + 1:sim.index("--eva-ids") + 3] == ["0", "2"]
    assert sim[sim.index("--version") + 1] == "ocpp2.1"  # none chosen: 2.1
    one_six = argparse.Namespace(**(vars(args) | {"ocpp_version": "ocpp1.6"}))
    sim = next(p.argv for p in launch.graph_processes(one_six, 3, tmp_path, ocpp) if p.name == "ocpp_station_sim")
    assert sim[sim.index("--version") + 1] == "ocpp1.6"
    every = argparse.Namespace(**(vars(args) | {"ocpp_evas": ""}))
    names = [p.name for p in launch.graph_processes(every, 3, tmp_path, ocpp)]
    assert "ocpp_gateway" in names and not any(name.startswith("ev_host_") for name in names)
    for wrong, rule in (("0,3", "in 0..2"), ("a", "separated by commas")):
        with pytest.raises(ConfigError, match=rule):
            launch.graph_processes(argparse.Namespace(**(vars(args) | {"ocpp_evas": wrong})), 3, tmp_path, ocpp)
    with pytest.raises(ConfigError, match="only with --chargers ocpp"):
        launch.graph_processes(argparse.Namespace(**(vars(args) | {"chargers": "nodes"})), 3, tmp_path, ocpp)

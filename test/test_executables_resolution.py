"""Every v2g_ros executable resolves and runs the way `ros2 run v2g_ros <name>` finds it.

ros2run (ros2cli's ros2pkg/ros2run) takes get_package_prefix(package) from the ament index and runs
<prefix>/lib/<package>/<name> if it is an executable file; there is no ros2cli wheel here, so the
test repeats exactly that resolution and runs the file from a directory outside the repository.
"""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

PACKAGE = "v2g_ros"
NODE_EXECUTABLES = ("dso_grid", "eva_agent", "pos_allocator", "ev_battery", "trainer", "recorder", "player",
                    "ocpp_gateway")
EXECUTABLES = ("v2g", *NODE_EXECUTABLES, "ocpp_station_sim")  # the simulator is no ROS node: its own options only
RUN_TIMEOUT_S = 120  # generous: the machine is shared; a hang still fails instead of blocking CI


def resolve_like_ros2run(prefix: Path, name: str) -> Path:
    return prefix / "lib" / PACKAGE / name


def run_executable(path: Path, args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    process = subprocess.Popen(
        [str(path), *args], cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True,
    )
    try:
        stdout, stderr = process.communicate(timeout=RUN_TIMEOUT_S)
    finally:
        if process.poll() is None:
            process.kill()
            process.communicate()
    return subprocess.CompletedProcess(process.args, process.returncode, stdout, stderr)


@pytest.mark.parametrize("name", EXECUTABLES)
def test_executable_is_where_ros2run_looks(installed_prefix: Path, name: str) -> None:
    path = resolve_like_ros2run(installed_prefix, name)
    assert path.is_file(), f"{path} missing: is {name} a console_script in setup.py and setup.cfg's script_dir set?"
    assert os.access(path, os.X_OK), f"{path} is not executable"


@pytest.mark.parametrize("name", EXECUTABLES)
def test_executable_answers_help(installed_prefix: Path, name: str, tmp_path: Path) -> None:
    result = run_executable(resolve_like_ros2run(installed_prefix, name), ["--help"], cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith("usage:"), result.stdout
    assert name in result.stdout.splitlines()[0]


@pytest.mark.parametrize("name", NODE_EXECUTABLES)
def test_node_answers_help_inside_ros_args(installed_prefix: Path, name: str, tmp_path: Path) -> None:
    """`--help` after `--ros-args -p ...` still prints the node's help (rcl alone would reject it)."""
    result = run_executable(
        resolve_like_ros2run(installed_prefix, name), ["--ros-args", "-p", "foo:=1", "--help"], cwd=tmp_path
    )
    assert result.returncode == 0, result.stderr
    assert name in result.stdout.splitlines()[0]
    assert "ROS parameters" in result.stdout


@pytest.mark.parametrize("name", NODE_EXECUTABLES)
def test_node_rejects_unknown_ros_argument(installed_prefix: Path, name: str, tmp_path: Path) -> None:
    result = run_executable(
        resolve_like_ros2run(installed_prefix, name), ["--ros-args", "--no-such-ros-flag"], cwd=tmp_path
    )
    assert result.returncode != 0
    assert "--no-such-ros-flag" in result.stderr


def test_v2g_names_every_subcommand(installed_prefix: Path, tmp_path: Path) -> None:
    result = run_executable(resolve_like_ros2run(installed_prefix, "v2g"), ["--help"], cwd=tmp_path)
    for subcommand in ("simulate", "evaluate", "train", "heldout", "bringup", "bag", "keys"):
        assert f"    {subcommand}" in result.stdout, result.stdout


def test_config_files_are_installed(installed_prefix: Path) -> None:
    from ament_index_python.packages import get_package_share_directory

    repo_configs = sorted(path.name for path in (Path(__file__).parent.parent / "config").glob("*.yaml"))
    share = Path(get_package_share_directory(PACKAGE))
    assert repo_configs, "config/ holds no *.yaml"
    installed_configs = sorted(path.name for path in (share / "config").glob("*.yaml"))
    assert installed_configs == repo_configs, "install/ is stale: run scripts/bootstrap"
    assert (share / "package.xml").is_file()

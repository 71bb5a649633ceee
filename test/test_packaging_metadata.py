"""package.xml, setup.py, v2g_ros.__version__, requirements.txt and msg_defs agree with each other.

setup.py is evaluated with setuptools.setup replaced by a recorder, so the test sees the exact
arguments colcon's ament_python build would pass; package.xml is parsed as XML.
"""

from __future__ import annotations

import re
import runpy
import xml.etree.ElementTree as ElementTree
from pathlib import Path
from unittest import mock

import pytest

REPO_DIR = Path(__file__).resolve().parent.parent
ROS_PACKAGE_DEPENDENCIES = {"rclpy", "ament_index_python", "v2g_interfaces"}  # from the ROS prefix, not pip
ROSDEP_TO_PIP_ALIASES = {"yaml": "PyYAML"}  # rosdep keys whose PyPI name differs beyond the prefix
NODE_NAMES = {"dso_grid", "eva_agent", "pos_allocator", "ev_battery", "trainer", "recorder", "player", "ocpp_gateway",
              "ocpp_station_sim"}
REQUIRED_MESSAGE_HEADER = ("int32 timeslot", "int64 stamp_ns", "string sender")
PRIMITIVE_TYPES = {
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32", "uint32",
    "int64", "uint64", "string", "wstring",
}


def normalise(distribution: str) -> str:
    """PEP 503 name normalisation."""
    return re.sub(r"[-_.]+", "-", distribution).lower()


def pip_name_of_rosdep_key(key: str) -> str:
    name = key.removeprefix("python3-").removesuffix("-pip")
    return normalise(ROSDEP_TO_PIP_ALIASES.get(name, name))


@pytest.fixture(scope="module")
def package_xml() -> ElementTree.Element:
    return ElementTree.parse(REPO_DIR / "package.xml").getroot()


@pytest.fixture(scope="module")
def setup_kwargs() -> dict:
    # setup.py globs config/*.yaml relative to the working directory, as colcon runs it
    with pytest.MonkeyPatch.context() as patch, mock.patch("setuptools.setup") as recorded_setup:
        patch.chdir(REPO_DIR)
        runpy.run_path(str(REPO_DIR / "setup.py"))
    assert recorded_setup.call_count == 1
    return recorded_setup.call_args.kwargs


def depends(package_xml: ElementTree.Element, tag: str) -> list[str]:
    return [element.text.strip() for element in package_xml.findall(tag)]


def test_package_xml_is_format_3_ament_python(package_xml) -> None:
    assert package_xml.get("format") == "3"
    assert package_xml.findtext("export/build_type") == "ament_python"
    assert (REPO_DIR / "resource" / package_xml.findtext("name")).is_file()


def test_name_and_version_agree(package_xml, setup_kwargs) -> None:
    import v2g_ros

    assert setup_kwargs["name"] == package_xml.findtext("name") == "v2g_ros"
    assert setup_kwargs["version"] == package_xml.findtext("version") == v2g_ros.__version__


def test_runtime_dependencies_agree(package_xml, setup_kwargs) -> None:
    exec_depends = depends(package_xml, "exec_depend")
    assert len(exec_depends) == len(set(exec_depends)), "duplicate exec_depend"
    assert ROS_PACKAGE_DEPENDENCIES <= set(exec_depends)
    from_package_xml = {pip_name_of_rosdep_key(key) for key in exec_depends if key not in ROS_PACKAGE_DEPENDENCIES}
    from_setup_py = {normalise(requirement) for requirement in setup_kwargs["install_requires"]} - {"setuptools"}
    assert from_package_xml == from_setup_py


def test_test_dependencies_agree(package_xml, setup_kwargs) -> None:
    from_package_xml = {pip_name_of_rosdep_key(key) for key in depends(package_xml, "test_depend")}
    assert from_package_xml == {normalise(name) for name in setup_kwargs["extras_require"]["test"]}


def test_every_python_dependency_is_pinned_in_requirements(setup_kwargs) -> None:
    pinned = {}
    for line in (REPO_DIR / "requirements.txt").read_text().splitlines():
        match = re.match(r"^([A-Za-z0-9_.\-]+)(?:\[[^\]]*\])?==", line.strip())
        if match:
            pinned[normalise(match.group(1))] = line
    wanted = {normalise(name) for name in setup_kwargs["install_requires"] + setup_kwargs["extras_require"]["test"]}
    assert wanted - {"setuptools"} - set(pinned) == set(), "unpinned in requirements.txt"


def test_console_scripts_are_v2g_and_one_per_node(setup_kwargs) -> None:
    import importlib

    scripts = dict(entry.replace(" ", "").split("=") for entry in setup_kwargs["entry_points"]["console_scripts"])
    assert set(scripts) == {"v2g"} | NODE_NAMES
    assert scripts["v2g"] == "v2g_ros.cli:main"
    for name in NODE_NAMES:
        assert scripts[name] == f"v2g_ros.nodes.{name}:main"
    for target in scripts.values():
        module_name, function_name = target.split(":")
        assert callable(getattr(importlib.import_module(module_name), function_name)), target


def test_data_files_install_marker_manifest_and_config(setup_kwargs) -> None:
    data_files = dict(setup_kwargs["data_files"])
    assert data_files["share/ament_index/resource_index/packages"] == ["resource/v2g_ros"]
    assert data_files["share/v2g_ros"] == ["package.xml"]
    configs = sorted(str(path.relative_to(REPO_DIR)) for path in (REPO_DIR / "config").glob("*.yaml"))
    assert configs and data_files["share/v2g_ros/config"] == configs


def test_setup_cfg_puts_scripts_where_ros2run_looks() -> None:
    import configparser

    setup_cfg = configparser.ConfigParser()
    setup_cfg.read(REPO_DIR / "setup.cfg")
    assert setup_cfg["develop"]["script_dir"] == "$base/lib/v2g_ros"
    assert setup_cfg["install"]["install_scripts"] == "$base/lib/v2g_ros"


def test_interface_package_lists_every_message_and_uses_only_its_own_types() -> None:
    msg_defs = REPO_DIR / "msg_defs"
    manifest = ElementTree.parse(msg_defs / "package.xml").getroot()
    assert manifest.get("format") == "3"
    assert manifest.findtext("name") == "v2g_interfaces"
    assert manifest.findtext("member_of_group") == "rosidl_interface_packages"
    message_files = sorted(f"msg/{path.name}" for path in (msg_defs / "msg").glob("*.msg"))
    listed = sorted(re.findall(r'"(msg/[A-Za-z0-9]+\.msg)"', (msg_defs / "CMakeLists.txt").read_text()))
    assert listed == message_files, "CMakeLists.txt and msg/ disagree"
    own_types = {Path(name).stem for name in message_files}
    for path in (msg_defs / "msg").glob("*.msg"):
        fields = [line.strip() for line in path.read_text().splitlines() if line.strip() and not line.lstrip().startswith("#")]
        for required in REQUIRED_MESSAGE_HEADER:
            assert any(field.startswith(required + " ") for field in fields), f"{path.name}: no `{required}`"
        for field in fields:
            assert "#" in field, f"{path.name}: field without a comment: {field}"
            base_type = re.sub(r"\[.*\]$", "", field.split()[0])
            assert base_type in PRIMITIVE_TYPES | own_types, f"{path.name}: {base_type} is not primitive or own"

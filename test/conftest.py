"""Session-wide test environment: ROS traffic stays on this machine and in a domain of its own.

At import (before any test starts a ROS process) this sets ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
and a ROS_DOMAIN_ID that no other concurrent pytest session on this machine holds: the id is
claimed with an exclusive lock file for the life of the pytest process, as every graph launch
claims its domain (v2g_ros.graph.launch.claim_domain_id). Child processes inherit both through
os.environ.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from v2g_ros.graph.launch import claim_domain_id

REPO_DIR = Path(__file__).resolve().parent.parent
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ["ROS_DOMAIN_ID"] = str(claim_domain_id())


@pytest.fixture(scope="session")
def ros_domain_id() -> int:
    """The ROS_DOMAIN_ID this pytest session owns (already exported to os.environ)."""
    return int(os.environ["ROS_DOMAIN_ID"])


@pytest.fixture(scope="session")
def installed_prefix() -> Path:
    """The colcon install prefix of v2g_ros, found the way ros2run finds it (ament index).

    Fails (never skips) when the tests do not run through `scripts/env pytest`.
    """
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix

    try:
        return Path(get_package_prefix("v2g_ros"))
    except PackageNotFoundError:
        pytest.fail(
            "v2g_ros is not on AMENT_PREFIX_PATH: build it with scripts/bootstrap and run the tests "
            "as `scripts/env pytest`"
        )

"""Session-wide test environment: ROS traffic stays on this machine and in a domain of its own.

At import (before any test starts a ROS process) this sets ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
and a ROS_DOMAIN_ID that no other concurrent pytest session on this machine holds: the id is
claimed with an exclusive lock file for the life of the session, starting from a pid-derived guess
in 1..100. Child processes inherit both through os.environ.
"""

from __future__ import annotations

import fcntl
import os
import tempfile
from pathlib import Path

import pytest

REPO_DIR = Path(__file__).resolve().parent.parent
DOMAIN_ID_RANGE = range(1, 101)  # Fast DDS supports 0..232; 0 is the default, left to other users
_held_domain_locks = []  # open lock files, kept open (locked) until the session's process exits


def _claim_domain_id() -> int:
    first_guess = os.getpid() % len(DOMAIN_ID_RANGE)
    for offset in range(len(DOMAIN_ID_RANGE)):
        domain_id = DOMAIN_ID_RANGE[(first_guess + offset) % len(DOMAIN_ID_RANGE)]
        lock_path = Path(tempfile.gettempdir()) / f"v2g_ros_test_domain_{domain_id}.lock"
        lock_file = open(lock_path, "w")
        try:
            fcntl.flock(lock_file, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            lock_file.close()
            continue
        _held_domain_locks.append(lock_file)
        return domain_id
    raise RuntimeError(f"every ROS domain id in {DOMAIN_ID_RANGE} is held by another test session")


os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ["ROS_DOMAIN_ID"] = str(_claim_domain_id())


def pytest_unconfigure(config: pytest.Config) -> None:
    """Release the domain lock when the session ends (closing the file drops the flock)."""
    while _held_domain_locks:
        _held_domain_locks.pop().close()


@pytest.fixture(scope="session")
def ros_domain_id() -> int:
    """The ROS_DOMAIN_ID this session owns (already exported to os.environ)."""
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

"""`v2g bringup --record` on the default day (509 EVs, PoS rounds over topics) records every message
the graph published: per topic, the bag holds as many messages as the publishing processes
counted themselves (graph/publications.py: each node process's "published <topic>" counters in its
last NodeDiagnostics), and each was logged when it was published, so the log times span the day.

One run of the default scenario (about a minute): marked default_day, in the normal suite.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("v2g_interfaces.msg", reason="v2g_interfaces is not built (scripts/bootstrap)")

from v2g_ros.bag.reader import decode_cdr, open_bag  # noqa: E402
from v2g_ros.graph import launch, topics  # noqa: E402
from v2g_ros.graph.publications import PUBLISHED_PREFIX, published_counts  # noqa: E402
from v2g_ros.nodes.recorder import planned_topics  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
# Paced so the day lasts long enough (at least 20 x 0.3 s) that a squeezed log-time span would show.
PACED = {"slot_period_s": 0.3}


def stamp_ns(raw: bytes) -> int:
    """stamp_ns of a graph message: the int64 after the int32 timeslot (CDR, 8-aligned, after the 4-byte header)."""
    return int.from_bytes(raw[12:20], "little", signed=True)


@pytest.mark.default_day
def test_the_recorded_default_day_holds_every_message_the_graph_published(tmp_path):
    import yaml

    params = tmp_path / "paced.yaml"
    params.write_text(yaml.safe_dump({"/**": {"ros__parameters": PACED}}))
    bag_dir, log_dir = tmp_path / "day_bag", tmp_path / "logs"
    command = [sys.executable, "-m", "v2g_ros.cli", "bringup", "--policy", "uncontrolled", "--record", str(bag_dir),
               "--log-dir", str(log_dir), "--params-file", str(params), "--domain-id", str(launch.claim_domain_id()),
               "--shutdown-timeout-s", "10", "--day-timeout-s", "400"]
    result = subprocess.run(command, capture_output=True, text=True, cwd=REPO, env=dict(os.environ), timeout=600)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "the recording may miss messages" not in result.stderr, result.stderr

    bag = open_bag(bag_dir)
    recorded: Counter[str] = Counter()
    log_times, stamps = [], []
    count_messages = []
    store = bag.typestore()
    for topic, type_name, message in bag.iter_raw():
        recorded[topic] += 1
        log_times.append(message.log_time)
        stamps.append(stamp_ns(message.data))
        if topic == topics.DIAGNOSTICS:
            decoded = decode_cdr(store, message.data, type_name)
            if any(n.startswith(PUBLISHED_PREFIX) for n in decoded.counter_names):
                count_messages.append(decoded)
    # One count per node process: the DSO and per EVA its EV host, allocator and agent.
    assert len(count_messages) == 13
    published = published_counts(count_messages)
    published[topics.DIAGNOSTICS] += len(count_messages)  # the count messages themselves
    # Every graph topic; rclpy's own (/parameter_events) are not v2g_interfaces and not recorded.
    planned = {name for name, _, _ in planned_topics(log_dir / launch.DAY_FILE, batched=False)}
    assert set(published) - planned == {"/parameter_events"}
    assert dict(recorded) == {t: n for t, n in published.items() if t in planned}
    assert sum(recorded[t] for t in recorded if "/pos/" in t) > 1000  # the rounds' messages are in
    # Logged as they came, not in a late rush: the log times span the day as its publication stamps do
    # (a recorder that matched late squeezed a 13 s day into 4 s of log time, 0.3 of it; under CI load a
    # recorder matching each topic as it came spanned 15.1 s of an 18.8 s day, 0.8). How far the log lags
    # the stamps depends on the machine's load, so it is not bounded here.
    log_times, stamps = np.array(log_times), np.array(stamps)
    assert (log_times.max() - log_times.min()) >= 0.6 * (stamps.max() - stamps.min())
    assert (stamps.max() - stamps.min()) / 1e9 >= 20 * PACED["slot_period_s"]

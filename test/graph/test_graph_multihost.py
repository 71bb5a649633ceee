"""The graph over a network: the DSO and the agents on one host, each EVA's allocator and EV host on
its own, every host a network namespace joined to the others by a veth pair on a bridge
(graph/netns.py: link-local addresses, no route elsewhere, UDP only, no shared memory). Each host
runs its share with `v2g bringup --plan FILE --host NAME`.

- network and discovery-server: the day equals the in-process day, as the single-host graph does
  (test_graph_parity.py);
- a site's link down for a few slots: the DSO closes those slots without the EVA (docs/graph.md,
  "an allocator's ledger or EvaState": 0 kW, counted in timed_out_slots); once the link is back the
  EVA takes part again and the day completes. (A graph talking through shared memory, which every
  namespace of the machine shares, would not notice the cut.)

Skipped where network namespaces cannot be made (not root, no `ip`). The fixture deletes the
namespaces (and with them every link) when the test ends, also on failure.
"""

from __future__ import annotations

import json
import signal

import numpy as np
import pytest
import yaml

pytest.importorskip("v2g_interfaces.msg", reason="v2g_interfaces not built (scripts/bootstrap)")

from graph_harness import next_domain_id, small_config, write_params  # noqa: E402
from test_graph_parity import SEED, in_process_day  # noqa: E402

from v2g_ros.graph import deployment, netns, transport  # noqa: E402
from v2g_ros.graph.probe import GraphProbe  # noqa: E402

N_EVA = 4
HOSTS = ["control", *(f"site_{g}" for g in range(N_EVA))]
DAY_TIMEOUT_S = 300.0
# The link-failure day: short waits, so the slots the DSO closes without the cut EVA pass quickly
# (nested as lockstep.check_timeout_nesting asks: 6 > 2 + 4 x 0.75 and 6 > 2).
FAST_TIMEOUTS = dict(slot_timeout_s=6.0, ev_timeout_s=2.0, agent_timeout_s=2.0, pos_round_timeout_s=0.75)
CUT_EVA = 1
CUT_AT_SLOT = 4
CUT_SLOTS = 3
WALL_TIME_SCALE = 2400.0  # an hourly slot in 1.5 s


@pytest.fixture
def lab():
    reason = netns.available()
    if reason:
        pytest.skip(f"the multi-host tests need network namespaces: {reason}")
    network = netns.LabNetwork(list(HOSTS))
    try:
        yield network.create()
    finally:
        network.remove()


def write_plan(lab, directory, kind: str) -> tuple:
    domain_id = next_domain_id()
    plan_path = directory / "plan.yaml"
    plan_path.write_text(yaml.safe_dump(lab.graph_plan(kind, domain_id, N_EVA)))
    return plan_path, domain_id


def run_hosts(lab, plan_path, config, log_root, params_files=(), during=None) -> None:
    """Start every host's bringup, run during() (if given) while the day runs, wait for every host;
    always stop what still runs."""
    from v2g_ros.core.config import load_config
    from v2g_ros.core.days import build_day
    from v2g_ros.graph.signing import make_key_set

    # one key set for every host, as a deployment copies it (docs/deployment.md)
    keys = make_key_set(log_root / "keys", build_day(load_config(config), SEED))
    options = ["--config", str(config), "--seed", str(SEED), "--policy", "uncontrolled", "--keys", str(keys),
               "--day-timeout-s", str(DAY_TIMEOUT_S), "--shutdown-timeout-s", "5"]
    for path in params_files:
        options += ["--params-file", str(path)]
    bringups = lab.start_bringups(plan_path, options, log_root)
    try:
        if during is not None:
            during()
        codes = {host: process.wait(timeout=DAY_TIMEOUT_S + 60) for host, process in bringups.items()}
    finally:
        for process in bringups.values():
            if process.poll() is None:
                process.send_signal(signal.SIGINT)
                process.wait(timeout=30)
    logs = {host: (log_root / f"{host}.log").read_text() for host in bringups}
    assert codes == dict.fromkeys(HOSTS, 0), "\n".join(f"---- {h}:\n{text[-1500:]}" for h, text in logs.items())


def results(log_root) -> tuple[dict, list]:
    dso = json.loads((log_root / "control" / "dso_result.json").read_text())
    return dso, [dict(np.load(log_root / f"site_{g}" / f"eva_{g}.npz")) for g in range(N_EVA)]


@pytest.mark.parametrize("kind", [transport.NETWORK, transport.DISCOVERY_SERVER])
def test_namespaced_day_equals_in_process_day(tmp_path, lab, kind):
    config = small_config(tmp_path)
    plan_path, _ = write_plan(lab, tmp_path, kind)
    run_hosts(lab, plan_path, config, tmp_path / "hosts")
    dso, evas = results(tmp_path / "hosts")
    _, expected = in_process_day(config, "uncontrolled")
    assert dso["timed_out_slots"] == []
    np.testing.assert_allclose(np.array(dso["eva_power_kw"]), expected.eva_power_kw, rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.array(dso["grid_load_kw"]), expected.grid_load_kw, rtol=0, atol=1e-9)
    for key in ("F1", "F2", "F3"):
        assert dso[key] == pytest.approx(expected.indices[key], abs=1e-6)
    assert dso["violations"] == int(expected.indices["violation_steps"])
    for eva in evas:
        np.testing.assert_allclose(eva["power_kw"], expected.ev_power_kw[eva["ev_ids"]], rtol=0, atol=1e-9)
    # No host reached another through shared memory or loopback: every site's nodes were heard over
    # its link, which carried traffic both ways.
    for host in HOSTS:
        counters = lab.link_counters(host)
        assert counters["sent_packets"] > 0 and counters["received_packets"] > 0
    if kind == transport.DISCOVERY_SERVER:
        assert "Server started" in (tmp_path / "hosts" / "control" / f"{deployment.SERVER_PROCESS}.log").read_text()


def test_site_link_down_for_slots_then_back(tmp_path, lab):
    config = small_config(tmp_path)
    plan_path, domain_id = write_plan(lab, tmp_path, transport.NETWORK)
    # The DSO on the wall clock (a slot every 1.5 s): a lost EVA is not waited for, so in lockstep the
    # other EVAs would finish the day before the link comes back.
    params = write_params(tmp_path, "fast.yaml", dict(FAST_TIMEOUTS, clock="wall", time_scale=WALL_TIME_SCALE))
    control = lab.addresses["control"]
    setting = transport.Transport(transport.NETWORK, control, tuple(lab.addresses.values()))
    cut_host = f"site_{CUT_EVA}"

    def cut_link_for_slots():
        probe = GraphProbe(domain_id, setting=setting, command_prefix=tuple(lab.host_command("control", [])))
        try:
            probe.wait_for_slot(CUT_AT_SLOT, timeout_s=DAY_TIMEOUT_S)
            lab.set_link(cut_host, up=False)
            probe.wait_for_slot(CUT_AT_SLOT + CUT_SLOTS, timeout_s=DAY_TIMEOUT_S)
            lab.set_link(cut_host, up=True)
        finally:
            lab.set_link(cut_host, up=True)
            probe.close()

    run_hosts(lab, plan_path, config, tmp_path / "hosts", params_files=[params], during=cut_link_for_slots)
    dso, evas = results(tmp_path / "hosts")
    eva_power = np.array(dso["eva_power_kw"])  # (EVA, slot)
    n_slots = eva_power.shape[1]
    # The DSO opened slots without EVA 1's report while the link was down (each such opening k
    # closes slot k - 1 with the EVA's delivered power counted 0 kW) ...
    timed_out = sorted(set(dso["timed_out_slots"]))
    assert timed_out, "no slot timed out while a site's link was down"
    assert CUT_AT_SLOT <= timed_out[0] and timed_out[-1] <= CUT_AT_SLOT + CUT_SLOTS + 1, timed_out
    assert np.all(eva_power[CUT_EVA, [k - 1 for k in timed_out]] == 0.0)
    # ... and once it was back the EVA took part again: no later slot timed out, its allocator
    # finished the day (its result is written) and the DSO counted power it delivered (the
    # uncontrolled policy charges every plugged EV).
    assert timed_out[-1] < n_slots - 1
    assert np.any(eva_power[CUT_EVA, timed_out[-1]:] > 0.0)
    # The EVs applied the budgets of the missed slots once the link was back (0 kW, as the DSO
    # counted them), all but the budget of the slot in progress when the link went down, which
    # the DSO had sent: the one slot where the DSO and the EVA disagree (docs/deployment.md).
    applied = evas[CUT_EVA]["power_kw"].sum(axis=0)
    differ = np.flatnonzero(~np.isclose(applied, eva_power[CUT_EVA], rtol=0, atol=1e-9))
    assert set(differ) <= {timed_out[0] - 1}, differ

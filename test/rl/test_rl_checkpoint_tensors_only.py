"""Policy files and training states load as tensors only: a crafted pickle is refused without running
(every load path: the torch-free reader, torch's weights_only reader, the training state), and the
tensors of a policy file are checked by name, shape and dtype against the policy before use."""

from __future__ import annotations

import io
import pickle
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

from v2g_ros.rl.checkpoint import (TRAINING_STATE_FORMAT, CheckpointError,
                                   load_policy, load_policy_checkpoint, load_training_state, policy_layout,
                                   read_policy_bytes, read_policy_file, save_atomically, save_policy_checkpoint)
from v2g_ros.rl.networks import GaussianPolicy
from v2g_ros.rl.normalizer import RunningNormalizer

N_AGENTS, OBS_DIM, HIDDEN = 2, 28, (8, 5)


class WriteMarkerOnLoad:
    """Unpickling this runs code (builtins.exec writes a marker file): what a forged file would carry."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (exec, (f"open({str(self.marker)!r}, 'w').write('code ran')",))


def policy_parts(seed: int = 0):
    torch.manual_seed(seed)
    policies = [GaussianPolicy(OBS_DIM, 1, HIDDEN, -0.5).state_dict() for _ in range(N_AGENTS)]
    normalizer = RunningNormalizer.zeros((N_AGENTS, OBS_DIM))
    normalizer.update(np.random.default_rng(seed).normal(size=(20, N_AGENTS, OBS_DIM)))
    return policies, normalizer


def valid_policy(path: Path) -> Path:
    policies, normalizer = policy_parts()
    return save_policy_checkpoint(path, "macpo", N_AGENTS, OBS_DIM, {"hidden_sizes": list(HIDDEN)}, policies,
                                  normalizer, metadata={"version": 3})


def policy_dict(path: Path) -> dict:
    return torch.load(valid_policy(path), weights_only=True)


def test_policy_layout_is_the_gaussian_policy_state_dict():
    state = GaussianPolicy(OBS_DIM, 1, HIDDEN, -0.5).state_dict()
    assert policy_layout(OBS_DIM, HIDDEN) == {name: tuple(t.shape) for name, t in state.items()}
    assert all(t.dtype == torch.float32 for t in state.values())


def test_crafted_policy_file_is_refused_by_every_reader_without_running(tmp_path):
    marker = tmp_path / "marker"
    path = tmp_path / "evil.pt"
    data = policy_dict(tmp_path / "valid.pt")
    data["metadata"] = {"note": WriteMarkerOnLoad(marker)}  # otherwise a valid policy file, written by torch.save
    torch.save(data, path)
    for read in (load_policy, read_policy_file):
        with pytest.raises(pickle.UnpicklingError, match=r"evil\.pt: refusing global builtins\.exec"):
            read(path)
    with pytest.raises(CheckpointError, match=r"evil\.pt: refused, a policy file holds only tensors and plain values "
                                              r"\(Unsupported global: GLOBAL exec was not an allowed global by default\)$"):
        load_policy_checkpoint(path)
    with pytest.raises(pickle.UnpicklingError, match=r"PolicyUpdate weights: refusing global builtins\.exec"):
        read_policy_bytes(path.read_bytes(), "PolicyUpdate weights")
    assert not marker.exists()
    torch.load(path, weights_only=False)  # the control: unrestricted unpickling does run the code
    assert marker.read_text() == "code ran"


def test_crafted_training_state_is_refused_in_one_line_without_running(tmp_path):
    marker = tmp_path / "marker"
    path = tmp_path / "training_state.pt"
    torch.save({"format": TRAINING_STATE_FORMAT, "episode": 3, "config": WriteMarkerOnLoad(marker)}, path)
    with pytest.raises(CheckpointError, match=r"training_state\.pt: refused, a training state holds only tensors") as error:
        load_training_state(path)
    assert "\n" not in str(error.value)
    assert not marker.exists()
    with pytest.raises(CheckpointError, match=r"nowhere\.pt: no training state there"):
        load_training_state(tmp_path / "nowhere.pt")


def test_valid_policy_reads_alike_from_file_bytes_and_torch(tmp_path):
    path = valid_policy(tmp_path / "policy.pt")
    from_bytes = read_policy_bytes(path.read_bytes(), "payload", n_agents=N_AGENTS, obs_dim=OBS_DIM)
    with_torch = load_policy_checkpoint(path, n_agents=N_AGENTS, obs_dim=OBS_DIM)
    for numpy_state, torch_state in zip(from_bytes["policies"], with_torch["policies"]):
        assert all(np.array_equal(numpy_state[k], torch_state[k].numpy()) for k in torch_state)
    obs = np.random.default_rng(4).normal(size=(N_AGENTS, OBS_DIM))
    assert np.array_equal(load_policy(path)(obs), load_policy(path, n_agents=N_AGENTS, obs_dim=OBS_DIM)(obs))


def edited(tmp_path: Path, name: str, edit) -> Path:
    data = policy_dict(tmp_path / f"{name}_base.pt")
    edit(data)
    path = tmp_path / f"{name}.pt"
    torch.save(data, path)
    return path


def _set_policy_tensor(name, value):
    def edit(data):
        data["policies"][1][name] = value
    return edit


@pytest.mark.parametrize("name, edit, message", [
    ("float64", _set_policy_tensor("log_std", torch.zeros(1, dtype=torch.float64)),
     r"policies\[1\]\['log_std'\] is float64 of shape \(1,\), expected float32 of shape \(1,\)"),
    ("shape", _set_policy_tensor("mean_net.2.weight", torch.zeros(5, 9)),
     r"policies\[1\]\['mean_net.2.weight'\] is float32 of shape \(5, 9\), expected float32 of shape \(5, 8\)"),
    ("nan", _set_policy_tensor("mean_net.0.bias", torch.full((8,), float("nan"))),
     r"policies\[1\]\['mean_net.0.bias'\] holds values that are not finite"),
    ("extra", _set_policy_tensor("hook", torch.zeros(1)), r"policies\[1\] holds \[.*'hook'.*\], expected exactly"),
    ("not_tensor", _set_policy_tensor("log_std", [0.0]), r"policies\[1\]\['log_std'\] is a list, expected a float32"),
    ("count", lambda d: d["policies"].pop(), r"key 'policies' holds 1 entries, expected a list of 2 state dicts"),
    ("hidden", lambda d: d["config"].update(hidden_sizes=[8]), r"policies\[0\] holds .*expected exactly"),
    ("normalizer", lambda d: d["obs_normalizer"].update(mean=torch.zeros(2, 27, dtype=torch.float64)),
     r"obs_normalizer\['mean'\] is float64 of shape \(2, 27\), expected float64 of shape \(2, 28\)"),
    ("algo", lambda d: d.update(algo="dqn"), r"key 'algo' = 'dqn', expected 'macpo' or 'ppo'"),
])
def test_tensors_not_matching_the_policy_are_refused_by_name(tmp_path, name, edit, message):
    path = edited(tmp_path, name, edit)
    for read in (load_policy, load_policy_checkpoint, lambda p: read_policy_bytes(p.read_bytes(), str(p))):
        with pytest.raises(ValueError, match=rf"{name}\.pt: {message}"):
            read(path)


def test_a_policy_for_other_dimensions_than_the_caller_needs_is_refused(tmp_path):
    path = valid_policy(tmp_path / "policy.pt")
    with pytest.raises(ValueError, match=r"policy\.pt: key 'n_agents' = 2, this policy needs 4"):
        load_policy(path, n_agents=4)
    with pytest.raises(ValueError, match=r"policy\.pt: key 'obs_dim' = 28, this policy needs 30"):
        load_policy_checkpoint(path, obs_dim=30)


def test_compressed_records_and_non_zip_bytes_are_refused(tmp_path):
    path = valid_policy(tmp_path / "policy.pt")
    packed = io.BytesIO()
    with zipfile.ZipFile(path) as source, zipfile.ZipFile(packed, "w", zipfile.ZIP_DEFLATED) as target:
        for info in source.infolist():
            target.writestr(info.filename, source.read(info.filename))
    with pytest.raises(ValueError, match=r"payload: record \S+ is compressed"):
        read_policy_bytes(packed.getvalue(), "payload")
    with pytest.raises(ValueError, match=r"payload: not a torch.save zip file \(5 bytes"):
        read_policy_bytes(b"hello", "payload")


class Unpicklable:
    def __reduce__(self):
        raise RuntimeError("disk full")  # torch.save fails half-way through writing


def test_a_save_that_fails_half_way_leaves_the_previous_file(tmp_path):
    path = tmp_path / "state.pt"
    save_atomically({"a": torch.arange(3)}, path)
    with pytest.raises(RuntimeError, match="disk full"):
        save_atomically({"a": torch.arange(5), "b": Unpicklable()}, path)
    assert torch.equal(torch.load(path, weights_only=True)["a"], torch.arange(3))
    assert [p.name for p in tmp_path.iterdir()] == ["state.pt"]  # no temporary file left behind

"""The torch-free policy reader (v2g_ros.rl.checkpoint.read_torch_file / load_policy) against torch.load.

The reader must give exactly torch.load's values (dtype, shape, every element) for the shipped
checkpoints and for freshly saved files (views with storage offsets and strides, shared storages,
every numpy-representable dtype, big-endian storages); load_policy's actions must equal, to the
last bit, those of the policy built from torch.load's tensors; a process where torch cannot be
imported must still load and act; and any global outside the allowed tensor machinery is refused,
as are malformed tensors and records, each with the file's name.
"""

from __future__ import annotations

import codecs
import collections
import io
import json
import pickle
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

from v2g_ros.rl.checkpoint import (CheckpointError, LoadedPolicy, load_policy, load_policy_checkpoint, read_policy_file,
                                   read_torch_file, save_policy_checkpoint)
from v2g_ros.rl.networks import GaussianPolicy
from v2g_ros.rl.normalizer import RunningNormalizer

REPO = Path(__file__).resolve().parents[2]
SHIPPED = [REPO / "checkpoints" / "macpo_default.pt", REPO / "checkpoints" / "ppo_bl5_default.pt"]
N_AGENTS, OBS_DIM = 4, 28


def assert_same_values(torch_value, numpy_value, where="root"):
    """numpy_value is torch_value with every tensor replaced by an equal numpy array."""
    if isinstance(torch_value, torch.Tensor):
        expected = torch_value.numpy()
        assert isinstance(numpy_value, np.ndarray), f"{where}: {type(numpy_value).__name__}, expected an array"
        assert numpy_value.dtype == expected.dtype, f"{where}: dtype {numpy_value.dtype} != {expected.dtype}"
        assert numpy_value.shape == expected.shape, f"{where}: shape {numpy_value.shape} != {expected.shape}"
        assert np.array_equal(numpy_value, expected, equal_nan=expected.dtype.kind in "fc"), f"{where}: values differ"
    elif isinstance(torch_value, dict):
        assert type(numpy_value) is type(torch_value) and list(numpy_value) == list(torch_value), where
        for key in torch_value:
            assert_same_values(torch_value[key], numpy_value[key], f"{where}[{key!r}]")
    elif isinstance(torch_value, (list, tuple)):
        assert type(numpy_value) is type(torch_value) and len(numpy_value) == len(torch_value), where
        for i, (a, b) in enumerate(zip(torch_value, numpy_value)):
            assert_same_values(a, b, f"{where}[{i}]")
    else:
        assert type(numpy_value) is type(torch_value) and numpy_value == torch_value, f"{where}: {numpy_value!r}"


def random_observations(seed: int, batch: int = 500) -> np.ndarray:
    rng = np.random.default_rng(seed)
    # raw observations span loads of ~1000 kW down to fractions: scale each feature differently
    return rng.normal(size=(batch, N_AGENTS, OBS_DIM)) * rng.uniform(0.01, 2000.0, size=OBS_DIM)


def small_policy_checkpoint(path: Path, seed: int = 0) -> Path:
    torch.manual_seed(seed)
    policies = [GaussianPolicy(OBS_DIM, 1, (8, 5), -0.5).state_dict() for _ in range(N_AGENTS)]
    normalizer = RunningNormalizer.zeros((N_AGENTS, OBS_DIM))
    normalizer.update(random_observations(seed, batch=50))
    return save_policy_checkpoint(path, "macpo", N_AGENTS, OBS_DIM, {"hidden_sizes": [8, 5], "seed": seed},
                                  policies, normalizer, metadata={"episodes": 3, "note": "small"})


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_shipped_checkpoints_read_exactly_as_torch_load(path):
    assert_same_values(torch.load(path, map_location="cpu", weights_only=True), read_torch_file(path))


def test_fresh_policy_checkpoint_reads_exactly_as_torch_load(tmp_path):
    path = small_policy_checkpoint(tmp_path / "small.pt")
    assert_same_values(load_policy_checkpoint(path), read_policy_file(path))


def test_views_shared_storages_and_dtypes_read_exactly_as_torch_load(tmp_path):
    base = torch.arange(60, dtype=torch.float64).reshape(6, 10)
    tensors = {
        "offset_slice": base[2:5, 3:9],  # storage offset 23, strides (10, 1)
        "transposed": base.t(),  # strides (1, 10)
        "every_other": base.reshape(-1)[1::2],  # offset 1, stride 2
        "scalar": torch.tensor(3.25),
        "empty": torch.zeros((0, 4)),
        "nan_inf": torch.tensor([float("nan"), float("inf"), -0.0]),
    }
    for dtype in (torch.float32, torch.float16, torch.int64, torch.int32, torch.int16, torch.int8, torch.uint8,
                  torch.bool, torch.complex64, torch.complex128):
        tensors[str(dtype)] = (torch.arange(-6, 6).reshape(3, 4) * 7).to(dtype)[:, 1:]
    payload = {"tensors": tensors, "nested": [tensors["transposed"], (1, 2.5, "x", None, True)],
               "plain": [{1, 2}, 1 + 2j, b"\x00\xffbytes", bytearray(b"ab")]}
    path = tmp_path / "views.pt"
    torch.save(payload, path)
    loaded, expected = read_torch_file(path), torch.load(path, weights_only=True)
    assert_same_values(expected["tensors"], loaded["tensors"], "tensors")
    assert_same_values(expected["nested"], loaded["nested"], "nested")
    assert loaded["plain"] == payload["plain"] == expected["plain"]
    # every tensor is an independent array, as after torch.load, though several shared one storage
    loaded["tensors"]["offset_slice"][0, 0] = -1.0
    assert loaded["tensors"]["transposed"][3, 2] == 23.0


def swap_to_big_endian(source: Path, target: Path) -> None:
    """Rewrite a little-endian torch zip as the big-endian file a big-endian machine would save."""
    dtypes = {}  # storage key -> element dtype, from the pickle's persistent ids

    class AnyGlobal:  # a callable stand-in for every global: the storage keys are all this needs
        def __init__(self, name):
            self.name = name

        def __call__(self, *args):
            return None

    class KeyCollector(pickle.Unpickler):
        def find_class(self, module, name):
            return AnyGlobal(name)

        def persistent_load(self, pid):
            _, storage_type, key, _, _ = pid
            dtypes[key] = {"DoubleStorage": "<f8", "LongStorage": "<i8", "FloatStorage": "<f4"}[storage_type.name]

    with zipfile.ZipFile(source) as archive, zipfile.ZipFile(target, "w", zipfile.ZIP_STORED) as out:
        prefix = archive.namelist()[0].split("/")[0]
        with archive.open(f"{prefix}/data.pkl") as pickled:
            KeyCollector(pickled).load()
        for name in archive.namelist():
            data = archive.read(name)
            if name == f"{prefix}/byteorder":
                data = b"big"
            elif name.startswith(f"{prefix}/data/"):
                data = np.frombuffer(data, dtype=dtypes[name.rsplit("/", 1)[1]]).byteswap().tobytes()
            out.writestr(name, data)


def test_big_endian_storages_read_exactly_as_torch_load(tmp_path):
    little = tmp_path / "little.pt"
    torch.save({"a": torch.arange(12, dtype=torch.float64).reshape(3, 4).t(), "b": torch.arange(5) * 10**12,
                "c": torch.linspace(-1, 1, 7, dtype=torch.float32)}, little)
    big = tmp_path / "big.pt"
    swap_to_big_endian(little, big)
    expected = torch.load(little, weights_only=True)
    assert_same_values(expected, read_torch_file(big))
    torch_big = torch.load(big, weights_only=True)  # torch agrees that the rewrite holds the same tensors
    assert all(torch.equal(torch_big[key], expected[key]) for key in expected)


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_actions_equal_the_torch_load_path_to_the_last_bit(path):
    reference = LoadedPolicy(load_policy_checkpoint(path))
    policy = load_policy(path)
    obs = random_observations(7)
    assert np.array_equal(policy(obs).view(np.uint64), reference(obs).view(np.uint64))
    assert np.array_equal(policy(obs[0]).view(np.uint64), reference(obs[0]).view(np.uint64))


def test_fresh_checkpoint_actions_equal_the_torch_load_path(tmp_path):
    path = small_policy_checkpoint(tmp_path / "small.pt", seed=3)
    obs = random_observations(11)
    actions = load_policy(path)(obs)
    assert np.array_equal(actions.view(np.uint64), LoadedPolicy(load_policy_checkpoint(path))(obs).view(np.uint64))
    assert actions.shape == (len(obs), N_AGENTS) and np.all(np.abs(actions) <= 1.0)


RULE_CORRECTING = [REPO / "checkpoints" / name for name in ("macpo_deadline.pt", "macpo_imitation.pt")]


@pytest.mark.parametrize("path", SHIPPED + RULE_CORRECTING, ids=lambda p: p.name)
def test_own_action_is_the_agents_entry_of_the_all_agents_call_to_the_last_bit(path):
    """An eva_agent knows only its own row: own_action(obs, i) is entry i of the call on every row set to obs."""
    policy = load_policy(path)
    rng = np.random.default_rng(5)
    for obs in rng.normal(size=(20, policy.obs_dim)) * rng.uniform(0.01, 2.0, size=policy.obs_dim):
        everyone = policy(np.tile(obs, (policy.n_agents, 1)))
        own = [policy.own_action(obs, agent) for agent in range(policy.n_agents)]
        assert np.array_equal(np.array(own).view(np.uint64), everyone.view(np.uint64))
    if policy.algo == "macpo":  # each agent's own network: the entries differ, so a wrong network would show
        assert len(set(own)) == policy.n_agents
    with pytest.raises(ValueError, match=rf"expected \({policy.obs_dim},\)"):
        policy.own_action(np.zeros(policy.obs_dim + 1), 0)


def test_legacy_torch_format_still_loads(tmp_path):
    zip_path = small_policy_checkpoint(tmp_path / "small.pt", seed=5)
    legacy = tmp_path / "legacy.pt"
    torch.save(torch.load(zip_path, weights_only=True), legacy, _use_new_zipfile_serialization=False)
    assert not zipfile.is_zipfile(legacy)
    obs = random_observations(13, batch=20)
    assert np.array_equal(load_policy(legacy)(obs), load_policy(zip_path)(obs))


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_policy_loads_and_acts_where_torch_cannot_be_imported(tmp_path, path):
    obs = random_observations(17, batch=3)
    obs_file = tmp_path / "obs.npy"
    np.save(obs_file, obs)
    script = (
        "import sys, json\n"
        "sys.modules['torch'] = None  # any `import torch` now raises ImportError\n"
        "import numpy as np\n"
        "from v2g_ros.rl.checkpoint import load_policy\n"
        f"actions = load_policy({str(path)!r})(np.load({str(obs_file)!r}))\n"
        "print(json.dumps({'actions': actions.tolist(),\n"
        "                  'torch_modules': sorted(m for m in sys.modules if m.startswith('torch.'))}))\n"
    )
    done = subprocess.run([sys.executable, "-c", script], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout)
    assert result["torch_modules"] == []
    assert np.array_equal(np.array(result["actions"]), load_policy(path)(obs))


class EvalOnLoad:
    """Pickles as a call of builtins.eval: a file that would run code if unpickled unrestricted."""

    def __reduce__(self):
        return (eval, ("1 / 0",))


def torch_zip_with_pickle(path: Path, payload: bytes) -> Path:
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("archive/data.pkl", payload)
        archive.writestr("archive/byteorder", "little")
    return path


def test_disallowed_global_is_refused_by_name(tmp_path):
    path = torch_zip_with_pickle(tmp_path / "evil.pt", pickle.dumps({"format": "v2g_ros.policy", "x": EvalOnLoad()},
                                                                    protocol=2))
    with pytest.raises(pickle.UnpicklingError, match=r"evil\.pt: refusing global builtins\.eval"):
        load_policy(path)


def test_numpy_scalar_in_metadata_is_refused_with_what_to_do(tmp_path):
    path = tmp_path / "numpy_meta.pt"
    torch.manual_seed(0)
    save_policy_checkpoint(path, "macpo", 1, OBS_DIM, {}, [GaussianPolicy(OBS_DIM, 1, (4,), -0.5).state_dict()],
                           RunningNormalizer.zeros((1, OBS_DIM)), metadata={"best_cost": np.float64(1.5)})
    with pytest.raises(pickle.UnpicklingError, match=r"numpy_meta\.pt: refusing global numpy\..*"
                                                     r"Re-save it with save_policy_checkpoint .*no numpy scalars"):
        load_policy(path)
    with pytest.raises(CheckpointError, match=r"numpy_meta\.pt: refused, .*numpy"):  # torch's weights_only reader too
        load_policy_checkpoint(path)


class EncodeWith:
    """Pickles as _codecs.encode(text, codec), the call protocol 2 writes for bytes (with 'latin1')."""

    def __init__(self, text, codec: str):
        self.text, self.codec = text, codec

    def __reduce__(self):
        return (codecs.encode, (self.text, self.codec))


@pytest.mark.parametrize("text, codec", [("abc", "rot13"), ("abc", "utf-8"), (b"abc", "latin1")])
def test_codecs_encode_other_than_latin1_text_is_refused(tmp_path, text, codec):
    path = torch_zip_with_pickle(tmp_path / "codec.pt", pickle.dumps({"b": EncodeWith(text, codec)}, protocol=2))
    with pytest.raises(pickle.UnpicklingError, match=rf"codec\.pt: refusing _codecs\.encode\(\w+, '{codec}'\)"):
        read_torch_file(path)
    latin1 = torch_zip_with_pickle(tmp_path / "latin1.pt", pickle.dumps({"b": EncodeWith("\x00\xff", "latin1")},
                                                                          protocol=2))
    assert read_torch_file(latin1) == {"b": b"\x00\xff"}


def test_unsupported_tensor_dtype_is_refused_by_name(tmp_path):
    path = tmp_path / "bf16.pt"
    torch.save({"w": torch.ones(3, dtype=torch.bfloat16)}, path)
    with pytest.raises(pickle.UnpicklingError, match=r"refusing global torch\.BFloat16Storage.*"
                                                     r"loads with load_policy_checkpoint, which needs torch"):
        read_torch_file(path)
    assert torch.load(path, weights_only=True)["w"].dtype == torch.bfloat16  # the path the message names


STORAGE = object()  # stands for one storage in the hand-made pickle below


class TensorCall:
    """Pickles as torch.save does a tensor: _rebuild_tensor_v2(storage, offset, size, stride, ...)."""

    def __init__(self, offset: int, size: tuple, stride: tuple):
        self.args = (STORAGE, offset, size, stride, False, collections.OrderedDict())

    def __reduce__(self):
        return (torch._utils._rebuild_tensor_v2, self.args)


class StoragePickler(pickle.Pickler):
    def persistent_id(self, obj):
        return ("storage", torch.FloatStorage, "0", "cpu", 4) if obj is STORAGE else None


@pytest.mark.parametrize("offset, size, stride", [(0, (6,), (1,)), (3, (2,), (1,)), (0, (2, 2), (1, 3))])
def tensor_file(path: Path, offset: int, size: tuple, stride: tuple, with_storage: bool = True) -> Path:
    """A torch zip whose one tensor views a 4-element float32 storage [0, 1, 2, 3] as given."""
    buffer = io.BytesIO()
    StoragePickler(buffer, protocol=2).dump({"w": TensorCall(offset, size, stride)})
    torch_zip_with_pickle(path, buffer.getvalue())
    if with_storage:
        with zipfile.ZipFile(path, "a") as archive:
            archive.writestr("archive/data/0", np.arange(4, dtype="<f4").tobytes())
    return path


@pytest.mark.parametrize("offset, size, stride", [(0, (6,), (1,)), (3, (2,), (1,)), (0, (2, 2), (1, 3))])
def test_tensor_outside_its_storage_is_refused(tmp_path, offset, size, stride):
    with pytest.raises(pickle.UnpicklingError, match=r"broken\.pt: .*reaches outside its storage of 4 elements"):
        read_torch_file(tensor_file(tmp_path / "broken.pt", offset, size, stride))
    inside = tensor_file(tmp_path / "inside.pt", 1, (3,), (1,))  # up to the last element
    assert np.array_equal(read_torch_file(inside)["w"], np.array([1.0, 2.0, 3.0], dtype=np.float32))


@pytest.mark.parametrize("offset, size, stride", [(0, (-1,), (1,)), (0, (0, -2), (1, 1)), (-1, (2,), (1,)),
                                                  (0, (2,), (-1,)), (0, (2.0,), (1,))])
def test_negative_or_non_integer_tensor_geometry_is_refused_by_file(tmp_path, offset, size, stride):
    with pytest.raises(pickle.UnpicklingError, match=r"negative\.pt: tensor .* negative or non-integer entry"):
        read_torch_file(tensor_file(tmp_path / "negative.pt", offset, size, stride))


def test_huge_stride_zero_view_is_refused_before_allocating(tmp_path):
    path = tensor_file(tmp_path / "expanded.pt", 0, (10**12,), (0,))  # 4 TB of float32 if copied
    with pytest.raises(pickle.UnpicklingError, match=r"expanded\.pt: tensor of size \(1000000000000,\) .* "
                                                     r"more than its storage of 4 .* 16777216"):
        read_torch_file(path)
    assert np.array_equal(read_torch_file(tensor_file(tmp_path / "small.pt", 2, (3, 2), (0, 1)))["w"],
                          np.array([[2.0, 3.0]] * 3, dtype=np.float32))  # a modest overlapping view still reads


def test_expanded_tensor_reads_exactly_as_torch_load(tmp_path):
    path = tmp_path / "expand.pt"
    torch.save({"w": torch.arange(3.0).expand(5, 3)}, path)  # stride (0, 1): 15 elements on a storage of 3
    assert_same_values(torch.load(path, weights_only=True), read_torch_file(path))


def test_missing_storage_record_is_reported_by_file_and_record(tmp_path):
    with pytest.raises(ValueError, match=r"nodata\.pt: the pickle refers to storage '0' .* no record archive/data/0"):
        read_torch_file(tensor_file(tmp_path / "nodata.pt", 0, (2,), (1,), with_storage=False))


def test_missing_or_malformed_format_version_is_reported(tmp_path):
    path = tmp_path / "noversion.pt"
    torch.save({"format": "v2g_ros.policy"}, path)
    for load in (load_policy, load_policy_checkpoint):
        with pytest.raises(ValueError, match=r"noversion\.pt: key 'format_version' is missing"):
            load(path)
    torch.save({"format": "v2g_ros.policy", "format_version": "1"}, path)
    with pytest.raises(ValueError, match=r"noversion\.pt: key 'format_version' is '1', expected an integer"):
        load_policy(path)


def test_not_a_policy_file_is_reported(tmp_path):
    path = tmp_path / "other.pt"
    torch.save({"format": "something.else"}, path)
    with pytest.raises(ValueError, match=r"not a v2g_ros.policy checkpoint"):
        load_policy(path)
    with pytest.raises(FileNotFoundError, match=r"missing.pt does not exist"):
        load_policy(tmp_path / "missing.pt")

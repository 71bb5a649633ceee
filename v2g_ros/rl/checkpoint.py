"""Checkpoints: the shipped policy file and the resumable training state.

Policy checkpoint (what eva_agent and `v2g evaluate` load), a torch file of plain tensors and
Python values (loadable with weights_only=True):
    format "v2g_ros.policy", format_version, package_version, algo ("macpo" | "ppo"),
    n_agents, obs_dim, config (TrainConfig as a dict), policies (list of state_dicts: one per EVA
    for MACPO, one fleet policy for PPO), obs_normalizer {mean, var, count, clip}, metadata.
`load_policy(path)` turns it into a torch-free callable obs (n_agents, 28) -> actions (n_agents,):
the deterministic mean action tanh(MLP(normalised obs)), evaluated in numpy. It reads the file
without importing torch (torch cost each eva_agent process ~195 MB of RSS and ~1.5 s of import):
`read_torch_file` opens torch.save's zip format (`<archive>/data.pkl`, a pickle whose tensors are
torch._utils._rebuild_tensor_v2 calls on persistent storage ids, and `<archive>/data/<key>`, each
storage's raw bytes in `<archive>/byteorder` order) with a restricted Unpickler: tensors become
numpy arrays with the tensor's dtype, storage offset, size and stride; any global outside the
tensor machinery, collections.OrderedDict, a few builtins and _codecs.encode with the 'latin1' codec
(pickled bytes) is refused, and so is a tensor with a negative size, offset or stride, one reaching
outside its storage, an overlapping view of more than 2^24 elements, or a compressed zip record
(torch.save stores records uncompressed; a compressed one could inflate without bound). Files in
torch's legacy (pre-1.6, non-zip) format still load, through torch.load(weights_only=True). Acting
with either policy (MACPO or the PPO fleet policy of BL5, whose features come from rl.fleet) needs
numpy only. `read_policy_bytes` reads the same bytes from memory: the payload of a PolicyUpdate.

Every reader then checks the tensors against the policy they describe before any is used
(`check_policy_tensors`): each state dict has exactly the names and shapes of GaussianPolicy for
obs_dim and config.hidden_sizes (`policy_layout`), float32, the normaliser float64 of shape
(n_policies, obs_dim), all finite, and n_agents / obs_dim equal the caller's where it gives them.

Training state (for --resume, written by `v2g train` at a wall-time interval and at the end): the
algorithm's whole state_dict (policies and critics), optimiser states, both normalisers, the numpy
and torch RNG states and the episode counter, tensors and plain values only, read back with
torch.load(weights_only=True). Both files are written atomically (`save_atomically`).
"""

from __future__ import annotations

import collections
import io
import math
import os
import pickle
import secrets
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np

from v2g_ros.rl.fleet import fleet_observation
from v2g_ros.rl.normalizer import RunningNormalizer

if TYPE_CHECKING:  # torch is imported where a function needs it: reading a policy does not
    import torch

POLICY_FORMAT = "v2g_ros.policy"
POLICY_FORMAT_VERSION = 1
TRAINING_STATE_FORMAT = "v2g_ros.training_state"


class CheckpointError(ValueError):
    """A policy file or training state that cannot be used; the message (one line) names the file and why."""


def package_version() -> str:
    try:
        from importlib.metadata import version

        return version("v2g_ros")
    except Exception:  # running from a source tree that is not pip-installed
        import v2g_ros

        return str(getattr(v2g_ros, "__version__", "unknown"))


def _normalizer_tensors(normalizer: RunningNormalizer) -> dict[str, Any]:
    import torch

    state = normalizer.state_dict()
    return {"mean": torch.as_tensor(state["mean"]), "var": torch.as_tensor(state["var"]),
            "count": state["count"], "clip": state["clip"]}


def save_policy_checkpoint(path: str | Path, algo: str, n_agents: int, obs_dim: int, config: dict[str, Any],
                           policies: list[dict[str, torch.Tensor]], obs_normalizer: RunningNormalizer,
                           metadata: dict[str, Any] | None = None) -> Path:
    return save_atomically({
        "format": POLICY_FORMAT, "format_version": POLICY_FORMAT_VERSION, "package_version": package_version(),
        "algo": algo, "n_agents": int(n_agents), "obs_dim": int(obs_dim), "config": config,
        "policies": [{k: v.detach().clone() for k, v in p.items()} for p in policies],
        "obs_normalizer": _normalizer_tensors(obs_normalizer), "metadata": metadata or {},
    }, Path(path))


def _require_policy_file(path: Path) -> None:
    if not path.is_file():
        raise FileNotFoundError(f"policy checkpoint {path} does not exist (train one with `v2g train`)")


def _checked_policy_data(path: Path | str, data: Any, n_agents: int | None = None,
                         obs_dim: int | None = None) -> dict[str, Any]:
    if not isinstance(data, dict) or data.get("format") != POLICY_FORMAT:
        raise ValueError(f"{path}: not a {POLICY_FORMAT} checkpoint (key 'format' = "
                         f"{data.get('format') if isinstance(data, dict) else type(data).__name__!r})")
    version = data.get("format_version")
    if not isinstance(version, int):
        raise ValueError(f"{path}: key 'format_version' is {'missing' if version is None else repr(version)}, "
                         f"expected an integer (save_policy_checkpoint writes {POLICY_FORMAT_VERSION})")
    if version > POLICY_FORMAT_VERSION:
        raise ValueError(f"{path}: format_version {version} is newer than this code reads ({POLICY_FORMAT_VERSION})")
    check_policy_tensors(path, data, n_agents, obs_dim)
    return data


# The dtypes a policy file holds: GaussianPolicy's parameters (torch's default float32) and
# RunningNormalizer's statistics (float64). A float64 payload would be cast silently by
# load_state_dict and act differently; it is refused instead.
POLICY_PARAMETER_DTYPE = "float32"
NORMALIZER_DTYPE = "float64"
NORMALIZER_KEYS = ("mean", "var", "count", "clip")


def policy_layout(obs_dim: int, hidden_sizes: Sequence[int]) -> dict[str, tuple[int, ...]]:
    """Name -> shape of the state dict of rl.networks.GaussianPolicy(obs_dim, 1, hidden_sizes): the
    learnable log std, and the mean MLP's Linear layers at the even indices of mean_net (a ReLU between
    two of them)."""
    widths = [int(obs_dim), *(int(h) for h in hidden_sizes), 1]
    layout: dict[str, tuple[int, ...]] = {"log_std": (1,)}
    for layer, (n_in, n_out) in enumerate(zip(widths[:-1], widths[1:])):
        layout[f"mean_net.{2 * layer}.weight"] = (n_out, n_in)
        layout[f"mean_net.{2 * layer}.bias"] = (n_out,)
    return layout


def _check_tensor(source: Path | str, key: str, value: Any, shape: tuple[int, ...], dtype: str) -> None:
    """``value`` is a numpy array or a torch tensor of exactly ``shape`` and ``dtype``, all finite."""
    if isinstance(value, np.ndarray):
        found = value.dtype.name
    elif type(value).__module__ == "torch" and type(value).__name__ == "Tensor":  # torch is not imported here
        found = str(value.dtype).removeprefix("torch.")
    else:
        raise ValueError(f"{source}: {key} is a {type(value).__name__}, expected a {dtype} tensor of shape {shape}")
    if found != dtype or tuple(value.shape) != shape:
        raise ValueError(f"{source}: {key} is {found} of shape {tuple(value.shape)}, expected {dtype} of shape {shape}")
    if not np.all(np.isfinite(np.asarray(value))):
        raise ValueError(f"{source}: {key} holds values that are not finite")


def _positive_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value > 0


def check_policy_tensors(source: Path | str, data: dict[str, Any], n_agents: int | None = None,
                         obs_dim: int | None = None) -> None:
    """Refuse a policy checkpoint dict unless its policies and observation normaliser have exactly the
    names, shapes and dtypes of the policy its algo, n_agents, obs_dim and config.hidden_sizes describe
    (and the caller's n_agents and obs_dim, where given), with finite values: checked before any tensor
    is used. One line names the source, the key, what it holds and what was expected."""
    algo = data.get("algo")
    if algo not in ("macpo", "ppo"):
        raise ValueError(f"{source}: key 'algo' = {algo!r}, expected 'macpo' or 'ppo'")
    for key, needed in (("n_agents", n_agents), ("obs_dim", obs_dim)):
        value = data.get(key)
        if not _positive_int(value):
            raise ValueError(f"{source}: key {key!r} = {value!r}, expected a positive integer")
        if needed is not None and value != needed:
            raise ValueError(f"{source}: key {key!r} = {value}, this policy needs {needed}")
    config = data.get("config")
    hidden_sizes = config.get("hidden_sizes") if isinstance(config, dict) else None
    if not (isinstance(hidden_sizes, (list, tuple)) and hidden_sizes and all(map(_positive_int, hidden_sizes))):
        raise ValueError(f"{source}: key 'config.hidden_sizes' = {hidden_sizes!r}, expected a non-empty list of "
                         "positive integers")
    n_policies = data["n_agents"] if algo == "macpo" else 1  # PPO (BL5): one fleet policy
    policies = data.get("policies")
    if not isinstance(policies, list) or len(policies) != n_policies:
        found = f"{len(policies)} entries" if isinstance(policies, list) else type(policies).__name__
        raise ValueError(f"{source}: key 'policies' holds {found}, expected a list of {n_policies} state dicts")
    layout = policy_layout(data["obs_dim"], hidden_sizes)
    for i, state in enumerate(policies):
        if not isinstance(state, dict) or set(state) != set(layout):
            found = sorted(map(str, state)) if isinstance(state, dict) else type(state).__name__
            raise ValueError(f"{source}: policies[{i}] holds {found}, expected exactly {sorted(layout)}")
        for name, shape in layout.items():
            _check_tensor(source, f"policies[{i}][{name!r}]", state[name], shape, POLICY_PARAMETER_DTYPE)
    normalizer = data.get("obs_normalizer")
    if not isinstance(normalizer, dict) or set(normalizer) != set(NORMALIZER_KEYS):
        found = sorted(map(str, normalizer)) if isinstance(normalizer, dict) else type(normalizer).__name__
        raise ValueError(f"{source}: key 'obs_normalizer' holds {found}, expected exactly {list(NORMALIZER_KEYS)}")
    for name in ("mean", "var"):
        _check_tensor(source, f"obs_normalizer[{name!r}]", normalizer[name], (n_policies, data["obs_dim"]),
                      NORMALIZER_DTYPE)
    for name in ("count", "clip"):
        value = normalizer[name]
        if not (isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value) and value >= 0):
            raise ValueError(f"{source}: obs_normalizer[{name!r}] = {value!r}, expected a finite number >= 0")


def load_policy_checkpoint(path: str | Path, n_agents: int | None = None, obs_dim: int | None = None) -> dict[str, Any]:
    """The checkpoint dict with torch tensors (training and the trainer node), read by torch's
    weights_only unpickler (tensors and plain values; any other global is refused before it runs)."""
    path = Path(path)
    _require_policy_file(path)
    return _checked_policy_data(path, _torch_load_tensors(path, "a policy file"), n_agents, obs_dim)


def _torch_load_tensors(path: Path, what: str) -> Any:
    """torch.load(weights_only=True): a file naming any global outside torch's tensors and plain values
    is refused before it runs; CheckpointError with the reason on one line (torch's spans many lines
    and suggests weights_only=False)."""
    import torch

    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as error:
        text = str(error) or type(error).__name__
        reason = text.split("WeightsUnpickler error: ", 1)[-1].split(". ", 1)[0].splitlines()[0]
        raise CheckpointError(f"{path}: refused, {what} holds only tensors and plain values ({reason})") from None


# torch's storage classes as pickled by torch.save (torch.<Name>Storage) -> the numpy dtype of their
# elements. bfloat16 has no numpy dtype: such a file is refused by name.
TORCH_STORAGE_DTYPES = {
    "DoubleStorage": np.float64, "FloatStorage": np.float32, "HalfStorage": np.float16,
    "LongStorage": np.int64, "IntStorage": np.int32, "ShortStorage": np.int16, "CharStorage": np.int8,
    "ByteStorage": np.uint8, "BoolStorage": np.bool_,
    "ComplexDoubleStorage": np.complex128, "ComplexFloatStorage": np.complex64,
}
# Plain Python values pickled through a global, the ones torch.load(weights_only=True) accepts:
# protocol 2 writes bytes as _codecs.encode(text, "latin1"), and only with that codec.
ALLOWED_BUILTINS = {"set": set, "complex": complex, "bytearray": bytearray}
BYTES_CODEC = "latin1"
# A tensor normally has at most as many elements as its storage; more means an overlapping view
# (stride 0: torch's expand), which is legal in torch but materialised here by the copy. Policy
# files hold none; this bounds what a crafted file can make the reader allocate (2^24 elements,
# 128 MB of float64).
MAX_EXPANDED_ELEMENTS = 1 << 24


@dataclass(frozen=True)
class _StorageType:
    """Stand-in for a torch.<Name>Storage global: which dtype the storage's bytes hold."""

    name: str
    dtype: np.dtype


class _TorchFreeUnpickler(pickle.Unpickler):
    """Unpickles torch.save's data.pkl with numpy arrays for tensors; refuses every other global."""

    def __init__(self, file, path: str, archive: zipfile.ZipFile, prefix: str, byteorder: str):
        super().__init__(file)
        self.path, self.archive, self.prefix, self.byteorder = path, archive, prefix, byteorder
        self.storages: dict[str, np.ndarray] = {}  # key -> flat array; tensors may share a storage

    def find_class(self, module: str, name: str) -> Any:
        module = "builtins" if module == "__builtin__" else module  # protocol 2 writes Python 2's name
        if module == "torch._utils" and name == "_rebuild_tensor_v2":
            return self.rebuild_tensor
        if module == "torch" and name in TORCH_STORAGE_DTYPES:
            return _StorageType(name, np.dtype(TORCH_STORAGE_DTYPES[name]))
        if module == "collections" and name == "OrderedDict":
            return collections.OrderedDict
        if module == "builtins" and name in ALLOWED_BUILTINS:
            return ALLOWED_BUILTINS[name]
        if module == "_codecs" and name == "encode":
            return self.encode_bytes
        raise pickle.UnpicklingError(
            f"{self.path}: refusing global {module}.{name} in the pickle; a policy file may hold only tensors "
            f"(torch._utils._rebuild_tensor_v2, torch.<dtype>Storage of {sorted(TORCH_STORAGE_DTYPES)}), "
            f"collections.OrderedDict, builtins {sorted(ALLOWED_BUILTINS)}, _codecs.encode(..., {BYTES_CODEC!r}) "
            "and plain Python values. Re-save it with save_policy_checkpoint (plain detached tensors, no numpy "
            "scalars or arrays in config or metadata); a file torch.load(weights_only=True) reads but this reader "
            "does not (bfloat16 tensors) loads with load_policy_checkpoint, which needs torch")

    def encode_bytes(self, text: str, codec: str, errors: str = "strict") -> bytes:
        """_codecs.encode as protocol 2 pickles bytes; any other codec would import encodings.<codec>."""
        if codec != BYTES_CODEC or not isinstance(text, str):
            raise pickle.UnpicklingError(f"{self.path}: refusing _codecs.encode({type(text).__name__}, {codec!r}) in "
                                         f"the pickle (pickled bytes are _codecs.encode(str, {BYTES_CODEC!r}) only)")
        return text.encode(BYTES_CODEC, errors)

    def persistent_load(self, pid: Any) -> np.ndarray:
        if not (isinstance(pid, tuple) and len(pid) == 5 and pid[0] == "storage"
                and isinstance(pid[1], _StorageType)):
            raise pickle.UnpicklingError(f"{self.path}: persistent id {pid!r} is not a torch storage reference "
                                         "('storage', torch.<dtype>Storage, key, location, numel)")
        _, storage_type, key, _location, numel = pid
        if key not in self.storages:
            record = f"{self.prefix}/data/{key}"
            try:
                raw = self.archive.read(record)
            except KeyError:
                raise ValueError(f"{self.path}: the pickle refers to storage {key!r} but the zip file has no record "
                                 f"{record} (a truncated or hand-edited file?)") from None
            dtype = storage_type.dtype
            if len(raw) != numel * dtype.itemsize:
                raise pickle.UnpicklingError(f"{self.path}: storage {key} holds {len(raw)} bytes, expected {numel} "
                                             f"elements of {storage_type.name} ({numel * dtype.itemsize} bytes)")
            stored = np.frombuffer(raw, dtype=dtype.newbyteorder("<" if self.byteorder == "little" else ">"))
            self.storages[key] = stored.astype(dtype)  # native byte order, writable
        return self.storages[key]

    def rebuild_tensor(self, storage: np.ndarray, storage_offset: int, size: tuple, stride: tuple,
                       requires_grad: bool, backward_hooks: Any, metadata: Any = None) -> np.ndarray:
        if metadata:
            raise pickle.UnpicklingError(f"{self.path}: tensor metadata {metadata!r} (a tensor subclass or "
                                         "conjugate/negative view) has no numpy equivalent")
        if len(size) != len(stride):
            raise pickle.UnpicklingError(f"{self.path}: tensor size {size} and stride {stride} differ in length")
        if not all(isinstance(n, int) and n >= 0 for n in (storage_offset, *size, *stride)):
            raise pickle.UnpicklingError(f"{self.path}: tensor (offset {storage_offset}, size {size}, stride "
                                         f"{stride}) has a negative or non-integer entry")
        n_elements = math.prod(size)
        if n_elements > max(storage.size, MAX_EXPANDED_ELEMENTS):
            raise pickle.UnpicklingError(f"{self.path}: tensor of size {size} (stride {stride}) has {n_elements} "
                                         f"elements, more than its storage of {storage.size} and more than the "
                                         f"{MAX_EXPANDED_ELEMENTS} this reader copies out of an overlapping view")
        if n_elements == 0:
            return np.empty(size, dtype=storage.dtype)
        last_element = storage_offset + sum((n - 1) * step for n, step in zip(size, stride))
        if last_element >= storage.size:
            raise pickle.UnpicklingError(f"{self.path}: tensor (offset {storage_offset}, size {size}, stride "
                                         f"{stride}) reaches outside its storage of {storage.size} elements")
        view = np.lib.stride_tricks.as_strided(storage[storage_offset:], shape=tuple(size),
                                               strides=tuple(step * storage.itemsize for step in stride))
        return np.array(view)  # an owned copy: tensors sharing a storage stay independent, as after torch.load


def read_torch_file(path: str | Path) -> Any:
    """The object torch.save wrote to ``path`` (zip format), tensors as numpy arrays, without torch."""
    path = Path(path)
    with zipfile.ZipFile(path) as archive:
        return _read_torch_archive(archive, str(path))


def read_torch_bytes(data: bytes, source: str) -> Any:
    """read_torch_file of bytes in memory (a PolicyUpdate payload); ``source`` names them in errors."""
    try:
        archive = zipfile.ZipFile(io.BytesIO(data))
    except zipfile.BadZipFile:
        raise ValueError(f"{source}: not a torch.save zip file ({len(data)} bytes that are no zip archive)") from None
    with archive:
        return _read_torch_archive(archive, source)


def _read_torch_archive(archive: zipfile.ZipFile, source: str) -> Any:
    # torch.save writes every record uncompressed: a compressed one could inflate without bound
    # (a zip bomb), while stored records hold at most the archive's own size
    compressed = [info.filename for info in archive.infolist() if info.compress_type != zipfile.ZIP_STORED]
    if compressed:
        raise ValueError(f"{source}: record {compressed[0]} is compressed; torch.save stores every record "
                         "uncompressed and this reader reads no other")
    pickles = [name for name in archive.namelist() if name.count("/") == 1 and name.endswith("/data.pkl")]
    if len(pickles) != 1:
        raise ValueError(f"{source}: not a torch.save zip file (expected one <archive>/data.pkl, found {pickles})")
    prefix = pickles[0].split("/")[0]
    names = set(archive.namelist())
    byteorder = (archive.read(f"{prefix}/byteorder").decode().strip() if f"{prefix}/byteorder" in names
                 else "little")  # no byteorder record (older torch): little-endian, torch.load's default
    if byteorder not in ("little", "big"):
        raise ValueError(f"{source}: {prefix}/byteorder is {byteorder!r}, expected 'little' or 'big'")
    with archive.open(pickles[0]) as pickled:
        return _TorchFreeUnpickler(pickled, source, archive, prefix, byteorder).load()


def read_policy_file(path: str | Path, n_agents: int | None = None, obs_dim: int | None = None) -> dict[str, Any]:
    """The checkpoint dict with numpy arrays for the tensors; torch is imported only for legacy files."""
    path = Path(path)
    _require_policy_file(path)
    if zipfile.is_zipfile(path):
        return _checked_policy_data(path, read_torch_file(path), n_agents, obs_dim)
    return load_policy_checkpoint(path, n_agents, obs_dim)  # torch's pre-1.6 format: only torch.load reads it


def read_policy_bytes(data: bytes, source: str, n_agents: int | None = None, obs_dim: int | None = None
                      ) -> dict[str, Any]:
    """read_policy_file of a policy file's bytes (a PolicyUpdate payload), numpy arrays for the tensors:
    the restricted reader refuses any global outside the tensor machinery before anything runs."""
    return _checked_policy_data(source, read_torch_bytes(data, source), n_agents, obs_dim)


@dataclass(frozen=True)
class NumpyMLPPolicy:
    """Deterministic policy: tanh of a ReLU MLP on normalised observations, in plain numpy."""

    weights: tuple[tuple[np.ndarray, np.ndarray], ...]  # per layer (W (out, in), bias (out,))

    @classmethod
    def from_state_dict(cls, state: dict[str, Any]) -> "NumpyMLPPolicy":
        """From a GaussianPolicy state dict of numpy arrays (or torch tensors)."""
        names = sorted({k.rsplit(".", 1)[0] for k in state if k.startswith("mean_net.")},
                       key=lambda name: int(name.split(".")[1]))
        return cls(tuple((np.asarray(state[f"{n}.weight"], dtype=np.float64),
                          np.asarray(state[f"{n}.bias"], dtype=np.float64)) for n in names))

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        x = obs
        for layer, (weight, bias) in enumerate(self.weights):
            x = x @ weight.T + bias
            if layer < len(self.weights) - 1:
                x = np.maximum(x, 0.0)
        return np.tanh(x[..., 0])


class LoadedPolicy:
    """callable(obs (n_agents, obs_dim) raw) -> actions (n_agents,) in [-1, 1]; also takes (B, n_agents, obs_dim).

    `observation_kind` is the observation the policy was trained on (its config's `observation`) and
    `action_range` the interval its actions map onto (`action_range`), `action_reference` the rule its
    actions correct (observation.reference_action, applied by the env and eva_agent, not here);
    checkpoints written before those keys existed observe the paper's 28 numbers and act on eq. (7)'s
    SOP range without a reference."""

    def __init__(self, data: dict[str, Any]):
        self.algo: str = data["algo"]
        self.n_agents: int = data["n_agents"]
        self.obs_dim: int = data["obs_dim"]
        self.config: dict[str, Any] = data["config"]
        self.observation_kind: str = self.config.get("observation", "paper")
        self.action_range: str = self.config.get("action_range", "sop")
        self.action_reference: str = self.config.get("action_reference", "none")
        self.metadata: dict[str, Any] = data.get("metadata", {})
        self.normalizer = RunningNormalizer.from_state_dict(data["obs_normalizer"])  # arrays or tensors
        self.policies = [NumpyMLPPolicy.from_state_dict(state) for state in data["policies"]]
        self._agent_normalizers = [  # row i of the normaliser, for own_action
            RunningNormalizer(mean, var, self.normalizer.count, self.normalizer.clip, self.normalizer.eps)
            for mean, var in zip(self.normalizer.mean, self.normalizer.var)]

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float64)
        if obs.shape[-2:] != (self.n_agents, self.obs_dim):
            raise ValueError(f"observation shape {obs.shape}: expected (..., {self.n_agents}, {self.obs_dim}), the "
                             f"'{self.observation_kind}' observation this policy was trained on")
        if self.algo == "ppo":
            fleet = self.normalizer.normalize(fleet_observation(obs, self.observation_kind)).astype(np.float64)
            action = self.policies[0](fleet[..., 0, :])
            return np.repeat(action[..., None], self.n_agents, axis=-1)
        normalized = self.normalizer.normalize(obs).astype(np.float64)
        return np.stack([policy(normalized[..., i, :]) for i, policy in enumerate(self.policies)], axis=-1)

    def own_action(self, obs: np.ndarray, agent: int) -> float:
        """Agent `agent`'s action when every agent observes obs (obs_dim,): self(np.tile(obs, (n_agents, 1)))[agent],
        what an eva_agent asks, knowing only its own row. MACPO evaluates that agent's network alone (its row of the
        normaliser, its MLP: the same numbers as the all-agents call); the PPO fleet policy reads every row."""
        obs = np.asarray(obs, dtype=np.float64)
        if obs.shape != (self.obs_dim,):
            raise ValueError(f"observation shape {obs.shape}: expected ({self.obs_dim},), the "
                             f"'{self.observation_kind}' observation this policy was trained on")
        if self.algo == "ppo":
            return float(self(np.tile(obs, (self.n_agents, 1)))[agent])
        return float(self.policies[agent](self._agent_normalizers[agent].normalize(obs).astype(np.float64)))


def load_policy(path: str | Path, n_agents: int | None = None, obs_dim: int | None = None) -> LoadedPolicy:
    """The deterministic (mean-action) policy of a checkpoint, read and evaluated without torch."""
    return LoadedPolicy(read_policy_file(path, n_agents, obs_dim))


def save_training_state(path: str | Path, algorithm: torch.nn.Module, optimizers: dict[str, torch.optim.Optimizer],
                        obs_normalizer: RunningNormalizer, state_normalizer: RunningNormalizer,
                        rng: np.random.Generator, generator: torch.Generator, episode: int,
                        config: dict[str, Any]) -> Path:
    """Everything `v2g train --resume` needs, as tensors and plain values (read back with weights_only)."""
    import torch

    return save_atomically({
        "format": TRAINING_STATE_FORMAT, "episode": int(episode), "config": config,
        "algorithm": algorithm.state_dict(),
        "optimizers": {name: opt.state_dict() for name, opt in optimizers.items()},
        "obs_normalizer": _normalizer_tensors(obs_normalizer), "state_normalizer": _normalizer_tensors(state_normalizer),
        "numpy_rng": rng.bit_generator.state, "torch_generator": generator.get_state(),
        "torch_global_rng": torch.get_rng_state(),
    }, Path(path))


def load_training_state(path: str | Path) -> dict[str, Any]:
    """The dict save_training_state wrote, read by torch's weights_only unpickler: tensors and plain
    values only, so a crafted file cannot run code; CheckpointError (one line) for a missing, refused
    or foreign file."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no training state there")
    try:
        data = _torch_load_tensors(path, "a training state")
    except (RuntimeError, EOFError, zipfile.BadZipFile, OSError) as error:
        raise CheckpointError(f"{path}: not a readable training state ({type(error).__name__}: "
                              f"{str(error).splitlines()[0] if str(error) else 'no detail'})") from None
    if not isinstance(data, dict) or data.get("format") != TRAINING_STATE_FORMAT:
        raise CheckpointError(f"{path}: not a {TRAINING_STATE_FORMAT} file")
    return data


def save_atomically(obj: Any, path: Path) -> Path:
    """torch.save ``obj`` to ``path`` so that a crash at any moment leaves the previous file or the new
    one, never a part: write a temporary file in the same directory, fsync it, os.replace it over
    ``path`` (atomic on POSIX), then fsync the directory so that the rename survives a power loss."""
    import torch

    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.parent / f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp"
    descriptor = os.open(temporary, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)  # the umask applies
    try:
        with os.fdopen(descriptor, "wb") as handle:
            torch.save(obj, handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(temporary, path)
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise
    directory = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(directory)
    finally:
        os.close(directory)
    return path

"""The demonstration dataset format: key names, shapes, dtypes and attributes, defined once.

One HDF5 file per task, laid out like robomimic / ACT::

    /                                   file attributes (see `DatasetSpec.to_attrs`)
      format = "dipcom_drake.dataset", format_version = 1, task, arms (JSON list),
      cameras (JSON list), image_shape = [H, W, 3], action_rate_hz, action_dim,
      state_dim, wrench_dim, obs_keys (JSON list), action_names (JSON list)
    /data/demo_<k>/                     one group per episode, k = 0, 1, 2, ...
      attributes: style (int), seed (int), success (bool), flags (JSON list of str),
                  metrics (JSON object), scenario_yaml (str), length (int T)
      obs/<camera>.rgb                  uint8   (T, H, W, 3), chunked per frame, compressed
      obs/<arm>.pose                    float64 (T, 9)  position 3, rotation 6-D
      obs/<arm>.gripper_width           float64 (T, 1)
      obs/<arm>.wrench                  float64 (T, 6)  force 3, torque 3
      obs/<arm>.contact_normal_force    float64 (T,)    optional, recorded by the simulator
      actions                           float64 (T, 16 * n_arms)
      timestamps                        float64 (T,)    seconds, at the action rate

Step k of an episode pairs the observation taken at `timestamps[k]` with the action commanded
from that observation. The 6-D rotation is the first two columns of the rotation matrix R_WE
stacked column-wise: [R[0,0], R[1,0], R[2,0], R[0,1], R[1,1], R[2,1]]. The wrench is the
force/torque measured by the arm's wrist sensor (force applied by the environment on the
tool), expressed in the sensor frame.

One action row is, per arm in `DatasetSpec.arms` order:
[target pose 9 (position 3, rotation 6-D) | gripper width 1 | stiffness diagonal 6
(translational xyz in N/m, rotational xyz in N m/rad)], so 16 values per arm; the per-arm
layout and the 6-D rotation are :mod:`dipcom_drake.layout`'s.

Nothing here imports pydrake: the training side reads datasets with numpy, h5py and torch.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
from dataclasses import dataclass, field
from typing import Any, Mapping

import h5py
import numpy as np

from dipcom_drake.layout import (
    ACTION_DIM_PER_ARM,
    ACTION_PARTS,
    GRIPPER_DIM,
    POSE_DIM,
    STATE_DIM_PER_ARM,
    STATE_PARTS,
    WRENCH_DIM,
    named_slices,
)

FORMAT_NAME = "dipcom_drake.dataset"
FORMAT_VERSION = 1

# Observation fields per arm and per camera: name -> (shape of one step, dtype).
ARM_OBS_FIELDS: dict[str, tuple[tuple[int, ...], np.dtype]] = {
    "pose": ((POSE_DIM,), np.dtype(np.float64)),
    "gripper_width": ((GRIPPER_DIM,), np.dtype(np.float64)),
    "wrench": ((WRENCH_DIM,), np.dtype(np.float64)),
}
OPTIONAL_ARM_OBS_FIELDS: dict[str, tuple[tuple[int, ...], np.dtype]] = {
    "contact_normal_force": ((), np.dtype(np.float64)),  # N, along the contact normal
}
CAMERA_OBS_FIELD = "rgb"
LOWDIM_DTYPE = np.dtype(np.float64)
IMAGE_DTYPE = np.dtype(np.uint8)

FLAG_FAILED_TASK = "failed_task"  # added to `flags` of every episode with success = False

_NAME_PATTERN = re.compile(r"^[A-Za-z0-9_\-]+$")
_EPISODE_PATTERN = re.compile(r"^demo_(0|[1-9][0-9]*)$")
_REQUIRED_FILE_ATTRS = (
    "format", "format_version", "task", "arms", "cameras", "image_shape", "action_rate_hz",
    "action_dim", "state_dim", "wrench_dim",
)


class DatasetError(ValueError):
    """A dataset file is missing, unreadable, of another format or spec, or not writable.

    The message starts with the file's path; `path` holds it too.
    """

    def __init__(self, path: str | os.PathLike | None, problem: str):
        self.path = None if path is None else os.fspath(path)
        self.problem = problem
        super().__init__(problem if path is None else f"{self.path}: {problem}")


@dataclass(frozen=True)
class KeySpec:
    """Shape (of one step) and dtype of one stored array."""

    shape: tuple[int, ...]  # shape of one step; the stored array is (T, *shape)
    dtype: np.dtype  # exact dtype on disk
    optional: bool = False  # an episode may omit it


@dataclass(frozen=True)
class DatasetSpec:
    """What a dataset holds: the task, its arms and cameras, image size and action rate.

    Every key name, shape and dimension derives from these fields; the writer refuses and the
    reader rejects anything else.
    """

    task: str  # task name, e.g. "grinding"; a dataset is for exactly one task
    arms: tuple[str, ...]  # arm names in action/state order, e.g. ("r1",) or ("r1", "r2")
    cameras: tuple[str, ...]  # camera names, e.g. ("wrist_r1",); may be empty
    image_shape: tuple[int, int] = (96, 96)  # (height, width) of every camera's RGB image
    action_rate_hz: float = 30.0  # policy/action rate; one stored step per action

    def __post_init__(self):
        object.__setattr__(self, "arms", tuple(self.arms))
        object.__setattr__(self, "cameras", tuple(self.cameras))
        object.__setattr__(self, "image_shape", tuple(int(v) for v in self.image_shape))
        object.__setattr__(self, "action_rate_hz", float(self.action_rate_hz))
        if not isinstance(self.task, str) or not _NAME_PATTERN.match(self.task):
            raise ValueError(f"task must be a non-empty name of [A-Za-z0-9_-], got {self.task!r}")
        if not self.arms:
            raise ValueError("a dataset needs at least one arm")
        for kind, names in (("arm", self.arms), ("camera", self.cameras)):
            for name in names:
                if not isinstance(name, str) or not _NAME_PATTERN.match(name):
                    raise ValueError(f"{kind} name must be of [A-Za-z0-9_-], got {name!r}")
            if len(set(names)) != len(names):
                raise ValueError(f"{kind} names repeat: {names}")
        if set(self.arms) & set(self.cameras):
            raise ValueError(f"arm and camera names overlap: {set(self.arms) & set(self.cameras)}")
        if len(self.image_shape) != 2 or min(self.image_shape) < 1:
            raise ValueError(f"image_shape must be (height, width) > 0, got {self.image_shape}")
        if not np.isfinite(self.action_rate_hz) or self.action_rate_hz <= 0:
            raise ValueError(f"action_rate_hz must be > 0, got {self.action_rate_hz}")

    # Dimensions -------------------------------------------------------------------------
    @property
    def n_arms(self) -> int:
        return len(self.arms)

    @property
    def action_dim(self) -> int:
        """16 per arm: target pose 9, gripper width 1, stiffness diagonal 6."""
        return ACTION_DIM_PER_ARM * self.n_arms

    @property
    def state_dim(self) -> int:
        """10 per arm: pose 9, gripper width 1 (the sampler's observation.state)."""
        return STATE_DIM_PER_ARM * self.n_arms

    @property
    def wrench_dim(self) -> int:
        """6 per arm: force 3, torque 3 (the sampler's observation.wrench)."""
        return WRENCH_DIM * self.n_arms

    # Keys -------------------------------------------------------------------------------
    def image_key(self, camera: str) -> str:
        return f"{camera}.{CAMERA_OBS_FIELD}"

    def arm_key(self, arm: str, obs_field: str) -> str:
        return f"{arm}.{obs_field}"

    def obs_keys(self, include_optional: bool = False) -> list[str]:
        """Observation key names under obs/: cameras first, then per arm pose, gripper, wrench."""
        return list(self.obs_key_specs(include_optional))

    def obs_key_specs(self, include_optional: bool = True) -> dict[str, KeySpec]:
        """Observation key name -> KeySpec, in canonical order."""
        specs = {self.image_key(c): KeySpec((*self.image_shape, 3), IMAGE_DTYPE)
                 for c in self.cameras}
        for arm in self.arms:
            for name, (shape, dtype) in ARM_OBS_FIELDS.items():
                specs[self.arm_key(arm, name)] = KeySpec(shape, dtype)
        if include_optional:
            for arm in self.arms:
                for name, (shape, dtype) in OPTIONAL_ARM_OBS_FIELDS.items():
                    specs[self.arm_key(arm, name)] = KeySpec(shape, dtype, optional=True)
        return specs

    def episode_key_specs(self) -> dict[str, KeySpec]:
        """Every array of an episode group, by path relative to demo_<k>."""
        specs = {f"obs/{key}": s for key, s in self.obs_key_specs().items()}
        specs["actions"] = KeySpec((self.action_dim,), LOWDIM_DTYPE)
        specs["timestamps"] = KeySpec((), LOWDIM_DTYPE)
        return specs

    # Layouts of the flat vectors ----------------------------------------------------------
    def action_layout(self) -> dict[str, slice]:
        """'<arm>.pose' / '<arm>.gripper_width' / '<arm>.stiffness' -> slice of an action row."""
        return named_slices(self.arms, ACTION_PARTS)

    def state_layout(self) -> dict[str, slice]:
        """'<arm>.pose' / '<arm>.gripper_width' -> slice of observation.state."""
        return named_slices(self.arms, STATE_PARTS)

    def action_names(self) -> list[str]:
        """One label per action dimension, e.g. 'r1.pose.x', 'r1.stiffness.rz'."""
        return [f"{arm}.{n}" for arm in self.arms for n in
                _pose_names("pose") + ["gripper_width"] + _STIFFNESS_NAMES]

    def state_names(self) -> list[str]:
        return [f"{arm}.{n}" for arm in self.arms for n in
                _pose_names("pose") + ["gripper_width"]]

    def wrench_names(self) -> list[str]:
        return [f"{arm}.wrench.{n}" for arm in self.arms for n in _WRENCH_NAMES]

    # Serialization ------------------------------------------------------------------------
    def to_attrs(self) -> dict[str, Any]:
        """The file attributes that record this spec (and the format) in an HDF5 file."""
        return {
            "format": FORMAT_NAME,
            "format_version": FORMAT_VERSION,
            "task": self.task,
            "arms": json.dumps(list(self.arms)),
            "cameras": json.dumps(list(self.cameras)),
            "image_shape": np.array([*self.image_shape, 3], dtype=np.int64),
            "action_rate_hz": self.action_rate_hz,
            "action_dim": self.action_dim,
            "state_dim": self.state_dim,
            "wrench_dim": self.wrench_dim,
            "obs_keys": json.dumps(self.obs_keys()),
            "action_names": json.dumps(self.action_names()),
        }

    @classmethod
    def from_attrs(cls, attrs: Mapping[str, Any], path: str | os.PathLike | None = None
                   ) -> "DatasetSpec":
        """Rebuild the spec from file attributes, checking format, version and dimensions."""
        if attrs.get("format") is None or _as_str(attrs.get("format")) != FORMAT_NAME:
            raise DatasetError(path, f"not a {FORMAT_NAME} file (attribute 'format' is "
                                     f"{_as_str(attrs.get('format'))!r})")
        version = attrs.get("format_version")
        if version is None or int(version) != FORMAT_VERSION:
            raise DatasetError(path, f"format version {version} is not supported "
                                     f"(this code reads version {FORMAT_VERSION})")
        missing = [k for k in _REQUIRED_FILE_ATTRS if k not in attrs]
        if missing:
            raise DatasetError(path, f"missing file attributes {missing}")
        try:
            image_shape = [int(v) for v in np.asarray(attrs["image_shape"]).ravel()]
            if len(image_shape) != 3 or image_shape[2] != 3:
                raise ValueError(f"image_shape attribute {image_shape} is not [H, W, 3]")
            spec = cls(task=_as_str(attrs["task"]),
                       arms=tuple(json.loads(_as_str(attrs["arms"]))),
                       cameras=tuple(json.loads(_as_str(attrs["cameras"]))),
                       image_shape=(image_shape[0], image_shape[1]),
                       action_rate_hz=float(attrs["action_rate_hz"]))
        except (ValueError, TypeError) as e:
            raise DatasetError(path, f"invalid file attributes: {e}") from None
        for name in ("action_dim", "state_dim", "wrench_dim"):
            if int(attrs[name]) != getattr(spec, name):
                raise DatasetError(path, f"attribute {name} = {int(attrs[name])} does not match "
                                         f"{spec.n_arms} arm(s) ({getattr(spec, name)})")
        return spec

    def differences(self, other: "DatasetSpec") -> list[str]:
        """Human-readable differences 'field: self vs other'; empty when equal."""
        return [f"{f.name}: {getattr(self, f.name)!r} vs {getattr(other, f.name)!r}"
                for f in dataclasses.fields(self)
                if getattr(self, f.name) != getattr(other, f.name)]


_POSE_COMPONENTS = ["x", "y", "z", "r00", "r10", "r20", "r01", "r11", "r21"]
_STIFFNESS_NAMES = [f"stiffness.{a}" for a in ("x", "y", "z", "rx", "ry", "rz")]
_WRENCH_NAMES = ["fx", "fy", "fz", "tx", "ty", "tz"]


def _pose_names(prefix: str) -> list[str]:
    return [f"{prefix}.{c}" for c in _POSE_COMPONENTS]


@dataclass(frozen=True)
class EpisodeAttrs:
    """Per-episode metadata stored as attributes of demo_<k>."""

    style: int  # demonstrator style id (which scripted or human demonstrator)
    seed: int  # seed that produced the episode (scenario randomization, demonstrator noise)
    success: bool  # task metric's verdict; failed episodes are kept, flagged 'failed_task'
    flags: tuple[str, ...] = ()  # free-form labels, e.g. ("failed_task", "timeout")
    metrics: dict = field(default_factory=dict)  # task metrics, JSON-serializable
    scenario_yaml: str = ""  # the resolved scenario the episode ran with

    def __post_init__(self):
        for name in ("style", "seed"):
            value = getattr(self, name)
            if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
                raise ValueError(f"episode attribute {name} must be an int, got {value!r}")
            object.__setattr__(self, name, int(value))
        if not isinstance(self.success, (bool, np.bool_)):
            raise ValueError(f"episode attribute success must be a bool, got {self.success!r}")
        object.__setattr__(self, "success", bool(self.success))
        if isinstance(self.flags, str):
            raise ValueError(f"flags must be a sequence of strings, got the string {self.flags!r}")
        flags = tuple(self.flags)
        if not all(isinstance(f, str) and f for f in flags):
            raise ValueError(f"flags must be non-empty strings, got {flags!r}")
        if self.success and FLAG_FAILED_TASK in flags:
            raise ValueError(f"a successful episode cannot carry the flag {FLAG_FAILED_TASK!r}")
        if not self.success and FLAG_FAILED_TASK not in flags:
            flags = (FLAG_FAILED_TASK, *flags)
        object.__setattr__(self, "flags", flags)
        if not isinstance(self.metrics, Mapping):
            raise ValueError(f"metrics must be a dict, got {type(self.metrics).__name__}")
        # Normalize through JSON so what is read back equals what was written.
        object.__setattr__(self, "metrics", json.loads(_dump_json(dict(self.metrics))))
        if not isinstance(self.scenario_yaml, str):
            raise ValueError("scenario_yaml must be a string (the resolved scenario YAML)")

    @property
    def failed(self) -> bool:
        return not self.success

    @classmethod
    def coerce(cls, attrs: "EpisodeAttrs | Mapping[str, Any]") -> "EpisodeAttrs":
        if isinstance(attrs, EpisodeAttrs):
            return attrs
        if not isinstance(attrs, Mapping):
            raise ValueError(f"episode attrs must be a dict or EpisodeAttrs, got {type(attrs)}")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(attrs) - known)
        if unknown:
            raise ValueError(f"unknown episode attributes {unknown}; known: {sorted(known)} "
                             f"(put task measurements into 'metrics')")
        missing = sorted({"style", "seed", "success"} - set(attrs))
        if missing:
            raise ValueError(f"missing episode attributes {missing}")
        return cls(**attrs)

    def to_h5_attrs(self, length: int) -> dict[str, Any]:
        return {
            "style": np.int64(self.style),
            "seed": np.int64(self.seed),
            "success": np.bool_(self.success),
            "flags": json.dumps(list(self.flags)),
            "metrics": _dump_json(self.metrics),
            "scenario_yaml": self.scenario_yaml,
            "length": np.int64(length),
        }

    @classmethod
    def from_h5_attrs(cls, attrs: Mapping[str, Any]) -> "EpisodeAttrs":
        return cls(style=int(attrs["style"]), seed=int(attrs["seed"]),
                   success=bool(attrs["success"]),
                   flags=tuple(json.loads(_as_str(attrs["flags"]))),
                   metrics=json.loads(_as_str(attrs["metrics"])),
                   scenario_yaml=_as_str(attrs["scenario_yaml"]))


EPISODE_ATTR_NAMES = ("style", "seed", "success", "flags", "metrics", "scenario_yaml", "length")


def episode_group_name(index: int) -> str:
    return f"demo_{int(index)}"


def parse_episode_name(name: str) -> int | None:
    """k for 'demo_<k>', None for any other name."""
    match = _EPISODE_PATTERN.match(name)
    return int(match.group(1)) if match else None


def _as_str(value: Any) -> str:
    if isinstance(value, bytes):
        return value.decode("utf-8")
    if isinstance(value, np.ndarray) and value.shape == ():
        return _as_str(value.item())
    return str(value)


def _json_default(obj: Any):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, tuple):
        return list(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON serializable")


def _dump_json(obj: Any) -> str:
    try:
        return json.dumps(obj, default=_json_default, sort_keys=True, allow_nan=True)
    except TypeError as e:
        raise ValueError(f"metrics must be JSON-serializable: {e}") from None


# Validation -----------------------------------------------------------------------------------

def check_episode_arrays(spec: DatasetSpec, episode: Mapping[str, Any],
                         path: str | os.PathLike | None = None) -> dict[str, np.ndarray]:
    """Check an in-memory episode and return it flat ({'obs/<key>', 'actions', 'timestamps'}).

    `episode` is {"obs": {key: array}, "actions": array, "timestamps": array (optional)}, the
    layout `DatasetReader.load_episode` returns. Low-dimensional arrays are converted to
    float64 (lossless from float32); images must be uint8; values must be finite; missing
    timestamps become k / action_rate_hz.
    """
    if not isinstance(episode, Mapping) or not isinstance(episode.get("obs"), Mapping):
        raise DatasetError(path, "an episode is {'obs': {key: array}, 'actions': array, "
                                 "'timestamps': array (optional)}")
    unknown = sorted(set(episode) - {"obs", "actions", "timestamps"})
    if unknown:
        raise DatasetError(path, f"unknown episode entries {unknown}")
    if "actions" not in episode:
        raise DatasetError(path, "episode has no 'actions'")
    key_specs = spec.episode_key_specs()
    given = {f"obs/{k}": v for k, v in episode["obs"].items()}
    given["actions"] = episode["actions"]
    length = np.shape(given["actions"])[0] if np.ndim(given["actions"]) >= 1 else 0
    if length < 1:
        raise DatasetError(path, f"actions must be (T >= 1, {spec.action_dim}), "
                                 f"got shape {np.shape(given['actions'])}")
    if episode.get("timestamps") is None:
        given["timestamps"] = np.arange(length, dtype=np.float64) / spec.action_rate_hz
    else:
        given["timestamps"] = episode["timestamps"]
    unknown = sorted(set(given) - set(key_specs))
    if unknown:
        raise DatasetError(path, f"unknown keys {unknown} for spec {spec}; "
                                 f"add new keys to dipcom_drake/data/schema.py")
    out = {}
    for name, key_spec in key_specs.items():
        if name not in given:
            if key_spec.optional:
                continue
            raise DatasetError(path, f"episode is missing key '{name}'")
        array = np.asarray(given[name])
        expected_shape = (length, *key_spec.shape)
        if array.shape != expected_shape:
            raise DatasetError(path, f"'{name}' has shape {array.shape}, expected {expected_shape}")
        if key_spec.dtype == IMAGE_DTYPE:
            if array.dtype != IMAGE_DTYPE:
                raise DatasetError(path, f"'{name}' must be uint8 RGB, got {array.dtype}")
        else:
            if not (np.issubdtype(array.dtype, np.floating)
                    or np.issubdtype(array.dtype, np.integer)):
                raise DatasetError(path, f"'{name}' must be numeric, got {array.dtype}")
            array = np.ascontiguousarray(array, dtype=key_spec.dtype)
            if not np.all(np.isfinite(array)):
                raise DatasetError(path, f"'{name}' contains NaN or inf")
        out[name] = array
    if length > 1 and not np.all(np.diff(out["timestamps"]) > 0):
        raise DatasetError(path, "timestamps must be strictly increasing")
    return out


def list_episodes(h5: h5py.File, path: str | os.PathLike | None = None) -> list[int]:
    """Sorted episode indices k of the demo_<k> groups under /data."""
    data = h5.get("data")
    if not isinstance(data, h5py.Group):
        raise DatasetError(path, "no /data group (not a dipcom_drake dataset)")
    indices = []
    for name in data:
        k = parse_episode_name(name)
        if k is None:
            raise DatasetError(path, f"unexpected entry /data/{name} (episodes are demo_<k>)")
        indices.append(k)
    return sorted(indices)


def validate_episode(h5: h5py.File, spec: DatasetSpec, index: int,
                     path: str | os.PathLike | None = None) -> int:
    """Check demo_<index>'s keys, shapes, dtypes and attributes; return its length T."""
    where = f"/data/{episode_group_name(index)}"
    group = h5.get(where)
    if not isinstance(group, h5py.Group):
        raise DatasetError(path, f"{where} is not a group")
    missing_attrs = [a for a in EPISODE_ATTR_NAMES if a not in group.attrs]
    if missing_attrs:
        raise DatasetError(path, f"{where} is missing attributes {missing_attrs}")
    try:
        EpisodeAttrs.from_h5_attrs(group.attrs)
    except (ValueError, TypeError, KeyError) as e:
        raise DatasetError(path, f"{where} has invalid attributes: {e}") from None
    length = int(group.attrs["length"])
    key_specs = spec.episode_key_specs()
    obs = group.get("obs")
    if not isinstance(obs, h5py.Group):
        raise DatasetError(path, f"{where} has no obs group")
    present = {f"obs/{k}" for k in obs} | {k for k in group if k != "obs"}
    unknown = sorted(present - set(key_specs))
    if unknown:
        raise DatasetError(path, f"{where} has unknown keys {unknown}")
    for name, key_spec in key_specs.items():
        dataset = group.get(name)
        if dataset is None:
            if key_spec.optional:
                continue
            raise DatasetError(path, f"{where} is missing key '{name}'")
        if not isinstance(dataset, h5py.Dataset):
            raise DatasetError(path, f"{where}/{name} is not a dataset")
        expected_shape = (length, *key_spec.shape)
        if dataset.shape != expected_shape:
            raise DatasetError(path, f"{where}/{name} has shape {dataset.shape}, expected "
                                     f"{expected_shape} (length attribute {length})")
        if dataset.dtype != key_spec.dtype:
            raise DatasetError(path, f"{where}/{name} has dtype {dataset.dtype}, expected "
                                     f"{key_spec.dtype}")
    return length


def validate(file: "str | os.PathLike | h5py.File", expected_spec: DatasetSpec | None = None
             ) -> DatasetSpec:
    """Check format, version, spec and every episode of an open file or a path.

    Returns the file's DatasetSpec; raises DatasetError naming the file and the problem. A path
    is opened plainly (no crash recovery; `DatasetReader` does that).
    """
    if isinstance(file, h5py.File):
        return _validate_open(file, file.filename, expected_spec)
    path = os.fspath(file)
    with open_h5_readonly(path) as h5:
        return _validate_open(h5, path, expected_spec)


def _validate_open(h5: h5py.File, path, expected_spec: DatasetSpec | None) -> DatasetSpec:
    if "format" not in h5.attrs and "data" in h5:
        raise DatasetError(path, f"HDF5 file has /data but no 'format' attribute: a foreign "
                                 f"dataset (robomimic/ACT?), not {FORMAT_NAME}")
    spec = DatasetSpec.from_attrs(h5.attrs, path)
    if expected_spec is not None and spec != expected_spec:
        raise DatasetError(path, "dataset spec differs from the expected one: "
                                 + "; ".join(spec.differences(expected_spec))
                                 + " (file vs expected)")
    for index in list_episodes(h5, path):
        validate_episode(h5, spec, index, path)
    return spec


def open_h5_readonly(path: str | os.PathLike) -> h5py.File:
    """h5py.File(path, 'r') with DatasetErrors for a missing, non-HDF5 or truncated file."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise DatasetError(path, "no such file")
    if os.path.isdir(path):
        raise DatasetError(path, "is a directory, not an HDF5 dataset file")
    try:
        is_hdf5 = h5py.is_hdf5(path)
    except OSError as e:
        raise DatasetError(path, f"cannot read file: {e}") from None
    if not is_hdf5:
        size = os.path.getsize(path)
        raise DatasetError(path, f"not an HDF5 file ({size} bytes, no HDF5 signature): "
                                 f"empty, truncated at the start, or another format")
    try:
        return h5py.File(path, "r", locking="best-effort")  # e.g. NFS without locks
    except OSError as e:
        raise DatasetError(path, f"cannot open HDF5 file, it is truncated or corrupt "
                                 f"({e})") from None

"""DatasetReader: open a dataset read-only and validate it completely before use.

    with DatasetReader("outputs/grinding.h5", expected_spec=spec) as reader:
        for k in reader.episode_ids:
            lowdim = reader.load_lowdim(k)          # state / wrench / action, float64
            frames = reader.frames(k, "wrist_r1", slice(0, 10))

Opening checks the format name and version, the spec (against `expected_spec` if given) and
the keys, shapes, dtypes and attributes of every episode, raising DatasetError naming the file
and the problem. Reading an episode's arrays checks that its observations, actions and
timestamps are finite (a DatasetError names the episode, key and row). If a writer was killed
while committing, opening first rolls its unfinished episode back (the same recovery a resumed
writer does), which needs write access to the file.
"""

from __future__ import annotations

import os
from typing import Any

import h5py
import numpy as np

from dipcom_drake.data import journal
from dipcom_drake.data.schema import (
    DatasetError,
    DatasetSpec,
    EpisodeAttrs,
    episode_group_name,
    list_episodes,
    open_h5_readonly,
    validate,
)

STATE_KEY = "observation.state"  # (T, 10 * n_arms): per arm pose 9, gripper width 1
WRENCH_KEY = "observation.wrench"  # (T, 6 * n_arms): per arm force 3, torque 3
ACTION_KEY = "action"  # (T, 16 * n_arms): per arm target pose 9, gripper 1, stiffness 6
LOWDIM_KEYS = (STATE_KEY, WRENCH_KEY, ACTION_KEY)


class DatasetReader:
    """A validated, read-only view of one dataset file."""

    def __init__(self, path: str | os.PathLike, expected_spec: DatasetSpec | None = None,
                 wait_s: float = 60.0):
        self.path = os.fspath(path)
        if os.path.exists(self.path):
            journal.recover_for_reading(self.path, wait_s=wait_s)
        self._h5 = open_h5_readonly(self.path)
        try:
            self.spec = validate(self._h5, expected_spec)
            self._episode_ids = list_episodes(self._h5, self.path)
            self._attrs = {k: EpisodeAttrs.from_h5_attrs(self._group(k).attrs)
                           for k in self._episode_ids}
            self._lengths = {k: int(self._group(k).attrs["length"]) for k in self._episode_ids}
        except BaseException:
            self._h5.close()
            raise

    # Episodes -------------------------------------------------------------------------------
    @property
    def episode_ids(self) -> list[int]:
        """Indices k of all episodes demo_<k>, ascending (failed ones included)."""
        return list(self._episode_ids)

    @property
    def n_episodes(self) -> int:
        return len(self._episode_ids)

    def __len__(self) -> int:
        return self.n_episodes

    @property
    def n_steps(self) -> int:
        return sum(self._lengths.values())

    def select(self, episodes=None, include_failed: bool = False) -> list[int]:
        """The episode ids among `episodes` (default all), without failed ones unless asked."""
        ids = self.episode_ids if episodes is None else [int(k) for k in episodes]
        unknown = sorted(set(ids) - set(self._episode_ids))
        if unknown:
            raise DatasetError(self.path, f"no episodes {unknown} (the file has "
                                          f"{self.n_episodes}: {_ranges(self._episode_ids)})")
        return [k for k in ids if include_failed or self._attrs[k].success]

    def episode_attrs(self, k: int) -> EpisodeAttrs:
        return self._attrs[self._check(k)]

    def episode_length(self, k: int) -> int:
        return self._lengths[self._check(k)]

    def has_key(self, k: int, name: str) -> bool:
        """Whether episode k stores `name` ('obs/<key>', 'actions' or 'timestamps')."""
        return name in self._group(self._check(k))

    # Arrays ---------------------------------------------------------------------------------
    def dataset(self, k: int, name: str) -> h5py.Dataset:
        """The lazy h5py dataset `name` ('obs/<key>', 'actions', 'timestamps') of episode k."""
        group = self._group(self._check(k))
        if name not in group:
            raise DatasetError(self.path, f"episode {k} has no key '{name}'")
        return group[name]

    def load_episode(self, k: int, include_images: bool = True) -> dict[str, Any]:
        """Episode k as {"obs": {key: array}, "actions": array, "timestamps": array}."""
        group = self._group(self._check(k))
        image_keys = {self.spec.image_key(c) for c in self.spec.cameras}
        obs = {key: self._read(group["obs"][key], k, key) for key in group["obs"]
               if include_images or key not in image_keys}
        return {"obs": obs, "actions": self._read(group["actions"], k, "actions"),
                "timestamps": self._read(group["timestamps"], k, "timestamps")}

    def load_lowdim(self, k: int) -> dict[str, np.ndarray]:
        """observation.state (T, 10n), observation.wrench (T, 6n), action (T, 16n), timestamps.

        float64, arms in spec order; the arrays the sampler and the statistics use.
        """
        group = self._group(self._check(k))
        obs = group["obs"]
        read = lambda key: self._read(obs[key], k, key)  # noqa: E731
        state = np.concatenate([np.concatenate([read(f"{arm}.pose"), read(f"{arm}.gripper_width")],
                                               axis=1) for arm in self.spec.arms], axis=1)
        wrench = np.concatenate([read(f"{arm}.wrench") for arm in self.spec.arms], axis=1)
        return {STATE_KEY: state, WRENCH_KEY: wrench,
                ACTION_KEY: self._read(group["actions"], k, "actions"),
                "timestamps": self._read(group["timestamps"], k, "timestamps")}

    def frames(self, k: int, camera: str, index: Any = slice(None)) -> np.ndarray:
        """uint8 RGB frames of `camera` in episode k: (H, W, 3) for an int, else (n, H, W, 3)."""
        if camera not in self.spec.cameras:
            raise DatasetError(self.path, f"no camera {camera!r}; cameras: {self.spec.cameras}")
        dataset = self._group(self._check(k))["obs"][self.spec.image_key(camera)]
        try:
            return dataset[index]
        except OSError as e:
            raise DatasetError(self.path, f"cannot read episode {k} camera {camera}: {e}") from None

    # Internals ------------------------------------------------------------------------------
    def _check(self, k: int) -> int:
        if k not in self._lengths:
            raise DatasetError(self.path, f"no episode {k} (the file has {self.n_episodes}: "
                                          f"{_ranges(self._episode_ids)})")
        return k

    def _group(self, k: int) -> h5py.Group:
        if self._h5 is None:
            raise DatasetError(self.path, "reader is closed")
        return self._h5["data"][episode_group_name(k)]

    def _read(self, dataset: h5py.Dataset, k: int, key: str) -> np.ndarray:
        """The whole array; a float one must be finite (DatasetError naming episode, key, row)."""
        try:
            array = dataset[()]
        except OSError as e:
            raise DatasetError(self.path, f"cannot read episode {k} key {key}: {e}") from None
        if np.issubdtype(array.dtype, np.floating) and array.size:
            finite = np.isfinite(array.reshape(len(array), -1))
            if not finite.all():
                row, column = (int(i[0]) for i in np.nonzero(~finite))
                value = array.reshape(len(array), -1)[row, column]
                raise DatasetError(self.path, f"episode {k} key {key} row {row} (column {column}) "
                                              f"is {value}: observations and actions must be "
                                              f"finite")
        return array

    @property
    def h5(self) -> h5py.File:
        """The open h5py file (read-only)."""
        return self._h5

    def close(self) -> None:
        if self._h5 is not None:
            self._h5.close()
            self._h5 = None

    def __enter__(self) -> "DatasetReader":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return (f"DatasetReader({self.path!r}, task={self.spec.task!r}, "
                f"episodes={self.n_episodes}, steps={self.n_steps})")


def wrench_tared(path: str | os.PathLike, episodes=None) -> bool:
    """Whether the F/T readings of the episodes (default: all) were tared (their scenario's
    ``wrench_sensor.tare``; episodes recorded before the tare existed were not). Mixed
    episodes are an error naming one of each."""
    import yaml

    seen: dict[bool, int] = {}
    with DatasetReader(path) as reader:
        for k in (reader.episode_ids() if episodes is None else episodes):
            text = reader.episode_attrs(k).scenario_yaml or ""
            scenario = yaml.safe_load(text) or {}
            tare = bool((scenario.get("wrench_sensor") or {}).get("tare", False))
            seen.setdefault(tare, k)
    if len(seen) > 1:
        raise DatasetError(path, f"episode {seen[True]} has tared F/T readings and episode "
                                 f"{seen[False]} has not; train on one kind")
    return bool(next(iter(seen), False))


def count_episodes(path: str | os.PathLike) -> int:
    """How many complete episodes `path` holds (0 when it does not exist)."""
    if not os.path.exists(path):
        return 0
    with DatasetReader(path) as reader:
        return reader.n_episodes


def _ranges(ids: list[int]) -> str:
    if not ids:
        return "none"
    parts, start, prev = [], ids[0], ids[0]
    for k in ids[1:] + [None]:
        if k is not None and k == prev + 1:
            prev = k
            continue
        parts.append(str(start) if start == prev else f"{start}-{prev}")
        if k is not None:
            start = prev = k
    return ", ".join(parts)

"""DatasetWriter: append episodes to one HDF5 file per task, one atomic commit per episode.

    spec = DatasetSpec(task="grinding", arms=("r1",), cameras=("wrist_r1",), image_shape=(96, 96))
    with DatasetWriter("outputs/grinding.h5", spec, mode="a") as writer:   # "a" resumes
        for k in range(writer.next_episode_index, 40):
            episode, attrs = collect(seed=k)     # {"obs": {...}, "actions": ..., "timestamps": ...}
            writer.write_episode(episode, attrs)

A new file is built as <file>.tmp and renamed into place; each episode is then appended in
place through a rollback journal (see journal.py), so killing the process at any moment loses
at most the episode being written and leaves a readable file. The HDF5 file is open only
inside write_episode: between episodes it is closed and complete on disk.
"""

from __future__ import annotations

import os
from typing import Any, Mapping

import h5py
import numpy as np

from dipcom_drake.data import journal
from dipcom_drake.data.schema import (
    DatasetError,
    DatasetSpec,
    EpisodeAttrs,
    IMAGE_DTYPE,
    check_episode_arrays,
    episode_group_name,
    list_episodes,
    open_h5_readonly,
    validate,
)

COMPRESSIONS = ("lzf", "gzip", "none")


class DatasetWriter:
    """Writes episodes of one DatasetSpec to `path`.

    mode "w" creates (or replaces) the file; mode "a" appends to an existing dataset of the
    same spec (creating it if absent), after rolling back a crashed writer's unfinished
    episode. Holds an exclusive lock (<file>.lock) until close().
    """

    def __init__(self, path: str | os.PathLike, spec: DatasetSpec, mode: str = "w",
                 compression: str = "lzf", compression_level: int = 4):
        self.path = os.fspath(path)
        self.spec = spec
        if mode not in ("w", "a"):
            raise ValueError(f"mode must be 'w' or 'a', got {mode!r}")
        if compression not in COMPRESSIONS:
            raise ValueError(f"compression must be one of {COMPRESSIONS}, got {compression!r}")
        self.compression = compression
        self.compression_level = int(compression_level)
        _check_writable_location(self.path)
        try:
            self._lock = journal.WriterLock(self.path)
        except OSError as e:
            raise DatasetError(self.path, f"cannot create the lock file ({e})") from None
        try:
            if mode == "w" or not os.path.exists(self.path):
                self._create()
                self._episode_ids: list[int] = []
            else:
                journal.recover(self.path)
                with open_h5_readonly(self.path) as h5:
                    validate(h5, expected_spec=spec)
                    self._episode_ids = list_episodes(h5, self.path)
        except BaseException:
            self._lock.release()
            raise

    # Bookkeeping -------------------------------------------------------------------------
    @property
    def episode_ids(self) -> list[int]:
        """Indices k of the committed episodes demo_<k>."""
        return list(self._episode_ids)

    @property
    def n_episodes(self) -> int:
        """How many episodes are committed (what `--resume` continues from)."""
        return len(self._episode_ids)

    @property
    def next_episode_index(self) -> int:
        return self._episode_ids[-1] + 1 if self._episode_ids else 0

    # Writing ----------------------------------------------------------------------------
    def write_episode(self, episode: Mapping[str, Any],
                      attrs: EpisodeAttrs | Mapping[str, Any]) -> int:
        """Check, write and commit one episode atomically; return its index k.

        episode: {"obs": {"<camera>.rgb": uint8 (T, H, W, 3), "<arm>.pose": (T, 9),
        "<arm>.gripper_width": (T, 1), "<arm>.wrench": (T, 6), optional
        "<arm>.contact_normal_force": (T,)}, "actions": (T, 16 * n_arms),
        "timestamps": (T,) (optional: k / action_rate_hz)}.
        attrs: EpisodeAttrs or a dict of its fields (style, seed, success required).
        """
        if self._lock is None:
            raise DatasetError(self.path, "writer is closed")
        try:
            attrs = EpisodeAttrs.coerce(attrs)
        except ValueError as e:
            raise DatasetError(self.path, f"bad episode attributes: {e}") from None
        arrays = check_episode_arrays(self.spec, episode, self.path)
        index = self.next_episode_index
        length = len(arrays["actions"])
        try:
            journaled = journal.JournaledFile(self.path)
        except OSError as e:
            raise DatasetError(self.path, f"cannot open for appending ({e})") from None
        try:
            with h5py.File(journaled, "r+") as h5:
                group = h5["data"].create_group(episode_group_name(index))
                for name, array in arrays.items():
                    group.create_dataset(name, data=array, **self._dataset_options(array))
                group.attrs.update(attrs.to_h5_attrs(length))
            journaled.commit()
        except BaseException:
            journaled.rollback()
            raise
        self._episode_ids.append(index)
        return index

    def _dataset_options(self, array: np.ndarray) -> dict[str, Any]:
        if array.dtype != IMAGE_DTYPE:
            return {}  # low-dimensional arrays are small: contiguous, uncompressed
        options: dict[str, Any] = {"chunks": (1, *array.shape[1:])}  # one chunk per frame
        if self.compression == "lzf":
            options["compression"] = "lzf"
        elif self.compression == "gzip":
            options.update(compression="gzip", compression_opts=self.compression_level)
        return options

    def _create(self) -> None:
        # Roll back a crashed commit first: its journal must never meet the new file.
        journal.recover(self.path)
        temporary = self.path + ".tmp"
        try:
            with h5py.File(temporary, "w") as h5:
                h5.attrs.update(self.spec.to_attrs())
                h5.create_group("data")
            with open(temporary, "rb+") as f:
                os.fsync(f.fileno())
            os.replace(temporary, self.path)
        except OSError as e:
            raise DatasetError(self.path, f"cannot create the dataset file ({e})") from None
        finally:
            if os.path.exists(temporary):
                os.unlink(temporary)
        journal.fsync_dir(self.path)

    # Lifetime ------------------------------------------------------------------------------
    def close(self) -> None:
        if self._lock is not None:
            self._lock.release()
            self._lock = None

    def __enter__(self) -> "DatasetWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"DatasetWriter({self.path!r}, task={self.spec.task!r}, episodes={self.n_episodes})"


def _check_writable_location(path: str) -> None:
    folder = os.path.dirname(os.path.abspath(path))
    if os.path.isdir(path):
        raise DatasetError(path, "is a directory; give a file path such as <folder>/<task>.h5")
    if not os.path.exists(folder):
        raise DatasetError(path, f"output folder {folder} does not exist")
    if not os.path.isdir(folder):
        raise DatasetError(path, f"{folder} is not a folder")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise DatasetError(path, f"output folder {folder} is not writable")
    if os.path.exists(path) and not os.access(path, os.W_OK):
        raise DatasetError(path, "the file exists and is not writable")

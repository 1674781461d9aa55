"""Normalization statistics of a dataset, computed once and cached next to the file.

    stats = load_or_compute_stats("outputs/grinding.h5")
    stats["action"]["min"]      # np.ndarray (16 * n_arms,), float64

Keys: "observation.state", "observation.wrench", "action"; each {"min", "max", "mean",
"std"} over every step of the non-failed episodes (population std). The cache
<file>.stats.json records the hash of the file's bytes (`dataset_hash`), so a changed file
is recomputed; the file's size and mtime let an unchanged file skip rehashing. `content_hash`
digests what the file holds instead, so a recollection of the same episodes gives the same
value (checkpoints record both).
"""

from __future__ import annotations

import hashlib
import json
import os
from typing import Any

import numpy as np

from dipcom_drake.data.reader import LOWDIM_KEYS, DatasetReader
from dipcom_drake.data.schema import DatasetError, episode_group_name, list_episodes, open_h5_readonly

STAT_NAMES = ("min", "max", "mean", "std")
_CACHE_FORMAT = "dipcom_drake.stats"
_CACHE_VERSION = 1


def stats_path(path: str | os.PathLike) -> str:
    return os.fspath(path) + ".stats.json"


def dataset_hash(path: str | os.PathLike) -> str:
    """BLAKE2b-128 hex digest of the file's bytes (any change to the file changes it)."""
    path = os.fspath(path)
    digest = hashlib.blake2b(digest_size=16)
    try:
        with open(path, "rb") as f:
            for block in iter(lambda: f.read(1 << 22), b""):
                digest.update(block)
    except OSError as e:
        raise DatasetError(path, f"cannot read file to hash it ({e})") from None
    return digest.hexdigest()


def _digest_attrs(digest, attrs) -> None:
    for key in sorted(attrs):
        value = attrs[key]
        digest.update(key.encode())
        if isinstance(value, (str, bytes)):
            digest.update(value.encode() if isinstance(value, str) else value)
        else:
            arr = np.asarray(value)
            digest.update(f"{arr.dtype.str}{arr.shape}".encode())
            digest.update(arr.tobytes() if arr.dtype != object else repr(arr.tolist()).encode())


def content_hash(path: str | os.PathLike) -> str:
    """BLAKE2b-128 hex digest of what the dataset holds, not of how HDF5 laid it out.

    The file's attributes, then every episode in index order: its attributes and each array's
    name, dtype, shape and values. The same episodes collected again (by any number of
    workers, finishing in any order) give the same digest, where the bytes (`dataset_hash`)
    differ; any changed value, attribute or episode changes it. Reads every array once.
    """
    import h5py

    path = os.fspath(path)
    digest = hashlib.blake2b(digest_size=16)
    try:
        with open_h5_readonly(path) as f:
            _digest_attrs(digest, f.attrs)
            for k in list_episodes(f, path):
                name = episode_group_name(k)
                group = f["data"][name]
                digest.update(name.encode())
                _digest_attrs(digest, group.attrs)
                arrays = []
                group.visititems(lambda n, o: arrays.append(n) if isinstance(o, h5py.Dataset) else None)
                for key in sorted(arrays):
                    arr = group[key]
                    digest.update(f"{key}{arr.dtype.str}{arr.shape}".encode())
                    step = max(1, (1 << 26) // max(1, arr.dtype.itemsize * int(np.prod(arr.shape[1:]))))
                    for start in range(0, arr.shape[0] if arr.ndim else 1, step):
                        block = arr[start:start + step] if arr.ndim else arr[()]
                        digest.update(np.ascontiguousarray(block).tobytes())
    except OSError as e:
        raise DatasetError(path, f"cannot read file to hash its content ({e})") from None
    return digest.hexdigest()


def compute_stats(source: DatasetReader | str | os.PathLike, include_failed: bool = False,
                  episodes=None) -> dict[str, dict[str, np.ndarray]]:
    """{key: {"min", "max", "mean", "std"}} over all steps of the (non-failed) episodes, or of
    `episodes` (indices) only: a training split's statistics leave its validation out."""
    if not isinstance(source, DatasetReader):
        with DatasetReader(source) as reader:
            return compute_stats(reader, include_failed, episodes)
    reader = source
    ids = reader.select(include_failed=include_failed) if episodes is None else list(episodes)
    if not ids:
        raise DatasetError(reader.path, "no episodes to compute statistics over")
    sums: dict[str, Any] = {}
    for k in ids:
        lowdim = reader.load_lowdim(k)
        for key in LOWDIM_KEYS:
            x = lowdim[key]
            if key not in sums:
                sums[key] = {"n": 0, "sum": 0.0, "sumsq": 0.0, "min": x.min(0),
                             "max": x.max(0), "shift": x[0].copy()}
            s = sums[key]
            centered = x - s["shift"]  # shifted sums keep the variance accurate
            s["n"] += len(x)
            s["sum"] = s["sum"] + centered.sum(0)
            s["sumsq"] = s["sumsq"] + (centered ** 2).sum(0)
            s["min"], s["max"] = np.minimum(s["min"], x.min(0)), np.maximum(s["max"], x.max(0))
    stats = {}
    for key, s in sums.items():
        mean_centered = s["sum"] / s["n"]
        variance = np.maximum(s["sumsq"] / s["n"] - mean_centered ** 2, 0.0)
        stats[key] = {"min": s["min"], "max": s["max"], "mean": s["shift"] + mean_centered,
                      "std": np.sqrt(variance)}
    return stats


def load_or_compute_stats(path: str | os.PathLike, include_failed: bool = False,
                          cache_path: str | os.PathLike | None = None
                          ) -> dict[str, dict[str, np.ndarray]]:
    """The statistics of `path`, from its cache when the file is unchanged, else recomputed.

    The cache is rewritten atomically; a folder that is not writable just skips caching.
    """
    path = os.fspath(path)
    cache_path = stats_path(path) if cache_path is None else os.fspath(cache_path)
    with DatasetReader(path) as reader:  # validates first (and recovers a crashed writer)
        fingerprint = _fingerprint(path)
        cached = _read_cache(cache_path)
        content_hash = None
        if cached is not None and cached.get("include_failed") == include_failed:
            if cached.get("fingerprint") == fingerprint:
                return _stats_from_json(cached["stats"])
            content_hash = dataset_hash(path)
            if cached.get("dataset_hash") == content_hash:
                _write_cache(cache_path, {**cached, "fingerprint": fingerprint})
                return _stats_from_json(cached["stats"])
        stats = compute_stats(reader, include_failed)
        n_steps = sum(reader.episode_length(k)
                      for k in reader.select(include_failed=include_failed))
    content_hash = content_hash or dataset_hash(path)
    _write_cache(cache_path, {
        "format": _CACHE_FORMAT, "version": _CACHE_VERSION, "dataset": os.path.basename(path),
        "dataset_hash": content_hash, "fingerprint": fingerprint,
        "include_failed": include_failed, "n_steps": n_steps,
        "stats": {key: {name: np.asarray(value).tolist() for name, value in entry.items()}
                  for key, entry in stats.items()},
    })
    return stats


def _fingerprint(path: str) -> list[int]:
    st = os.stat(path)
    return [st.st_size, st.st_mtime_ns, st.st_ino]


def _read_cache(cache_path: str) -> dict | None:
    try:
        with open(cache_path) as f:
            cached = json.load(f)
    except (OSError, ValueError):
        return None
    if not isinstance(cached, dict) or cached.get("format") != _CACHE_FORMAT \
            or cached.get("version") != _CACHE_VERSION or not isinstance(cached.get("stats"), dict):
        return None
    return cached


def _write_cache(cache_path: str, content: dict) -> None:
    temporary = f"{cache_path}.{os.getpid()}.tmp"
    try:
        with open(temporary, "w") as f:
            json.dump(content, f, indent=1)
        os.replace(temporary, cache_path)
    except OSError:
        if os.path.exists(temporary):
            os.unlink(temporary)


def _stats_from_json(stats: dict) -> dict[str, dict[str, np.ndarray]]:
    return {key: {name: np.asarray(entry[name], dtype=np.float64) for name in STAT_NAMES}
            for key, entry in stats.items()}

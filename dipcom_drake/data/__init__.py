"""Demonstration datasets: schema (keys and shapes defined once), writer, reader, sampler.

    schema.py     DatasetSpec, EpisodeAttrs, DatasetError, validate(file)
    writer.py     DatasetWriter(path, spec, mode="w" | "a"): one atomic commit per episode
    journal.py    the rollback journal that makes those commits survive kill -9
    reader.py     DatasetReader(path, expected_spec=None): validated, read-only
    sampler.py    WindowDataset: torch Dataset of (To observations, Tp actions) windows
    stats.py      compute_stats / load_or_compute_stats / dataset_hash
    synthetic.py  make_synthetic_dataset for tests
    figures.py    force profile and frame grid figures
    throughput.py sampler and compression throughput

Nothing here imports pydrake. The torch-based sampler is imported on first use, so writing
and reading need only numpy and h5py.
"""

from dipcom_drake.data.reader import DatasetReader, count_episodes
from dipcom_drake.data.schema import (
    FORMAT_VERSION,
    DatasetError,
    DatasetSpec,
    EpisodeAttrs,
    validate,
)
from dipcom_drake.data.writer import DatasetWriter

__all__ = [
    "FORMAT_VERSION", "DatasetError", "DatasetReader", "DatasetSpec", "DatasetWriter",
    "EpisodeAttrs", "WindowDataset", "compute_stats", "count_episodes", "dataset_hash",
    "load_or_compute_stats", "make_synthetic_dataset", "validate",
]

_LAZY = {
    "WindowDataset": "dipcom_drake.data.sampler",
    "compute_stats": "dipcom_drake.data.stats",
    "load_or_compute_stats": "dipcom_drake.data.stats",
    "dataset_hash": "dipcom_drake.data.stats",
    "make_synthetic_dataset": "dipcom_drake.data.synthetic",
}


def __getattr__(name):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'dipcom_drake.data' has no attribute {name!r}")

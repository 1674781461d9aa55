"""Policies: the interface, the registry, and constructors.

    POLICY_REGISTRY      {name: class}; a scripted expert registers here too
    PRESETS              {name: {preset: config overrides}}
    make_config(name, preset="cpu", **overrides) -> config dataclass
    make_policy(name, spec, preset="cpu", stats=..., **overrides) -> TorchPolicy
    load_policy(directory, expected_task=None, expected_spec=None, device=None) -> TorchPolicy

Nothing here imports pydrake: policies train and test with torch and numpy alone.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from dipcom_drake.policies.base import Policy, TorchPolicy
from dipcom_drake.policies.checkpoint import CheckpointError, CheckpointMismatchError
from dipcom_drake.policies.compact import PRESETS as COMPACT_PRESETS
from dipcom_drake.policies.compact import CompactConfig, CompactPolicy
from dipcom_drake.policies.config import Horizons, PolicyConfig, PolicySpec
from dipcom_drake.policies.dipcom import PRESETS as DIPCOM_PRESETS
from dipcom_drake.policies.dipcom import DipcomConfig, DipcomPolicy
from dipcom_drake.policies.normalizer import MinMaxNormalizer

POLICY_REGISTRY: dict[str, type[Policy]] = {
    DipcomPolicy.name: DipcomPolicy,
    CompactPolicy.name: CompactPolicy,
}

PRESETS: dict[str, dict[str, dict]] = {
    DipcomPolicy.name: DIPCOM_PRESETS,
    CompactPolicy.name: COMPACT_PRESETS,
}


def _learned_class(name: str) -> type[TorchPolicy]:
    if name not in POLICY_REGISTRY:
        raise KeyError(f"unknown policy {name!r}; registered: {sorted(POLICY_REGISTRY)}")
    cls = POLICY_REGISTRY[name]
    if not (isinstance(cls, type) and issubclass(cls, TorchPolicy)):
        raise TypeError(f"policy {name!r} is not a learned policy: it has no config or presets")
    return cls


def make_config(name: str, preset: str = "cpu", **overrides) -> PolicyConfig:
    """The config of ``name`` for ``preset`` with fields replaced (To/Tp/Ta go to horizons)."""
    cls = _learned_class(name)
    presets = PRESETS[name]
    if preset not in presets:
        raise KeyError(f"unknown preset {preset!r} for {name!r}; have {sorted(presets)}")
    return cls.config_class(**presets[preset]).with_overrides(**overrides)


def make_policy(name: str, spec: PolicySpec, preset: str = "cpu",
                stats: Mapping[str, Mapping[str, np.ndarray]] | None = None, **overrides) -> TorchPolicy:
    """A freshly initialized policy. ``stats`` from ``dipcom_drake.data.stats`` (required)."""
    if stats is None:
        raise ValueError("make_policy needs the dataset statistics (stats=load_or_compute_stats(...))")
    config = make_config(name, preset, **overrides)
    return _learned_class(name)(config, spec, stats, preset=preset)


def load_policy(directory, expected_task: str | None = None, expected_spec=None, device=None) -> TorchPolicy:
    """Load any registered learned policy from a checkpoint directory (class from config.json)."""
    return TorchPolicy.load(directory, expected_task=expected_task, expected_spec=expected_spec, device=device)


__all__ = [
    "POLICY_REGISTRY", "PRESETS", "Policy", "TorchPolicy", "DipcomPolicy", "DipcomConfig",
    "CompactPolicy", "CompactConfig", "PolicyConfig", "PolicySpec", "Horizons", "MinMaxNormalizer",
    "CheckpointError", "CheckpointMismatchError", "make_config", "make_policy", "load_policy",
]

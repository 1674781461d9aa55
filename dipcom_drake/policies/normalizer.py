"""Per-dimension min-max normalization to [-1, 1], as an nn.Module holding its statistics.

    x_n = 2 (x - min) / (max - min) - 1          when max - min >= eps
    x_n = 0, and back to (min + max) / 2          when max - min <  eps (a constant dimension)

Near-constant dimensions (a pose that hardly rotates, an unloaded torque axis) would make a
tiny change or sensor noise look like a large normalized one, so :func:`floor_ranges` widens
each dimension's range, about its centre, to at least a floor of its kind (position, 6-D
rotation, gripper, stiffness, force, torque); exactly constant dimensions stay constant.

Statistics come from the dataset (``dipcom_drake.data.stats``: {key: {"min", "max", "mean",
"std"}}); the module keeps all four as buffers (mean/std for the record) and saves them to
safetensors under names ``"<key>/<stat>"``. Images are not normalized here.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch
from torch import nn

STAT_NAMES = ("min", "max", "mean", "std")

# Kinds of the per-arm dimensions of each normalized key (the data contract's layout).
KIND_LAYOUT = {
    "observation.state": ("position",) * 3 + ("rotation_6d",) * 6 + ("gripper",),
    "observation.wrench": ("force",) * 3 + ("torque",) * 3,
    "action": ("position",) * 3 + ("rotation_6d",) * 6 + ("gripper",) + ("stiffness",) * 6,
}
FLOOR_KINDS = ("position", "rotation_6d", "gripper", "stiffness", "force", "torque")


def dimension_kinds(key: str, dim: int) -> tuple[str, ...]:
    """The kind of every dimension of `key` (dim = per-arm size times the number of arms)."""
    per_arm = KIND_LAYOUT[key]
    if dim % len(per_arm):
        raise ValueError(f"{key!r} has {dim} dims, not a multiple of {len(per_arm)} per arm")
    return per_arm * (dim // len(per_arm))


def floor_ranges(stats: Mapping[str, Mapping[str, np.ndarray]], floors,
                 eps: float = 1e-6) -> dict[str, dict[str, np.ndarray]]:
    """New statistics whose max - min is at least ``floors[kind]`` in every dimension of the keys
    of KIND_LAYOUT (widened symmetrically about (min + max) / 2); ``floors`` is a mapping or a
    sequence in FLOOR_KINDS order. Dimensions with max - min < eps (exactly constant in the
    data) and other keys are copied unchanged. Applying it twice changes nothing."""
    if not isinstance(floors, Mapping):
        floors = dict(zip(FLOOR_KINDS, floors, strict=True))
    out = {}
    for key, entry in stats.items():
        entry = {name: np.array(value, dtype=np.float64) for name, value in entry.items()}
        if key in KIND_LAYOUT:
            lo, hi = entry["min"].reshape(-1), entry["max"].reshape(-1)
            floor = np.array([floors[k] for k in dimension_kinds(key, lo.size)], dtype=np.float64)
            span = hi - lo
            widen = (span >= eps) & (span < floor)
            centre = (hi + lo) / 2
            entry["min"] = np.where(widen, centre - floor / 2, lo)
            entry["max"] = np.where(widen, centre + floor / 2, hi)
        out[key] = entry
    return out


def _module_name(key: str) -> str:
    return key.replace(".", "__")  # nn.ModuleDict names cannot hold dots


class MinMaxNormalizer(nn.Module):
    """Normalizes and unnormalizes the tensors of a batch dict, key by key."""

    def __init__(self, stats: Mapping[str, Mapping[str, np.ndarray]], keys=None, eps: float = 1e-6):
        super().__init__()
        keys = tuple(stats.keys() if keys is None else keys)
        missing = [k for k in keys if k not in stats]
        if missing:
            raise KeyError(f"normalizer statistics missing for {missing}; have {sorted(stats)}")
        self.keys = keys
        self.eps = float(eps)
        self.stats = nn.ModuleDict()
        for key in keys:
            m = nn.Module()
            s = stats[key]
            lo = torch.as_tensor(np.asarray(s["min"]), dtype=torch.float32).reshape(-1)
            hi = torch.as_tensor(np.asarray(s["max"]), dtype=torch.float32).reshape(-1)
            if lo.shape != hi.shape:
                raise ValueError(f"stats[{key!r}]: min {tuple(lo.shape)} and max {tuple(hi.shape)} differ")
            if torch.any(hi < lo):
                raise ValueError(f"stats[{key!r}]: max < min in some dimension")
            for name in STAT_NAMES:
                if name in ("min", "max"):
                    v = lo if name == "min" else hi
                else:
                    v = torch.as_tensor(np.asarray(s.get(name, np.zeros(lo.shape))), dtype=torch.float32)
                    v = v.reshape(-1)
                # Not persistent: the statistics are saved to normalizer.safetensors, once.
                m.register_buffer(name, v.clone(), persistent=False)
            self.stats[_module_name(key)] = m

    def _scale_offset(self, key: str):
        m = self.stats[_module_name(key)]
        rng = m.max - m.min
        const = rng < self.eps
        half = torch.where(const, torch.ones_like(rng), rng / 2)
        centre = (m.max + m.min) / 2
        return half, centre, const

    def normalize(self, key: str, x: torch.Tensor) -> torch.Tensor:
        half, centre, const = self._scale_offset(key)
        y = (x - centre) / half
        return torch.where(const, torch.zeros_like(y), y)

    def unnormalize(self, key: str, x: torch.Tensor) -> torch.Tensor:
        half, centre, const = self._scale_offset(key)
        y = x * half + centre
        return torch.where(const, centre.expand_as(y), y)

    def normalize_batch(self, batch: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """A new dict with the known keys normalized (the input dict is not modified)."""
        return {k: (self.normalize(k, v) if k in self.keys else v) for k, v in batch.items()}

    def dim(self, key: str) -> int:
        return int(self.stats[_module_name(key)].min.numel())

    # Serialization --------------------------------------------------------------------------
    def stats_tensors(self) -> dict[str, torch.Tensor]:
        """{"<key>/<stat>": tensor} for safetensors."""
        out = {}
        for key in self.keys:
            m = self.stats[_module_name(key)]
            for name in STAT_NAMES:
                out[f"{key}/{name}"] = getattr(m, name).detach().cpu().contiguous()
        return out

    @staticmethod
    def stats_from_tensors(tensors: Mapping[str, torch.Tensor]) -> dict[str, dict[str, np.ndarray]]:
        out: dict[str, dict[str, np.ndarray]] = {}
        for name, t in tensors.items():
            key, _, stat = name.rpartition("/")
            if not key or stat not in STAT_NAMES:
                raise ValueError(f"unexpected normalizer entry {name!r}")
            out.setdefault(key, {})[stat] = t.numpy()
        return out

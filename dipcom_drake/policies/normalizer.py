"""Per-dimension min-max normalization to [-1, 1], as an nn.Module holding its statistics.

    x_n = 2 (x - min) / (max - min) - 1          when max - min >= eps
    x_n = 0, and back to (min + max) / 2          when max - min <  eps (a constant dimension)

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

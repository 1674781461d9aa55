"""Intervals and tests of the evaluation protocol (numpy only).

* success rates: Wilson score intervals (:func:`wilson_interval`), which stay inside [0, 1]
  and are honest at 0/n and n/n, where the normal approximation gives a zero-width interval;
* means: percentile bootstrap intervals (:func:`bootstrap_interval`), seeded;
* two policies on the same seeds: the paired difference, its bootstrap interval and an exact
  two-sided sign test over the seeds where they differ (:func:`paired_difference`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

Z95 = 1.959963984540054
BOOTSTRAP_SAMPLES = 10_000
BOOTSTRAP_SEED = 20261221


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float] | None:
    """The Wilson score interval of a binomial proportion, as fractions (None for n = 0)."""
    if n <= 0:
        return None
    if not 0 <= successes <= n:
        raise ValueError(f"successes {successes} not in [0, n = {n}]")
    p = successes / n
    z2 = z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / (1 + z2 / n)
    lo = 0.0 if successes == 0 else max(0.0, centre - half)
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return lo, hi


def _finite(values) -> np.ndarray:
    v = np.asarray([x for x in values if x is not None], float)
    return v[np.isfinite(v)]


def bootstrap_interval(values: Sequence[float], level: float = 0.95,
                       samples: int = BOOTSTRAP_SAMPLES,
                       seed: int = BOOTSTRAP_SEED) -> tuple[float, float] | None:
    """Percentile bootstrap interval of the mean of the finite `values` (None with fewer than
    two). Seeded: the same values give the same interval."""
    v = _finite(values)
    if v.size < 2:
        return None
    rng = np.random.default_rng(seed)
    means = v[rng.integers(0, v.size, size=(samples, v.size))].mean(axis=1)
    alpha = (1.0 - level) / 2.0
    lo, hi = np.quantile(means, [alpha, 1.0 - alpha])
    return float(lo), float(hi)


def sign_test(differences: Sequence[float]) -> dict:
    """Exact two-sided sign test of the median difference being 0: the seeds where a is ahead,
    behind and tied, and the binomial p-value over the untied ones."""
    d = _finite(differences)
    ahead, behind = int((d > 0).sum()), int((d < 0).sum())
    n = ahead + behind
    if n == 0:
        p = 1.0
    else:
        k = min(ahead, behind)
        tail = sum(math.comb(n, i) for i in range(k + 1)) / 2.0 ** n
        p = min(1.0, 2.0 * tail)
    return {"ahead": ahead, "behind": behind, "ties": int(d.size - n), "p_value": float(p)}


def paired_difference(a: dict[int, float], b: dict[int, float]) -> dict | None:
    """a - b over the seeds both have (a value per seed): the mean difference, its bootstrap
    interval and the sign test. None when they share no seed."""
    seeds = sorted(set(a) & set(b))
    pairs = [(a[s], b[s]) for s in seeds
             if a[s] is not None and b[s] is not None
             and np.isfinite(a[s]) and np.isfinite(b[s])]
    if not pairs:
        return None
    d = np.array([x - y for x, y in pairs], float)
    return {"n": int(d.size), "mean": float(d.mean()), "ci95": bootstrap_interval(d),
            "sign_test": sign_test(d)}


def rate_with_interval(values: Sequence[float]) -> dict:
    """A success rate [%] from 0/1 values with its Wilson 95 % interval [%]."""
    v = _finite(values)
    k, n = int(np.round(v.sum())), int(v.size)
    interval = wilson_interval(k, n)
    return {"successes": k, "n": n, "percent": 100.0 * k / n if n else None,
            "ci95_percent": None if interval is None else [100.0 * interval[0],
                                                           100.0 * interval[1]]}


def format_interval(interval, digits: int = 1) -> str:
    """'[lo, hi]' or '-'."""
    if interval is None:
        return "-"
    lo, hi = interval
    return f"[{lo:.{digits}f}, {hi:.{digits}f}]"

"""Tool-path statistics of rollouts: how much paths vary, circle radius, lifts (numpy only).

- ``path_spread(paths)``: the mean pairwise distance [m] between tcp paths of several rollouts,
  each resampled at the same fractions of its duration. The paper observes that DIPCOM's
  approach paths vary like the demonstrators' while Comp-ACT repeats one; this is that spread.
- ``circle_radius(xy, window)``: the median distance [m] of the tcp from its own moving centre
  (the mean over one revolution), while in contact: the radius of a grinding circle.
- ``count_lifts(in_contact, z, ...)``: how often the tool leaves the surface for long enough
  and high enough to count as lifting to look (grinding) or to go back (erasing).
- ``landing_onsets(in_contact, rate)``: where the tool touches down from the air;
  ``landing_speeds(in_contact, z, rate)``: its downward speed just before each touchdown,
  what sets the impact force peak (every grinding peak over 60 N is one).
- ``plot_paths(...)``: the paths of every policy side by side (x-y and x-z), with their spread.
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import numpy as np


def resample_path(path: np.ndarray, n: int = 100) -> np.ndarray:
    """(T, d) samples at equal time steps -> (n, d) at equal fractions of the duration."""
    path = np.asarray(path, dtype=np.float64)
    if path.ndim != 2 or len(path) < 2:
        raise ValueError(f"a path needs at least 2 samples of shape (T, d), got {path.shape}")
    s = np.linspace(0.0, 1.0, len(path))
    u = np.linspace(0.0, 1.0, int(n))
    return np.stack([np.interp(u, s, path[:, j]) for j in range(path.shape[1])], axis=1)


def path_spread(paths: Sequence[np.ndarray], n: int = 100) -> float | None:
    """Mean over pairs (i < j) of the mean distance between paths i and j at equal fractions of
    their durations [same unit as the paths]; None with fewer than two paths."""
    if len(paths) < 2:
        return None
    resampled = np.stack([resample_path(p, n) for p in paths])  # (R, n, d)
    distances = [np.linalg.norm(resampled[i] - resampled[j], axis=1).mean()
                 for i in range(len(resampled)) for j in range(i + 1, len(resampled))]
    return float(np.mean(distances))


def circle_radius(xy: np.ndarray, window: int, mask: np.ndarray | None = None) -> float | None:
    """Median distance of the (T, 2) points from their centred moving mean over `window`
    samples (about one revolution), over the samples where `mask` holds; None if none do."""
    xy = np.asarray(xy, dtype=np.float64)
    window = max(1, int(window))
    if len(xy) < window:
        return None
    kernel = np.ones(window) / window
    pad = window // 2
    padded = np.pad(xy, ((pad, window - 1 - pad), (0, 0)), mode="edge")
    centre = np.stack([np.convolve(padded[:, j], kernel, mode="valid") for j in range(2)], axis=1)
    r = np.linalg.norm(xy - centre, axis=1)
    if mask is not None:
        r = r[np.asarray(mask, dtype=bool)]
    return float(np.median(r)) if r.size else None


def count_lifts(in_contact: np.ndarray, z: np.ndarray, rate_hz: float, min_duration: float = 0.5,
                min_height: float = 0.01) -> int:
    """Number of times contact ends, stays off at least `min_duration` [s] and the tool rises
    at least `min_height` [m] above its height at the lift-off before touching again."""
    contact = np.asarray(in_contact, dtype=bool)
    z = np.asarray(z, dtype=np.float64)
    lifts, i, T = 0, 0, len(contact)
    while i < T:
        if contact[i]:
            i += 1
            continue
        j = i
        while j < T and not contact[j]:
            j += 1
        had_contact_before = i > 0 and contact[i - 1]
        if had_contact_before and (j - i) / rate_hz >= min_duration \
                and z[i:j].max() - z[i - 1] >= min_height:
            lifts += 1
        i = j
    return lifts


def landing_onsets(in_contact: np.ndarray, rate_hz: float, min_off: float = 0.2,
                   window: float = 0.1) -> np.ndarray:
    """Sample indices k of the contact onsets that follow at least `min_off` [s] (and at least
    the `window` of landing_speeds) without contact: landings from the air, not contact
    flicker while pressing."""
    contact = np.asarray(in_contact, dtype=bool)
    n = max(1, int(round(window * rate_hz)))
    need_off = max(1, int(round(min_off * rate_hz)))
    onsets, off = [], 0
    for k in range(len(contact)):
        if not contact[k]:
            off += 1
            continue
        if off >= max(need_off, n) and k >= n:
            onsets.append(k)
        off = 0
    return np.asarray(onsets, dtype=np.int64)


def landing_speeds(in_contact: np.ndarray, z: np.ndarray, rate_hz: float, min_off: float = 0.2,
                   window: float = 0.1) -> np.ndarray:
    """Downward tcp speed [m/s] over the `window` [s] before each landing (landing_onsets):
    (z[k - n] - z[k]) * rate / n, n = round(window * rate) samples."""
    z = np.asarray(z, dtype=np.float64)
    n = max(1, int(round(window * rate_hz)))
    k = landing_onsets(in_contact, rate_hz, min_off, window)
    return (z[k - n] - z[k]) * rate_hz / n


def plot_paths(out_path: str | Path, paths: Mapping[str, Sequence[np.ndarray]],
               title: str = "tcp paths") -> None:
    """x-y and x-z of every rollout's path [mm], one column per policy, with its spread."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(paths)
    fig, axes = plt.subplots(2, len(names), figsize=(4.2 * len(names), 7.5), dpi=90, squeeze=False)
    for c, name in enumerate(names):
        spread = path_spread(paths[name])
        for p in paths[name]:
            p = 1000.0 * np.asarray(p)
            axes[0, c].plot(p[:, 0], p[:, 1], lw=0.8)
            axes[1, c].plot(p[:, 0], p[:, 2], lw=0.8)
        label = "n/a" if spread is None else f"{1000 * spread:.1f} mm"
        axes[0, c].set_title(f"{name}: {len(paths[name])} rollouts, spread {label}", fontsize=9)
        axes[0, c].set_xlabel("x [mm]")
        axes[0, c].set_ylabel("y [mm]")
        axes[1, c].set_xlabel("x [mm]")
        axes[1, c].set_ylabel("z [mm]")
        for ax in axes[:, c]:
            ax.grid(alpha=0.3)
            ax.set_aspect("equal", adjustable="datalim")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    Path(out_path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_path)
    plt.close(fig)


def turning_direction(xy: np.ndarray, mask: np.ndarray | None = None) -> float | None:
    """+1 when the (T, 2) path mostly turns counter-clockwise (seen from above) about its own
    centre over the samples where `mask` holds, -1 clockwise; None with fewer than 3 samples."""
    xy = np.asarray(xy, dtype=np.float64)
    if mask is not None:
        xy = xy[np.asarray(mask, dtype=bool)]
    if len(xy) < 3:
        return None
    r = xy - xy.mean(axis=0)
    cross = r[:-1, 0] * r[1:, 1] - r[:-1, 1] * r[1:, 0]
    total = float(cross.sum())
    return None if total == 0.0 else float(np.sign(total))


def window_turns(xy: np.ndarray, mask: np.ndarray, window: int) -> np.ndarray:
    """The turning sign (+1 counter-clockwise, -1 clockwise, 0 none) of each half-overlapping
    `window`-sample stretch of the (T, 2) path in which `mask` (pressed) holds for at least 90 %
    of the samples, each about its own centre."""
    xy = np.asarray(xy, dtype=np.float64)
    mask = np.asarray(mask, dtype=bool)
    n = min(len(xy), len(mask))
    step = max(1, window // 2)
    signs = []
    for start in range(0, n - window + 1, step):
        if mask[start:start + window].mean() < 0.9:
            continue
        turn = turning_direction(xy[start:start + window])
        signs.append(0.0 if turn is None else turn)
    return np.asarray(signs)


def turning_consistency(xy: np.ndarray, mask: np.ndarray, window: int) -> float | None:
    """The share of the pressed windows (`window_turns`) that turn the way most of them do: 1
    for a tool that keeps one circling direction, near 0.5 for one that changes it from chunk
    to chunk; None with fewer than 3 windows."""
    signs = window_turns(xy, mask, window)
    signs = signs[signs != 0]
    if len(signs) < 3:
        return None
    return float(max((signs > 0).mean(), (signs < 0).mean()))


def contact_phases(in_contact: np.ndarray, rate_hz: float, min_duration: float = 0.5) -> np.ndarray:
    """Durations [s] of the runs of contact lasting at least `min_duration` (how long the tool
    pressed before each lift)."""
    contact = np.asarray(in_contact, dtype=bool)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], contact.astype(int), [0]])))
    durations = (edges[1::2] - edges[::2]) / rate_hz
    return durations[durations >= min_duration]


def stroke_direction(x: np.ndarray, mask: np.ndarray | None = None) -> float | None:
    """+1 when the tool mostly moves toward +x while `mask` holds (rubbing), -1 toward -x."""
    x = np.asarray(x, dtype=np.float64)
    dx = np.diff(x)
    if mask is not None:
        m = np.asarray(mask, dtype=bool)
        dx = dx[m[1:] & m[:-1]]
    total = float(dx.sum()) if dx.size else 0.0
    return None if total == 0.0 else float(np.sign(total))

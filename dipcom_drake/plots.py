"""Force-profile figures of evaluation rollouts: mean and SD of the normal contact force.

The paper's force figures (grinding, eraser) draw, per method, the normal contact force averaged
over rollouts as a bold line and its standard deviation as a shaded band. Here a method's
rollouts are a list of (T_i,) force series sampled at the action rate; rollouts of different
lengths are averaged over the ones still running at each step.

``dipcom_drake.data.figures`` draws the same figure for a recorded dataset (it reads episodes
through a DatasetReader); this module draws it for rollouts held in memory, several methods on
one axis.
"""

from __future__ import annotations

import os
from typing import Mapping, Sequence

import matplotlib

matplotlib.use("Agg")  # files only, no display
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

# Colours per method family, so every figure draws a method the same way.
FAMILY_COLORS = {"scripted": "C0", "dipcom": "C1", "compact": "C2", "hold": "C7"}


def force_profile(series: Sequence[np.ndarray], rate_hz: float) -> dict:
    """{"time", "mean", "std", "count"} over rollouts at each step (population SD)."""
    series = [np.asarray(s, dtype=float).ravel() for s in series]
    if not series or max(len(s) for s in series) == 0:
        empty = np.zeros(0)
        return {"time": empty, "mean": empty, "std": empty, "count": np.zeros(0, int)}
    length = max(len(s) for s in series)
    stacked = np.full((len(series), length), np.nan)
    for i, s in enumerate(series):
        stacked[i, :len(s)] = s
    count = np.sum(~np.isnan(stacked), axis=0)
    return {"time": np.arange(length) / rate_hz, "mean": np.nanmean(stacked, axis=0),
            "std": np.nanstd(stacked, axis=0), "count": count}


def plot_force_profiles(profiles: Mapping[str, dict], out_path: str | os.PathLike, title: str,
                        families: Mapping[str, str] | None = None,
                        ylabel: str = "normal contact force [N]") -> str:
    """PNG: one mean line + SD band per method; `profiles` maps a legend label to a profile
    from :func:`force_profile` (with an optional "n" entry, the number of rollouts)."""
    families = families or {}
    figure, ax = plt.subplots(figsize=(7.5, 3.4))
    for i, (label, profile) in enumerate(profiles.items()):
        if len(profile["time"]) == 0:
            continue
        color = FAMILY_COLORS.get(families.get(label, ""), f"C{3 + i}")
        n = profile.get("n")
        ax.plot(profile["time"], profile["mean"], color=color, linewidth=2,
                label=f"{label} (n={n})" if n is not None else label)
        ax.fill_between(profile["time"], profile["mean"] - profile["std"],
                        profile["mean"] + profile["std"], color=color, alpha=0.22, linewidth=0)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    if ax.has_data():
        ax.legend(loc="upper right", fontsize=8)
    figure.tight_layout()
    out_path = os.fspath(out_path)
    os.makedirs(os.path.dirname(os.path.abspath(out_path)), exist_ok=True)
    figure.savefig(out_path, dpi=120)
    plt.close(figure)
    return out_path

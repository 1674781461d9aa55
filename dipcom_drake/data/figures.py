"""Figures of a dataset: the normal-force profile over demonstrations and a grid of frames.

The normal force of an arm is its recorded `<arm>.contact_normal_force` when the episode has
it, else the magnitude of one wrench force component (the tool axis z by default) or the
force norm.
"""

from __future__ import annotations

import os
from typing import Sequence

import matplotlib

matplotlib.use("Agg")  # files only, no display
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from dipcom_drake.data.reader import DatasetReader  # noqa: E402

FORCE_AXES = ("x", "y", "z", "norm")


def normal_force(reader: DatasetReader, k: int, arm: str, axis: str = "z",
                 prefer_contact: bool = True) -> tuple[np.ndarray, str]:
    """(normal force (T,) in N, where it came from) for `arm` in episode k."""
    contact_key = f"obs/{arm}.contact_normal_force"
    if prefer_contact and reader.has_key(k, contact_key):
        return reader.dataset(k, contact_key)[()], "contact_normal_force"
    force = reader.dataset(k, f"obs/{arm}.wrench")[()][:, :3]
    if axis == "norm":
        return np.linalg.norm(force, axis=1), "|wrench force|"
    return np.abs(force[:, "xyz".index(axis)]), f"|wrench f{axis}|"


def force_profile(reader: DatasetReader, episodes: Sequence[int], arm: str, axis: str = "z",
                  prefer_contact: bool = True) -> dict:
    """Mean and std over episodes at each step (over the episodes still running)."""
    forces, sources = [], set()
    for k in episodes:
        force, source = normal_force(reader, k, arm, axis, prefer_contact)
        forces.append(force)
        sources.add(source)
    length = max(len(f) for f in forces)
    stacked = np.full((len(forces), length), np.nan)
    for i, f in enumerate(forces):
        stacked[i, :len(f)] = f
    count = np.sum(~np.isnan(stacked), axis=0)
    mean = np.nanmean(stacked, axis=0)
    std = np.nanstd(stacked, axis=0)
    time = np.arange(length) / reader.spec.action_rate_hz
    return {"time": time, "mean": mean, "std": std, "count": count,
            "source": " / ".join(sorted(sources))}


def plot_force_profile(reader: DatasetReader, out_path: str, episodes: Sequence[int] | None = None,
                       include_failed: bool = False, axis: str = "z",
                       prefer_contact: bool = True) -> str:
    """PNG: per arm, mean (line) and standard deviation (band) of the normal force over time."""
    episodes = reader.select(episodes, include_failed=include_failed)
    if not episodes:
        raise ValueError(f"{reader.path}: no episodes to plot")
    arms = reader.spec.arms
    figure, axes = plt.subplots(len(arms), 1, figsize=(7, 2.8 * len(arms)), squeeze=False,
                                sharex=True)
    for ax, arm in zip(axes[:, 0], arms):
        profile = force_profile(reader, episodes, arm, axis, prefer_contact)
        ax.plot(profile["time"], profile["mean"], color="C0", linewidth=2,
                label=f"demonstrations (n={len(episodes)})")
        ax.fill_between(profile["time"], profile["mean"] - profile["std"],
                        profile["mean"] + profile["std"], color="C0", alpha=0.25, linewidth=0)
        ax.set_ylabel(f"{arm} normal force [N]")
        ax.set_title(f"{reader.spec.task}: {arm} ({profile['source']})", fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    axes[-1, 0].set_xlabel("time [s]")
    figure.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(out_path)), exist_ok=True)
    figure.savefig(out_path, dpi=120)
    plt.close(figure)
    return out_path


def plot_frame_grid(reader: DatasetReader, out_path: str, camera: str,
                    episodes: Sequence[int] | None = None, n_episodes: int = 4, n_times: int = 5,
                    include_failed: bool = True) -> str:
    """PNG: rows are episodes, columns frames at evenly spaced times of each episode."""
    episodes = reader.select(episodes, include_failed=include_failed)[:n_episodes]
    if not episodes:
        raise ValueError(f"{reader.path}: no episodes to show")
    height, width = reader.spec.image_shape
    scale = 1.6 / max(height, width) * 1.0
    figure, axes = plt.subplots(len(episodes), n_times, squeeze=False,
                                figsize=(n_times * width * scale + 0.4,
                                         len(episodes) * height * scale + 0.4))
    for row, k in enumerate(episodes):
        length = reader.episode_length(k)
        steps = np.unique(np.linspace(0, length - 1, n_times).round().astype(int))
        frames = reader.frames(k, camera, steps)
        attrs = reader.episode_attrs(k)
        for col in range(n_times):
            ax = axes[row, col]
            ax.set_xticks([])
            ax.set_yticks([])
            if col < len(steps):
                ax.imshow(frames[col])
                ax.set_title(f"t={steps[col] / reader.spec.action_rate_hz:.1f}s", fontsize=7)
            else:
                ax.axis("off")
        axes[row, 0].set_ylabel(f"demo_{k}\nstyle {attrs.style}"
                                + ("" if attrs.success else "\nFAILED"), fontsize=7)
    figure.suptitle(f"{reader.spec.task}: {camera}", fontsize=9)
    figure.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(out_path)), exist_ok=True)
    figure.savefig(out_path, dpi=120)
    plt.close(figure)
    return out_path

"""The benchmark's sections and their sizes (FULL, QUICK), and the progress bar and the
statistics that every section uses."""

from __future__ import annotations

import sys
from dataclasses import dataclass

import numpy as np

SECTIONS = ("sim", "controller", "policy", "train", "closed-loop", "data")
# Sections run only when named (not part of "all").
EXTRA_SECTIONS = ("shipped",)


@dataclass(frozen=True)
class Sizes:
    """How big each section's measurements are."""

    # sim: tasks, episode length [s].
    sim_tasks: tuple[str, ...]
    sim_duration: float
    # controller: simulated time per timing run [s].
    controller_duration: float
    # policy: DDIM step counts of DIPCOM; timed chunks per repetition; untimed warm-up chunks.
    ddim_steps: tuple[int, ...]
    chunks_per_rep: int
    warmup_chunks: int
    # train: presets per policy; timed optimizer steps per repetition; batch size (None:
    # the preset's).
    train_presets: tuple[str, ...] | None
    train_steps: int
    train_batch_size: int | None
    # closed-loop: preset, episode length [s].
    closed_loop_preset: str
    closed_loop_duration: float
    # data: synthetic episodes x steps, batch size, timed batches, DataLoader worker counts.
    data_episodes: int
    data_steps: int
    data_batch_size: int
    data_batches: int
    data_workers: tuple[int, ...]


FULL = Sizes(sim_tasks=("grinding", "eraser", "peg", "peg_cuboid"), sim_duration=2.0,
             controller_duration=1.0, ddim_steps=(1, 10, 16, 100), chunks_per_rep=10,
             warmup_chunks=3, train_presets=None, train_steps=2, train_batch_size=None,
             closed_loop_preset="cpu", closed_loop_duration=2.0, data_episodes=6,
             data_steps=300, data_batch_size=64, data_batches=10, data_workers=(0, 2))
QUICK = Sizes(sim_tasks=("peg",), sim_duration=0.1, controller_duration=0.02,
              ddim_steps=(1, 10), chunks_per_rep=2, warmup_chunks=1, train_presets=("tiny",),
              train_steps=1, train_batch_size=4, closed_loop_preset="cpu",
              closed_loop_duration=0.2, data_episodes=2, data_steps=60, data_batch_size=8,
              data_batches=3, data_workers=(0,))


def progress_bar(iterable, desc: str, total: int | None = None):
    from tqdm import tqdm

    return tqdm(iterable, desc=desc, total=total, leave=False, file=sys.stderr, disable=None)


def summary_stats(values) -> dict:
    v = np.asarray(values, dtype=float)
    return {"median": float(np.median(v)), "min": float(v.min()), "max": float(v.max()),
            "n": int(len(v))}

"""The reward of each task's Gymnasium environment: the gain, over one step, of the quantity the
task's metric grows with.

A progress function maps one recorded row of the task's signals ({port name: values}, as
:class:`dipcom_drake.episode_log.StepRecorder` logs them) to a number; the reward of a step is the
number after it minus the number before it, so an episode's rewards add up to its final
progress minus its start:

    grinding      percent of fine powder        (points of percent per step)
    eraser        percent of the marks erased   (points of percent per step)
    peg, peg_cuboid  insertion depth [mm] of the peg tip in the bore: 0 above the entrance or
                  off the hole axis by more than the success tolerance, at most the hole depth
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import numpy as np


def _fine_powder_percent(signals: Mapping) -> float:
    return 100.0 * float(signals["fine_fraction"][0])


def _percent_erased(signals: Mapping) -> float:
    return float(signals["percent_erased"][0])


def _insertion_depth_mm(signals: Mapping) -> float:
    from dipcom_drake.tasks.insertion import HOLE_DEPTH, LATERAL_TOLERANCE

    depth, lateral = float(signals["insertion_depth"][0]), float(signals["lateral_error"][0])
    if lateral > LATERAL_TOLERANCE:
        return 0.0
    return 1000.0 * float(np.clip(depth, 0.0, HOLE_DEPTH))


# Task name -> progress of one row of its signals.
PROGRESS: dict[str, Callable[[Mapping], float]] = {
    "grinding": _fine_powder_percent,
    "eraser": _percent_erased,
    "peg": _insertion_depth_mm,
    "peg_cuboid": _insertion_depth_mm,
}

# What the reward of each task counts, for docs and ``info``.
PROGRESS_UNITS = {"grinding": "percent fine powder", "eraser": "percent erased",
                  "peg": "insertion depth mm", "peg_cuboid": "insertion depth mm"}

"""Peg insertion: the success metric on constructed signals, and a short scripted episode."""

import numpy as np
import pytest

from dipcom_drake.assets import PART_DIMENSIONS
from dipcom_drake.cell import expert_action_source
from dipcom_drake.rollout import run_episode
from dipcom_drake.scenario_load import load_scenario
from dipcom_drake.tasks import TASKS
from dipcom_drake.tasks.insertion import insertion_success

DEPTH = PART_DIMENSIONS["hole_depth"]
PEG = 0.02


def _signals(depth_after_release, release_at=2.0, end=4.0):
    t = np.arange(0.0, end, 1 / 30)
    depth = np.where(t < release_at, np.minimum(t / release_at, 1.0) * DEPTH,
                     depth_after_release)
    width = np.where(t < release_at, 0.018, 0.05)
    return t, depth, width


def test_success_needs_insert_release_and_hold():
    assert insertion_success(*_signals(DEPTH), PEG)["success"] == 1.0
    # Pulled out again after the release.
    assert insertion_success(*_signals(0.5 * DEPTH), PEG)["success"] == 0.0
    # Never released.
    t, depth, _ = _signals(DEPTH)
    assert insertion_success(t, depth, np.full_like(t, 0.018), PEG)["success"] == 0.0
    # Released, but less than 1 s before the end.
    assert insertion_success(*_signals(DEPTH, release_at=3.5), PEG)["success"] == 0.0
    # Only 80 % deep.
    t, depth, width = _signals(DEPTH)
    assert insertion_success(t, 0.8 * depth, width, PEG)["success"] == 0.0
    # Dropped: the tip far below the hole floor, or beside the part, is not inserted.
    assert insertion_success(*_signals(0.19), PEG)["success"] == 0.0
    lateral = np.where(t < 2.0, 0.0, 0.03)
    assert insertion_success(t, depth, width, PEG, lateral=lateral)["success"] == 0.0
    assert insertion_success(t, depth, width, PEG, lateral=np.zeros_like(t))["success"] == 1.0


@pytest.mark.parametrize("task", ["peg", "peg_cuboid"])
def test_short_scripted_insertion_makes_progress(task):
    scenario = TASKS[task].randomize(load_scenario(task), seed=1)
    log = run_episode(scenario, expert_action_source(scenario, style=0, seed=1), duration=4.0,
                      cameras=False)
    depth = log.signals["insertion_depth"][:, 0]
    assert depth[0] < -0.02  # starts above the opening
    assert depth.max() > 0.3 * DEPTH  # the peg went in
    assert log.events["rejected_target"] == 0


def test_max_depth_is_nan_when_the_tip_was_never_over_the_bore():
    t, depth, width = _signals(DEPTH)
    far = np.full_like(t, 0.03)
    assert np.isnan(insertion_success(t, depth, width, PEG, lateral=far)["max_insertion_depth_mm"])
    above = np.full_like(t, -0.04)  # over the bore, 4 cm above the entrance: measured
    got = insertion_success(t, above, width, PEG, lateral=np.zeros_like(t))
    assert got["max_insertion_depth_mm"] == pytest.approx(-40.0)
    assert insertion_success(t, depth, width, PEG)["max_insertion_depth_mm"] == \
        pytest.approx(1000 * DEPTH)

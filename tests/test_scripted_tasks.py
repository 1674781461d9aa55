"""Short scripted episodes of grinding and erasing make progress on their metrics, and the
cameras see the task state change."""

import numpy as np
import pytest

from dipcom_drake.cell import expert_action_source
from dipcom_drake.rollout import run_episode
from dipcom_drake.scenario_load import load_scenario
from dipcom_drake.tasks import TASKS


def _episode(task, duration, cameras=False, seed=0, style=0):
    scenario = TASKS[task].randomize(load_scenario(task), seed)
    return run_episode(scenario, expert_action_source(scenario, style, seed), duration=duration,
                       cameras=cameras, record_images=cameras, style=style, seed=seed)


def test_short_grinding_episode_grinds_with_moderate_force():
    log = _episode("grinding", 6.0)
    assert log.metrics["percent_fine"] > 1.0
    force = log.contact_force_summary()["r1.contact_normal_force"]
    assert 5.0 < force["mean_in_contact_N"] < 40.0
    assert log.events["wrench_saturated"] == 0


def test_short_eraser_episode_erases_without_tearing():
    log = _episode("eraser", 6.0, cameras=True)
    assert log.metrics["percent_erased"] > 20.0
    assert log.metrics["paper_damaged"] == 0.0
    # The image metric (the paper's method) agrees with the state within a few points.
    assert log.metrics["percent_erased_image"] == pytest.approx(
        log.metrics["percent_erased"], abs=8.0)
    # The front camera sees the marks fade: its first and last frames differ on the notepad.
    frames = log.obs["front.rgb"].astype(float)
    assert np.abs(frames[-1] - frames[0]).mean() > 0.5

"""A recording's frames rendered in a worker process (dipcom_drake.frame_renderer) are the
frames the cell's own cameras render, and the rest of the record does not change."""

import numpy as np
import pytest
from pydrake.common import RandomGenerator
from pydrake.systems.analysis import Simulator

from dipcom_drake.cell import build_cell, expert_action_source
from dipcom_drake.frame_renderer import FrameRenderer
from dipcom_drake.episode_log import StepRecorder
from dipcom_drake.rollout import frame_render_mode, run_episode
from dipcom_drake.scenario_load import load_scenario


def _scripted(task):
    scenario = load_scenario(task)
    scenario.driver.kind = "scripted"
    return scenario


def test_peg_worker_frames_are_the_inline_frames_and_the_record_is_unchanged():
    inline = run_episode(_scripted("peg"), duration=1.0, seed=0, render="inline")
    worker = run_episode(_scripted("peg"), duration=1.0, seed=0, render="worker")
    assert not worker.cell.info.camera_names  # the recording cell rendered nothing itself
    assert inline.obs.keys() == worker.obs.keys()
    for key, value in inline.obs.items():
        assert value.shape == worker.obs[key].shape, key
        assert np.array_equal(value, worker.obs[key]), key
    for name in ("r1_wrist", "r2_wrist", "front"):
        frames = worker.obs[f"{name}.rgb"]
        assert frames.shape == (30, 96, 96, 3) and frames.dtype == np.uint8
        assert frames.std() > 10  # a scene, not a blank image
        assert not np.array_equal(frames[0], frames[-1])  # the arms moved in view
    assert np.array_equal(inline.actions, worker.actions)
    assert np.array_equal(inline.times, worker.times)
    assert inline.events == worker.events
    for key, value in inline.signals.items():
        assert np.array_equal(value, worker.signals[key], equal_nan=True), key


def test_a_redraw_of_the_task_visuals_reaches_the_worker():
    """Grinding: the powder bed's tiles change colour with its state; the worker replays each
    UpdateVisuals with the state it was called with and renders what the cell's own camera
    renders for that state (and not the unchanged bed)."""
    scenario = _scripted("grinding")
    source = expert_action_source(scenario, 0, 0)
    recording = build_cell(scenario, cameras=False, action_source=source)
    reference = build_cell(scenario, cameras=True, frame_hold=False,
                           action_source=expert_action_source(scenario, 0, 0))
    renderer = FrameRenderer(recording)
    try:
        contexts = []
        for cell in (recording, reference):
            context = cell.diagram.CreateDefaultContext()
            cell.diagram.SetRandomContext(context, RandomGenerator(0))
            contexts.append(context)
        renderer.begin(contexts[0])  # frame 0: the bed as built
        bed = recording.systems["powder_bed"]
        state = np.array(bed.GetMyContextFromRoot(contexts[0]).get_discrete_state(0).get_value())
        # All fine powder: every tile changes colour.
        fine = state.copy()
        n = len(fine) // 2
        fine[:n], fine[n:] = 0.0, state[:n] + state[n:]
        for cell, context in zip((recording, reference), contexts):
            system = cell.systems["powder_bed"]
            system.GetMyMutableContextFromRoot(context).SetDiscreteState(0, fine)
            system.UpdateVisuals(context)
        renderer.frame(contexts[0])  # frame 1: after the redraw
        frames = renderer.frames()["r1_wrist"]
        port = reference.station.GetOutputPort("r1_wrist.rgb_image")
        expected = port.Eval(reference.station.GetMyContextFromRoot(contexts[1])).data[:, :, :3]
    finally:
        renderer.close()
    assert frames.shape == (2, 96, 96, 3)
    assert np.array_equal(frames[1], expected)
    assert (frames[0] != frames[1]).any(axis=-1).sum() > 50  # the bed's colour changed
    assert "UpdateVisuals" not in vars(recording.systems["powder_bed"])  # unwrapped


def test_a_failing_worker_is_reported_with_its_traceback():
    scenario = _scripted("peg")
    cell = build_cell(scenario, cameras=False, action_source=expert_action_source(scenario, 0, 0))
    renderer = FrameRenderer(cell)
    try:
        renderer.begin(cell.diagram.CreateDefaultContext())
        renderer._outbox.put(("no such request",))
        renderer._sent += 1
        with pytest.raises(RuntimeError, match="(?s)worker failed.*unknown request"):
            renderer.frames()
        with pytest.raises(RuntimeError, match="worker failed"):  # again, without waiting
            renderer.frame(cell.diagram.CreateDefaultContext())
    finally:
        renderer.close()


def test_a_recorder_with_a_renderer_needs_the_episode_start():
    scenario = _scripted("peg")
    cell = build_cell(scenario, cameras=False, action_source=expert_action_source(scenario, 0, 0))
    renderer = FrameRenderer(cell)
    try:
        simulator = Simulator(cell.diagram)
        simulator.Initialize()
        simulator.AdvanceTo(scenario.plant.time_step)
        recorder = StepRecorder(cell, record_images=True, renderer=renderer)
        with pytest.raises(RuntimeError, match="start"):
            recorder.record(simulator, 0.0)
    finally:
        renderer.close()


def test_frame_render_mode():
    scenario = load_scenario("peg")
    assert frame_render_mode(scenario, "inline", False) == "inline"
    assert frame_render_mode(scenario, "worker", False) == "worker"
    # A learned driver reads the images: they stay in the loop.
    assert frame_render_mode(scenario, "auto", True) == "inline"
    with pytest.raises(ValueError, match="driver"):
        frame_render_mode(scenario, "worker", True)
    # Frames off the action steps are not supported by the worker.
    scenario.cameras[0].fps = 15.0
    assert frame_render_mode(scenario, "auto", False) == "inline"
    with pytest.raises(ValueError, match="fps"):
        frame_render_mode(scenario, "worker", False)
    with pytest.raises(ValueError, match="render must be"):
        frame_render_mode(scenario, "thread", False)


def test_episodes_render_inline_where_they_fill_the_cores(monkeypatch):
    import dipcom_drake.engine as engine
    from dipcom_drake.engine import EngineOptions, frame_render_mode_for

    monkeypatch.setattr(engine, "usable_cores", lambda: 2)
    assert frame_render_mode_for(EngineOptions(workers=1)) == "auto"
    assert frame_render_mode_for(EngineOptions(workers=2)) == "inline"
    assert frame_render_mode_for(EngineOptions(engine="ray")) == "inline"
    monkeypatch.setattr(engine, "usable_cores", lambda: 8)
    assert frame_render_mode_for(EngineOptions(workers=4)) == "auto"


def test_a_scripted_run_that_records_no_images_builds_no_cameras():
    log = run_episode(_scripted("peg"), duration=0.1, seed=0, record_images=False)
    assert not log.cell.info.camera_names
    assert log.cell.info.perception_scene_graph is None
    assert not any(key.endswith(".rgb") for key in log.obs)

"""Run one episode of a task in the cell and log it at the action rate.

``run_episode`` builds the cell of a scenario (``build_cell``: its driver, faults and safety
layer), advances the simulator one action period at a time, and records what a dataset
needs (per-arm pose, wrench and gripper width, camera images, the action), the task's signals
(metrics, contact force) and the controllers' safety events, with the recorder of
:mod:`dipcom_drake.episode_log`. Simulate, collect, replay and evaluate all run episodes
through here. Where the driver reads no images, the recorded camera frames render in a second
process (:mod:`dipcom_drake.frame_renderer`, :func:`frame_render_mode`).
"""

from __future__ import annotations

import time

from pydrake.common import RandomGenerator
from pydrake.systems.analysis import Simulator

from dipcom_drake.cell import build_cell
from dipcom_drake.engine import usable_cores
from dipcom_drake.episode_log import EpisodeLog, StepRecorder, record_steps
from dipcom_drake.scenario import Scenario


def needs_frame_hold(learned: bool, records_video: bool) -> bool:
    """Whether an episode's cameras need their 30 Hz frame holds (``make_station(frame_hold=)``).

    A learned policy without a recorded video reads only the To frames before each query, so
    its cameras render on demand (``frame_hold=False``); the scripted demonstrators, recording
    and video keep the holds."""
    return not (learned and not records_video)


def frame_render_mode(scenario: Scenario, render: str, images_read_by_driver: bool) -> str:
    """Where a recorded episode's camera frames render: "inline" (the cell's cameras, in the
    simulation's thread) or "worker" (a :class:`dipcom_drake.frame_renderer.FrameRenderer`
    in a second process; same images). `render` is "inline", "worker" or "auto": the worker
    when the driver reads no images, every camera runs at the action rate and this process
    may use at least 2 cores."""
    if render not in ("auto", "inline", "worker"):
        raise ValueError(f"render must be 'auto', 'inline' or 'worker', not {render!r}")
    rate = scenario.controller.action_rate
    possible = (bool(scenario.cameras) and not images_read_by_driver
                and all(cam.fps == rate for cam in scenario.cameras))
    if render == "worker" and not possible:
        raise ValueError(
            "render='worker' needs cameras that no driver reads, each at the action rate "
            f"({rate} Hz; fps: {[cam.fps for cam in scenario.cameras]})")
    if render == "auto":
        render = "worker" if possible and usable_cores() >= 2 else "inline"
    return render


def build_recording_cell(scenario: Scenario, cameras: bool = True, record_images: bool = True,
                         render: str = "auto", action_source=None, **build_kwargs):
    """(cell, FrameRenderer or None) of an episode that records: ``build_cell(scenario,
    action_source=..., **build_kwargs)`` with the cameras somebody reads (the driver, or the
    recording of `record_images`). Where :func:`frame_render_mode` says "worker" for `render`,
    the cell has no cameras and the FrameRenderer renders the recorded frames."""
    learned = action_source is None and scenario.driver.kind == "policy"
    # Cameras nobody reads (a driver that reads no images, no images recorded) are left out.
    cameras = cameras and (learned or record_images)
    in_worker = (cameras and record_images
                 and frame_render_mode(scenario, render, learned) == "worker")
    # (A worker renders the frames: the cell itself needs no cameras.)
    cell = build_cell(scenario, cameras=cameras and not in_worker, action_source=action_source,
                      **build_kwargs)
    if not in_worker:
        return cell, None
    from dipcom_drake.frame_renderer import FrameRenderer

    return cell, FrameRenderer(cell)


def run_episode(scenario: Scenario, action_source=None, duration: float | None = None,
                cameras: bool = True, record_images: bool = True, meshcat=None,
                progress=None, style: int | None = None, seed: int | None = None,
                policy_name: str | None = None, frame_hold: bool = True,
                policy=None, render: str = "auto") -> EpisodeLog:
    """Simulates the run `scenario` describes for `duration` s (None: its episode duration);
    returns its log with the task metrics filled in (``log.scenario``: the resolved scenario).

    `action_source` drives the arms instead of the scenario's driver and `policy` is a loaded
    policy for a ``policy`` driver (see ``build_cell``); `style` labels the log (None: the
    driver's style); `seed` seeds the diagram's randomness
    (None: scenario.random_seed); `policy_name` labels the log (None: the driver's kind, or its
    checkpoint). ``frame_hold=False`` renders camera images only when read (see
    ``make_station``): for a learned policy without recorded images, which reads only the frames
    it queries on. `render` says where recorded frames render (:func:`frame_render_mode`;
    "auto": in a second process where the driver reads no images)."""
    seed = scenario.random_seed if seed is None else seed
    cell, renderer = build_recording_cell(scenario, cameras, record_images, render,
                                          action_source, meshcat=meshcat, frame_hold=frame_hold,
                                          policy=policy)
    try:
        driver = cell.scenario.driver
        if policy_name is None:
            policy_name = driver.checkpoint if driver.kind == "policy" else driver.kind
        style = driver.style if style is None else style
        simulator = Simulator(cell.diagram)
        context = simulator.get_mutable_context()
        cell.diagram.SetRandomContext(context, RandomGenerator(seed))
        simulator.Initialize()
        recorder = StepRecorder(cell, record_images=cameras and record_images,
                                renderer=renderer)

        period = 1.0 / scenario.controller.action_rate
        duration = scenario.task_config.episode_duration if duration is None else duration
        steps = int(round(duration / period))
        start = time.perf_counter()
        record_steps(simulator, cell, recorder, steps, progress)
        return recorder.log(simulator.get_context(), style=style, seed=seed,
                            wall_time=time.perf_counter() - start, policy_name=policy_name)
    finally:
        if renderer is not None:
            renderer.close()

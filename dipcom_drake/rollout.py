"""Run one episode of a task in the cell and log it at the action rate.

``run_episode`` builds the cell with an action source (the scripted demonstrator, a learned
policy, or hold), advances the simulator one action period at a time, and records what a dataset
needs (per-arm pose, wrench and gripper width, camera images, the action), the task's signals
(metrics, contact force) and the controllers' safety events. Simulate, collect, replay and
evaluate all run episodes through here.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from pydrake.common import RandomGenerator
from pydrake.systems.analysis import Simulator

from dipcom_drake.cell import Cell, build_cell
from dipcom_drake.scenario import Scenario, scenario_to_yaml
from dipcom_drake.systems.expert_system import ScriptedExpertSystem
from dipcom_drake.systems.impedance_controller import EVENT_NAMES
from dipcom_drake.tasks import TASKS


# Task output ports larger than this are not logged per step.
MAX_SIGNAL_SIZE = 32


@dataclass
class EpisodeLog:
    scenario: Scenario
    times: np.ndarray
    # "<arm>.pose" (T, 9), "<arm>.wrench" (T, 6), "<arm>.gripper_width" (T, 1),
    # "<camera>.rgb" (T, H, W, 3) uint8.
    obs: dict
    actions: np.ndarray  # (T, 16 * active arms)
    # Task signals by port name, each (T, n): metrics, contact forces, phases.
    signals: dict
    events: dict  # controller event counts at the end, summed over arms
    wall_time: float = 0.0
    metrics: dict = field(default_factory=dict)
    style: int = 0
    seed: int = 0
    policy: str = "scripted"

    @property
    def duration(self) -> float:
        return float(self.times[-1]) if len(self.times) else 0.0

    def contact_force_summary(self, threshold: float = 0.5) -> dict:
        """Mean and max normal contact force while in contact, per arm that has the signal."""
        out = {}
        for key, values in self.signals.items():
            if not key.endswith("contact_normal_force"):
                continue
            f = values[:, 0]
            contact = f > threshold
            out[key] = {
                "mean_in_contact_N": float(f[contact].mean()) if contact.any() else 0.0,
                "max_N": float(f.max()) if len(f) else 0.0,
                "fraction_in_contact": float(contact.mean()) if len(f) else 0.0,
            }
        return out


def expert_action_source(scenario: Scenario, style: int, seed: int):
    """An action source (see dipcom_drake.cell) running the task's scripted demonstrator."""
    task = TASKS[scenario.task]
    if task.make_expert is None:
        raise ValueError(f"task {scenario.task!r} has no scripted demonstrator")

    def source(builder, cell: Cell):
        expert = task.make_expert(scenario, style, seed)
        system = builder.AddNamedSystem(
            "scripted_expert",
            ScriptedExpertSystem(expert, scenario.active_arms,
                                 1.0 / scenario.controller.action_rate,
                                 task.task_observation_size))
        for name, port in system.inputs.items():
            builder.Connect(cell.station.GetOutputPort(name), port)
        if system.task_observation_input is not None:
            builder.Connect(cell.task_ports["task_observation"], system.task_observation_input)
        cell.systems["driver"] = system
        cell.task_ports["expert_phase"] = system.phase_output
        return system.action_output

    return source


def run_episode(scenario: Scenario, action_source=None, duration: float | None = None,
                cameras: bool = True, record_images: bool = True, meshcat=None,
                progress=None, style: int = 0, seed: int | None = None,
                policy_name: str = "scripted") -> EpisodeLog:
    """Simulates one episode; returns its log with the task metrics filled in."""
    task = TASKS[scenario.task]
    seed = scenario.random_seed if seed is None else seed
    cell = build_cell(scenario, meshcat=meshcat, cameras=cameras, action_source=action_source)
    diagram = cell.diagram
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    diagram.SetRandomContext(context, RandomGenerator(seed))
    simulator.Initialize()
    station_context = cell.station.GetMyContextFromRoot(context)
    interpolator = cell.systems["action_interpolator"]
    interp_context = interpolator.GetMyContextFromRoot(context)

    arms = scenario.active_arms
    obs_ports = {}
    for arm in arms:
        obs_ports[f"{arm}.pose"] = cell.station.GetOutputPort(f"{arm}.pose_measured")
        obs_ports[f"{arm}.wrench"] = cell.station.GetOutputPort(f"{arm}.wrench_measured")
        obs_ports[f"{arm}.gripper_width"] = cell.station.GetOutputPort(
            f"{arm}.gripper_width_measured")
    image_ports = {}
    if cameras and record_images:
        for cam in scenario.camera_names:
            image_ports[f"{cam}.rgb"] = cell.station.GetOutputPort(f"{cam}.rgb_image")
    # Per-step task signals (large per-cell vectors are read from the final state instead).
    signal_ports = {name: port for name, port in cell.task_ports.items()
                    if name != "task_observation" and port.size() <= MAX_SIGNAL_SIZE}

    period = 1.0 / scenario.controller.action_rate
    duration = scenario.task_config.episode_duration if duration is None else duration
    steps = int(round(duration / period))
    times = np.zeros(steps)
    obs = {k: [] for k in list(obs_ports) + list(image_ports)}
    actions = []
    signals = {k: [] for k in signal_ports}
    start = time.perf_counter()
    for k in range(steps):
        # The first sample is taken one plant step in: at t = 0 the plant's sampled reaction
        # forces (hence the F/T reading) are not computed yet.
        t = max(k * period, scenario.plant.time_step)
        if t > context.get_time():
            simulator.AdvanceTo(t)
        if task.between_steps is not None:
            task.between_steps(cell, context)
        times[k] = k * period
        for key, port in obs_ports.items():
            obs[key].append(np.array(port.Eval(station_context)))
        for key, port in image_ports.items():
            image = port.Eval(station_context)
            obs[key].append(np.array(image.data[:, :, :3], dtype=np.uint8))
        # The action the driver commands now (what a dataset stores for this step).
        actions.append(np.array(interpolator.action_input.Eval(interp_context)))
        for key, port in signal_ports.items():
            system_context = port.get_system().GetMyContextFromRoot(context)
            signals[key].append(np.atleast_1d(np.array(port.Eval(system_context), dtype=float)))
        if progress is not None:
            progress(k, steps)
    wall = time.perf_counter() - start
    events = {name: 0 for name in EVENT_NAMES}
    for arm in arms:
        controller = cell.systems[f"{arm}.controller"]
        counts = controller.events_output.Eval(controller.GetMyContextFromRoot(context))
        for name, c in zip(EVENT_NAMES, counts):
            events[name] += int(c)
    log = EpisodeLog(
        scenario=scenario, times=times,
        obs={k: np.stack(v) if v else np.zeros((0,)) for k, v in obs.items()},
        actions=np.stack(actions) if actions else np.zeros((0, 16 * len(arms))),
        signals={k: np.stack(v) for k, v in signals.items()} if steps else {},
        events=events, wall_time=wall, style=style, seed=seed, policy=policy_name)
    # Kept for metrics and callers that read the final state (tests, visuals).
    log.cell = cell
    log.context = context
    log.metrics = task.metrics(log)
    return log


def summary(log: EpisodeLog) -> dict:
    """The JSON summary printed by simulate (keys documented in the README)."""
    return {
        "task": log.scenario.task,
        "policy": log.policy,
        "style": log.style,
        "seed": log.seed,
        "sim_time_s": log.duration + 1.0 / log.scenario.controller.action_rate,
        "wall_time_s": log.wall_time,
        "real_time_factor": (log.duration / log.wall_time) if log.wall_time > 0 else None,
        "metrics": log.metrics,
        "force": log.contact_force_summary(),
        "controller_events": log.events,
    }


def resolved_scenario_yaml(log: EpisodeLog) -> str:
    return scenario_to_yaml(log.scenario)

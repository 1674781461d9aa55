"""What a task adds to the cell: its systems, its metrics and its scripted demonstrator."""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Callable

import numpy as np


def randomize_start(scenario, seed: int, position_range: float = 0.015):
    """A copy of `scenario` whose active arms start up to `position_range` metres (per axis,
    uniform, from `seed`) away from the nominal start, as a person never starts twice alike."""
    out = copy.deepcopy(scenario)
    rng = np.random.default_rng([int(seed), 7919])
    for arm in out.arms:
        if arm.active:
            offset = rng.uniform(-position_range, position_range, size=3)
            arm.initial_tcp_position = [float(v) for v in
                                        np.asarray(arm.initial_tcp_position) + offset]
    out.random_seed = int(seed)
    return out


def object_body(cell, name: str):
    """The (single) body of the scenario object `name` in the cell's plant."""
    plant = cell.info.plant
    return plant.get_body(plant.GetBodyIndices(cell.info.object_instances[name])[0])


def connect_contact_inputs(builder, station, system) -> None:
    """Feeds a task-state system (PowderBed, PencilMarks) the station's contact ground truth."""
    builder.Connect(station.GetOutputPort("contact_results"), system.contact_results_input)
    builder.Connect(station.GetOutputPort("body_poses"), system.body_poses_input)
    builder.Connect(station.GetOutputPort("body_spatial_velocities"),
                    system.body_spatial_velocities_input)


def visual_updater(system_name: str, period: float = 0.2) -> Callable:
    """A Task.between_steps that redraws `cell.systems[system_name]`'s visuals every `period`
    seconds (the system's UpdateVisuals writes the SceneGraph context, which no system event
    may do). The time of the last redraw is kept with the cell: simulation-loop state."""
    clock = f"_{system_name}_visual_time"

    def between_steps(cell, context) -> None:
        t = context.get_time()
        if t - cell.systems.get(clock, -np.inf) >= period - 1e-9:
            cell.systems[system_name].UpdateVisuals(context)
            cell.systems[clock] = t

    return between_steps


@dataclass(frozen=True)
class Task:
    # Task name, as in the scenario and the registry.
    name: str
    # (builder, cell) -> {port name: OutputPort}: task-state systems, metrics, visuals. Must
    # include "task_observation" when task_observation_size > 0.
    add_systems: Callable
    # (EpisodeLog) -> {metric: value}: the task's metrics of a finished episode.
    metrics: Callable
    # (scenario, style, seed) -> ScriptedExpert, or None when the task has no demonstrator.
    make_expert: Callable | None = None
    # Size of the task observation the demonstrator reads (what a person sees of the task).
    task_observation_size: int = 0
    # The metric that summarizes an episode (for progress lines and tables).
    primary_metric: str = ""
    # Number of demonstrator styles (the paper's three demonstrators).
    num_styles: int = 3
    # (scenario, seed) -> scenario with a randomized start.
    randomize: Callable = randomize_start
    # Called between simulation steps with (cell, root context): visual updates of task state
    # that must write the SceneGraph context (a system cannot write another's context).
    between_steps: Callable | None = None
    # Per-rollout tool-path numbers evaluate reports (dipcom_drake.paths): "circles" (circle
    # radius while pressed and lifts), "lifts", or None (only the spread across rollouts).
    path_stats: str | None = None

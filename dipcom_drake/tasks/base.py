"""What a task adds to the cell: its systems, its metrics and its scripted demonstrator, and
the facts the other parts read about it: its success rule, the safety layer's workspace boxes,
its parameters, its demonstration count and the paper's results."""

from __future__ import annotations

import copy
from collections.abc import Mapping
from dataclasses import dataclass, field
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


def metric_equals_one(name: str) -> Callable[[Mapping], bool]:
    """A Task.success rule: the episode succeeded when its metric `name` is 1."""
    def rule(metrics: Mapping) -> bool:
        if name not in metrics:
            raise KeyError(f"the task's metrics have no {name!r} (metrics: {sorted(metrics)}); "
                           f"give the task a success rule (Task.success)")
        return bool(metrics[name] == 1)
    return rule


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
    # (scenario, seed) -> scenario with the arm starts and the scene drawn from the seed
    # (dipcom_drake.tasks.variation.make_randomize over the task's variation_class).
    randomize: Callable = randomize_start
    # Dataclass of the task's scene-variation ranges (keys of task_config.variation, floats,
    # half widths of uniform draws; the defaults are the task's ranges), or None.
    variation_class: type | None = None
    # Called between simulation steps with (cell, root context): visual updates of task state
    # that must write the SceneGraph context (a system cannot write another's context).
    between_steps: Callable | None = None
    # Per-rollout tool-path numbers evaluate reports (dipcom_drake.toolpaths): "circles" (circle
    # radius while pressed and lifts), "lifts", or None (only the spread across rollouts).
    path_stats: str | None = None
    # (metrics) -> bool: the verdict on an episode (the dataset's `success`, evaluation rates).
    success: Callable[[Mapping], bool] = metric_equals_one("success")
    # Safety-layer boxes of the active arms' target tcp positions: {arm: (anchor, lower,
    # upper)}, the corners [m] as offsets from the anchor, which is a scenario object's
    # position or "start" (the arm's start tcp). An arm without a box is unbounded in position.
    workspace: Mapping[str, tuple] = field(default_factory=dict)
    # Dataclass of the keys `task_config.params` may hold (all floats), or None: takes none.
    params_class: type | None = None
    # Demonstrations `collect` records by default (the paper's Table "Task conditions").
    demonstrations: int = 60
    # Title of the task in evaluation reports (the paper's letter and name).
    title: str = ""
    # The paper's results, percent, per policy family, e.g. {"dipcom": {"success": 100.0}}.
    paper_results: Mapping[str, Mapping[str, float]] = field(default_factory=dict)
    # How the paper measured them (one sentence for the report).
    paper_note: str = ""
    # Columns of the evaluation's table beside the paper's: "fine_powder" (percent_fine mean,
    # SD), "erased" (percent_erased mean (SD), success rate) or "success" (success rate; the
    # tasks with this table share one table in the combined report, as the paper's insertion
    # tasks do).
    paper_table: str = "success"

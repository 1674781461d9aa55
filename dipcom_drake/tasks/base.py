"""What a task adds to the cell: its systems, its metrics and its scripted demonstrator."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable


@dataclass(frozen=True)
class Task:
    # Task name, as in the scenario and the registry.
    name: str
    # (builder, cell) -> {port name: OutputPort}: task-state systems, metrics, visuals.
    add_systems: Callable
    # (cell, root context) -> {metric: value}: the task's metrics at the end of an episode.
    metrics: Callable
    # (scenario, style, seed) -> ScriptedExpert, or None when the task has no demonstrator.
    make_expert: Callable | None = None
    # Number of demonstrator styles (the paper's three demonstrators).
    num_styles: int = 3

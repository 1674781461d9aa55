"""Task placeholder (filled in by the compliance issue)."""

from dipcom_drake.tasks.base import Task

TASK_ROUND = Task(name="peg", add_systems=lambda builder, cell: {}, metrics=lambda cell, context: {})
TASK_CUBOID = Task(name="peg_cuboid", add_systems=lambda builder, cell: {},
                   metrics=lambda cell, context: {})

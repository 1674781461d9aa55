"""Task placeholder (filled in by the compliance issue)."""

from dipcom_drake.tasks.base import Task

TASK = Task(name="eraser", add_systems=lambda builder, cell: {}, metrics=lambda log: {})

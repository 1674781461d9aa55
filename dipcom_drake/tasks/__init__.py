"""The four tasks of the paper: an explicit registry {name: Task}."""

from dipcom_drake.tasks.base import Task

TASKS: dict[str, Task] = {}


def _register() -> None:
    from dipcom_drake.tasks import grinding, eraser, insertion

    for task in (grinding.TASK, eraser.TASK, insertion.TASK_ROUND, insertion.TASK_CUBOID):
        TASKS[task.name] = task


_register()

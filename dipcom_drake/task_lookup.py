"""The registered tasks, looked up on first use: ``registered_task(name)``.

Importing :mod:`dipcom_drake.tasks` builds the registry and loads pydrake. The command lines,
and the modules they import at start (the loader, recording, results), must not: ``--help``
and a refused flag answer without pydrake. They look a task up here; the registry is imported
by the first call. Code that has pydrake loaded anyway (the cell, a rollout) imports
``dipcom_drake.tasks.TASKS`` itself.
"""

from __future__ import annotations


def registered_task(name: str):
    """The registered ``Task`` `name` (``dipcom_drake.tasks.TASKS[name]``; KeyError if none)."""
    from dipcom_drake.tasks import TASKS

    return TASKS[name]

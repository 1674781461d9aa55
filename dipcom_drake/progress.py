"""Progress of the long-running commands: progress-bar settings and the real-time factor."""

from __future__ import annotations

# How often a bar redraws when its stream is a file or a pipe [s]: every redraw is a line there
# (a 10 s peg episode would write 300), so logs get a handful instead.
LOG_REDRAW_S = 15.0


def redraw_interval(stream) -> float:
    """tqdm's ``mininterval``: 0.1 s in a terminal, LOG_REDRAW_S when `stream` is not one."""
    isatty = getattr(stream, "isatty", None)
    return 0.1 if isatty is not None and isatty() else LOG_REDRAW_S


def real_time_factor(sim_s: float, wall_s: float) -> float | None:
    """Simulated seconds per wall-clock second (> 1: faster than real time); None when no
    wall time was measured (``wall_s <= 0``). Every report of a run's speed uses this one."""
    return sim_s / wall_s if wall_s > 0 else None

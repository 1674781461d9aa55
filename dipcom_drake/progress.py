"""Progress-bar settings shared by the long-running commands."""

from __future__ import annotations

# How often a bar redraws when its stream is a file or a pipe [s]: every redraw is a line there
# (a 10 s peg episode would write 300), so logs get a handful instead.
LOG_REDRAW_S = 15.0


def redraw_interval(stream) -> float:
    """tqdm's ``mininterval``: 0.1 s in a terminal, LOG_REDRAW_S when `stream` is not one."""
    isatty = getattr(stream, "isatty", None)
    return 0.1 if isatty is not None and isatty() else LOG_REDRAW_S

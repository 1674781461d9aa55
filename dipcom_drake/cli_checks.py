"""Checks of command-line flags, files and paths, shared by every entry point.

The rule (docs/errors.md lists the cases): every flag, file and path a command takes is checked
before any work starts. A bad one ends the command with exit code 2 and one line on stderr,

    error: --steps 0: must be a whole number >= 1

naming the flag or file and the value, without a traceback. Output paths are checked for
writability first (a file is created and removed in the nearest existing folder), so results
are never lost to a path that fails at the end. A command's ``main`` is wrapped in
:func:`refusals`, which turns a :class:`UsageError` (and the errors the command names, such as
DatasetError or CheckpointError) into that line and exit code 2.

Numpy and the standard library only: ``--help`` and the checks need neither torch nor pydrake.
"""

from __future__ import annotations

import functools
import math
import os
import sys
import tempfile
from pathlib import Path
from typing import NoReturn

MAX_SEED = 2**32 - 1  # Drake's RandomGenerator and numpy take 32-bit seeds
MAX_DURATION_S = 24 * 3600.0  # a longer simulated episode is a typo, not an experiment


class UsageError(ValueError):
    """A flag, file or path that a command refuses before any work (exit code 2)."""


def refuse(flag: str, value, why: str) -> NoReturn:
    """Raises the UsageError ``<flag> <value>: <why>``."""
    raise UsageError(f"{flag} {value}: {why}")


def one_line(error: BaseException | str) -> str:
    """The message of `error` on one line (newlines and runs of spaces collapsed)."""
    return " ".join(str(error).split())


def refusals(*errors: type[BaseException]):
    """Decorates a command's ``main(argv) -> int``: a UsageError or one of `errors` prints
    ``error: <message>`` on one line to stderr and returns 2."""
    caught = (UsageError, *errors)

    def wrap(main):
        @functools.wraps(main)
        def checked(*args, **kwargs):
            try:
                return main(*args, **kwargs)
            except caught as e:
                print(f"error: {one_line(e)}", file=sys.stderr)
                return 2

        return checked

    return wrap


# Numbers -----------------------------------------------------------------------------------------

def integer(flag: str, value, low: int | None = None, high: int | None = None):
    """`value` (None passes) as an int in [low, high]."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int):
        refuse(flag, value, "must be a whole number")
    if low is not None and value < low or high is not None and value > high:
        bounds = (f">= {low}" if high is None else f"<= {high}" if low is None
                  else f"in {low}..{high}")
        refuse(flag, value, f"must be a whole number {bounds}")
    return value


def number(flag: str, value, low: float | None = None, high: float | None = None,
           low_open: bool = False, unit: str = ""):
    """`value` (None passes) as a finite float in [low, high] ((low, high] with `low_open`)."""
    if value is None:
        return None
    unit = f" {unit}" if unit else ""
    if not math.isfinite(value):
        refuse(flag, value, "must be a finite number")
    if low is not None and (value <= low if low_open else value < low):
        refuse(flag, f"{value:g}", f"must be {'>' if low_open else '>='} {low:g}{unit}")
    if high is not None and value > high:
        refuse(flag, f"{value:g}", f"must be <= {high:g}{unit}")
    return float(value)


def seed(flag: str, value):
    """A random seed (None passes): a whole number in 0..2**32 - 1."""
    return integer(flag, value, 0, MAX_SEED)


def duration(flag: str, value, minimum: float = 0.0):
    """Simulated seconds (None passes): finite, > `minimum` (at least that when it is > 0),
    and at most a day."""
    if value is None:
        return None
    if minimum > 0 and math.isfinite(value) and 0 < value < minimum:
        refuse(flag, f"{value:g}", f"shorter than the shortest episode that runs "
                                   f"({minimum:g} s: two action steps)")
    return number(flag, value, 0.0, MAX_DURATION_S, low_open=True, unit="s")


def torch_device(flag: str, value):
    """A torch device string (None passes): cpu, cuda or cuda:N with that GPU present, or mps."""
    if value is None or value == "cpu":
        return value
    text = str(value)
    kind, _, index = text.partition(":")
    if kind not in ("cuda", "mps") or (index and not index.isdigit()) or (kind == "mps" and index):
        refuse(flag, value, "must be cpu, cuda, cuda:N or mps")
    import torch

    if kind == "mps":
        if not torch.backends.mps.is_available():
            refuse(flag, value, "no MPS device on this machine")
        return text
    if not torch.cuda.is_available():
        refuse(flag, value, "no CUDA device is available on this machine")
    if index and int(index) >= torch.cuda.device_count():
        refuse(flag, value, f"only {torch.cuda.device_count()} CUDA device(s)")
    return text


def fault_delay(flag: str, spec: str | None, episode_s: float, where: str = "") -> None:
    """Refuses a fault spec (dipcom_drake.faults) whose inference delay is not shorter than
    the `episode_s` s episode (the policy would never act). A spec that does not parse is left
    for the command to name with the parser's message."""
    if not spec:
        return
    from dipcom_drake.faults import parse_faults

    try:
        delay = parse_faults(spec).delay
    except ValueError:
        return
    if delay >= episode_s:
        refuse(flag, spec, f"an inference delay of {delay:g} s is not shorter than the "
                           f"{episode_s:g} s episode{where}: the policy would never act")


# Paths -------------------------------------------------------------------------------------------

def input_file(flag: str, path):
    """An existing file (None passes)."""
    if path is None:
        return None
    p = Path(path)
    if not p.exists():
        refuse(flag, path, "no such file")
    if not p.is_file():
        refuse(flag, path, "not a file")
    if not os.access(p, os.R_OK):
        refuse(flag, path, "cannot read it")
    return path


def input_dir(flag: str, path):
    """An existing folder (None passes)."""
    if path is None:
        return None
    p = Path(path)
    if not p.is_dir():
        refuse(flag, path, "no such folder" if not p.exists() else "not a folder")
    return path


def _probe_writable(flag: str, path, folder: Path) -> None:
    """Creates and removes a file in `folder` (nothing is left behind)."""
    try:
        with tempfile.TemporaryFile(dir=folder, prefix=".dipcom_write_check_"):
            pass
    except OSError as e:
        refuse(flag, path, f"cannot write under {folder} ({e.strerror or e})")


def _nearest_existing(p: Path) -> Path:
    p = Path(os.path.abspath(p))
    return next(c for c in (p, *p.parents) if c.exists())


def output_file(flag: str, path):
    """A file a command will write (None passes): not a folder, and its folder (or the nearest
    existing one above it, where the command creates the rest) writable."""
    if path is None:
        return None
    p = Path(path)
    if p.is_dir():
        refuse(flag, path, "is a folder, not a file")
    if p.exists() and not os.access(p, os.W_OK):
        refuse(flag, path, "exists and cannot be written")
    existing = _nearest_existing(p.parent)
    if not existing.is_dir():
        refuse(flag, path, f"{existing} is not a folder")
    _probe_writable(flag, path, existing)
    return path


def output_dir(flag: str, path):
    """A folder a command will write into (None passes): a folder or absent, and writable
    (itself, or the nearest existing folder above it)."""
    if path is None:
        return None
    p = Path(path)
    if p.exists() and not p.is_dir():
        refuse(flag, path, "exists and is not a folder")
    existing = _nearest_existing(p)
    if not existing.is_dir():
        refuse(flag, path, f"{existing} is not a folder")
    _probe_writable(flag, path, existing)
    return path

"""One field check for the ``__post_init__`` of config dataclasses (numpy-free, no pydrake).

    check_fields(self, lambda v: math.isfinite(v) and v >= 0, "finite and >= 0")
    # ValueError("GrindingVariation.mortar_xy must be finite and >= 0, got inf"): the first
    # field that fails

Used by the task parameters (powder bed, pencil marks), the scene-variation ranges and the
safety layer's config.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, Iterable


def check_fields(instance, rule: Callable[[object], bool], requirement: str,
                 names: Iterable[str] | None = None, show_value: bool = True) -> None:
    """Raises ValueError("<Class>.<field> must be <requirement>[, got <value>]") for the first
    field of `names` (None: every field of the dataclass `instance`, in order) whose value fails
    `rule`; `show_value` adds the value to the message."""
    if names is None:
        names = [f.name for f in dataclasses.fields(instance)]
    for name in names:
        value = getattr(instance, name)
        if not rule(value):
            got = f", got {value!r}" if show_value else ""
            raise ValueError(f"{type(instance).__name__}.{name} must be {requirement}{got}")


def not_negative(value) -> bool:
    """Whether ``float(value)`` is not below 0 (NaN is not refused)."""
    return not float(value) < 0.0

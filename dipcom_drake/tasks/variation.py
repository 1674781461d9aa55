"""Scene variation drawn from an episode's seed: where a person would place things differently.

Each task declares a dataclass of variation ranges (``Task.variation_class``; all floats, half
widths of uniform draws) whose defaults are the task's ranges; ``task_config.variation`` in the
scenario overrides them by key and ``task_config.variation_scale`` scales every range (the wider
test split uses 1.5, see :mod:`dipcom_drake.splits`). ``Task.randomize(scenario, seed)`` is
:func:`make_randomize` over the task's own scene draw.

Draws come from two generators seeded by the episode seed: the arm starts from
``[seed, 7919]`` (the stream the first randomized starts used, so ``arm_start: 0.015`` with every
other range zero gives those starts bit for bit) and the scene from ``[seed, 7920]``. Every
range is drawn as ``range * u`` with ``u`` uniform in [-1, 1], always the same number of draws
whatever the ranges, so changing one range leaves the other draws of a seed as they were; a
zero range leaves its part of the scenario untouched.
"""

from __future__ import annotations

import copy
import dataclasses
from typing import Callable

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

from dipcom_drake.config_checks import check_fields
from dipcom_drake.kinematics import rpy_deg_transform

ARM_STREAM, SCENE_STREAM = 7919, 7920


def variation_ranges(cls, scenario, seed: int | None = None):
    """The task's variation dataclass `cls` with the scenario's overrides, every field times
    ``task_config.variation_scale`` and the scale of the seed's split (the wider test split)."""
    from dipcom_drake.splits import variation_scale_of_seed

    names = {f.name for f in dataclasses.fields(cls)}
    overrides = dict(scenario.task_config.variation)
    unknown = sorted(set(overrides) - names)
    if unknown:
        raise ValueError(f"{cls.__name__}: unknown variation keys {unknown}; valid keys: "
                         f"{', '.join(sorted(names))}")
    base = cls(**{k: float(v) for k, v in overrides.items()})
    scale = float(scenario.task_config.variation_scale)
    if seed is not None:
        scale *= variation_scale_of_seed(seed)
    return dataclasses.replace(base, **{f.name: scale * getattr(base, f.name)
                                        for f in dataclasses.fields(base)})


def check_ranges(instance) -> None:
    """Every range finite and >= 0 (for a variation dataclass's __post_init__)."""
    check_fields(instance, lambda value: np.isfinite(float(value)) and float(value) >= 0,
                 "finite and >= 0")


def unit_draws(rng: np.random.Generator, n: int) -> np.ndarray:
    """n draws uniform in [-1, 1] (each range is range * u)."""
    return rng.uniform(-1.0, 1.0, size=n)


def vary_arm_starts(scenario, rng: np.random.Generator, position_range: float) -> None:
    """Moves every active arm's start tcp by up to `position_range` metres per axis."""
    for arm in scenario.arms:
        if arm.active:
            offset = rng.uniform(-position_range, position_range, size=3)
            arm.initial_tcp_position = [float(v) for v in
                                        np.asarray(arm.initial_tcp_position) + offset]


def yawed_rpy_deg(rpy_deg, yaw_deg: float) -> list[float]:
    """Roll-pitch-yaw [deg] of the rotation `rpy_deg` turned by `yaw_deg` about the world z."""
    R = RotationMatrix.MakeZRotation(np.radians(yaw_deg)) @ RollPitchYaw(
        np.radians(rpy_deg)).ToRotationMatrix()
    return [float(v) for v in np.degrees(RollPitchYaw(R).vector())]


def shift_in_plane(obj, dx: float, dy: float, yaw_deg: float = 0.0) -> None:
    """Moves a fixed object by (dx, dy) in the world x-y plane and turns it by `yaw_deg` about
    the world z."""
    obj.position = [float(obj.position[0] + dx), float(obj.position[1] + dy),
                    float(obj.position[2])]
    if yaw_deg != 0.0:
        obj.rpy_deg = yawed_rpy_deg(obj.rpy_deg, yaw_deg)


def move_in_grasp(obj, offset_O) -> None:
    """Moves a held object's place in the hand by `offset_O`, expressed in the object's frame
    (the object slides along itself in the grip)."""
    X_TO = rpy_deg_transform(obj.grasp_rpy_deg, obj.grasp_position)
    X_TO = X_TO @ RigidTransform(np.asarray(offset_O, float))
    obj.grasp_position = [float(v) for v in X_TO.translation()]


def move_grasp_along_tool(obj, dz: float) -> None:
    """Moves a held object's place in the hand by `dz` along the tcp's z axis."""
    obj.grasp_position = [float(obj.grasp_position[0]), float(obj.grasp_position[1]),
                          float(obj.grasp_position[2] + dz)]


def make_randomize(variation_class, vary_scene: Callable) -> Callable:
    """A Task.randomize: (scenario, seed) -> a copy with the arm starts and the scene drawn from
    the seed. ``vary_scene(scenario, ranges, rng)`` changes the copy in place, drawing a fixed
    number of values from `rng` whatever the ranges."""

    def randomize(scenario, seed: int):
        ranges = variation_ranges(variation_class, scenario, seed)
        out = copy.deepcopy(scenario)
        vary_arm_starts(out, np.random.default_rng([int(seed), ARM_STREAM]), ranges.arm_start)
        vary_scene(out, ranges, np.random.default_rng([int(seed), SCENE_STREAM]))
        out.random_seed = int(seed)
        return out

    randomize.variation_class = variation_class
    return randomize

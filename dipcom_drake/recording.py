"""From episode logs to dataset episodes: success verdicts, dataset specs, episode records.

Library code shared by collect, teleop, replay and evaluate (no entry point imports another).
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Mapping

import numpy as np

from dipcom_drake.data import DatasetSpec, EpisodeAttrs
from dipcom_drake.scenario import Scenario, ScenarioError, scenario_to_yaml
from dipcom_drake.scenario_load import load_scenario, validate_scenario
from dipcom_drake.task_lookup import registered_task

# Style id stored for a human (teleoperated) demonstration.
HUMAN_STYLE = -1


def episode_success(task: str, metrics: Mapping) -> bool:
    """The task's success verdict for an episode with these metrics (its ``Task.success``)."""
    return registered_task(task).success(metrics)


# Scenario and dataset spec ---------------------------------------------------------------------

def with_image_size(scenario: Scenario, image_size: tuple[int, int] | None) -> Scenario:
    """A copy of `scenario` whose cameras render (height, width) images (unchanged for None)."""
    out = copy.deepcopy(scenario)
    if image_size is not None:
        height, width = (int(v) for v in image_size)
        for camera in out.cameras:
            camera.width, camera.height = width, height
        validate_scenario(out, where=f"--image-size {height} {width}")
    return out


def episode_scenario(task: str, seed: int, image_size: tuple[int, int] | None = None,
                     base: Scenario | None = None) -> Scenario:
    """The resolved scenario of the collection episode with this seed (`base`: the scenario to
    randomize instead of the task's file)."""
    base = load_scenario(task) if base is None else base
    scenario = registered_task(task).randomize(with_image_size(base, image_size), seed)
    scenario.random_seed = int(seed)
    return plain_scenario(scenario)


def plain_scenario(scenario: Scenario) -> Scenario:
    """A copy with numpy scalars turned into Python numbers (so it dumps to YAML); a
    randomized start may hold np.float64 entries."""
    def plain(value):
        if dataclasses.is_dataclass(value):
            return dataclasses.replace(value, **{f.name: plain(getattr(value, f.name))
                                                 for f in dataclasses.fields(value)})
        if isinstance(value, list):
            return [plain(v) for v in value]
        if isinstance(value, dict):
            return {k: plain(v) for k, v in value.items()}
        if isinstance(value, np.generic):
            return value.item()
        return value

    return plain(scenario)


def dataset_spec(scenario: Scenario, images: bool = True) -> DatasetSpec:
    """The dataset spec of episodes of `scenario`: its active arms and (with images) cameras."""
    shapes = {(c.height, c.width) for c in scenario.cameras}
    if images and len(shapes) > 1:
        raise ScenarioError(f"cameras of {scenario.task} render different image sizes {shapes}; "
                            f"a dataset needs one size (pass --image-size H W)")
    image_shape = shapes.pop() if len(shapes) == 1 else (96, 96)
    return DatasetSpec(task=scenario.task, arms=tuple(scenario.active_arms),
                       cameras=tuple(scenario.camera_names) if images else (),
                       image_shape=image_shape,
                       action_rate_hz=scenario.controller.action_rate)


def episode_from_log(log, spec: DatasetSpec) -> dict:
    """The dataset episode ({"obs", "actions", "timestamps"}) of an EpisodeLog, for `spec`.

    Per arm of the spec: pose, wrench, gripper width and, where the task measures it, the
    normal contact force (the task port "<arm>.contact_normal_force"); the cameras' images.
    """
    obs = {}
    for camera in spec.cameras:
        obs[spec.image_key(camera)] = log.obs[f"{camera}.rgb"]
    for arm in spec.arms:
        for name in ("pose", "gripper_width", "wrench"):
            obs[spec.arm_key(arm, name)] = log.obs[f"{arm}.{name}"]
        force = log.signals.get(f"{arm}.contact_normal_force")
        if force is not None:
            obs[spec.arm_key(arm, "contact_normal_force")] = np.asarray(force)[:, 0]
    return {"obs": obs, "actions": log.actions, "timestamps": log.times}


def episode_attrs(log, style: int, seed: int, extra_flags=()) -> EpisodeAttrs:
    """Style, seed, success (Task.success), flags (controller events too), metrics, scenario."""
    flags = list(extra_flags)
    flags += [f"controller_{name}" for name, count in sorted(log.events.items()) if count > 0
              and name in ("rejected_target", "rejected_stiffness")]
    return EpisodeAttrs(style=int(style), seed=int(seed),
                        success=episode_success(log.scenario.task, log.metrics),
                        flags=tuple(flags), metrics=log.metrics,
                        scenario_yaml=scenario_to_yaml(log.scenario))

"""Learned policies for a scenario's ``policy`` driver: finding and loading a checkpoint.

``load_policy_for(scenario, "dipcom")`` loads a checkpoint directory or a shipped name and checks
it against the scenario (task, arms, cameras, image size); ``dipcom_drake.cell.build_cell``
wires the loaded policy into the cell (PolicySystem -> TemporalEnsemble, with the faults of
the scenario).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

from dipcom_drake.scenario import (
    MODELS_DIR, POLICY_SAMPLING_FIELDS, REPO_ROOT, Scenario, project_path,
)

SHIPPED_POLICIES_DIR = MODELS_DIR / "policies"


def resolve_policy_path(policy: str, task: str) -> Path:
    """A checkpoint directory (as given, or relative to the project), or a shipped name:
    "dipcom"/"compact" -> models/policies/<task>_<name>."""
    path = Path(policy)
    if path.is_dir():
        return path
    if not path.is_absolute() and (REPO_ROOT / path).is_dir():
        return REPO_ROOT / path
    shipped = SHIPPED_POLICIES_DIR / f"{task}_{policy}"
    if shipped.is_dir():
        return shipped
    raise FileNotFoundError(
        f"policy {policy!r}: not a checkpoint directory and no shipped checkpoint {shipped}")


def checkpoint_name(path: Path) -> str:
    """How a resolved scenario names a checkpoint: relative to the project where it is inside
    it, else the absolute path."""
    return project_path(path)


# The files that make a checkpoint's behaviour (weights, statistics, configuration).
CHECKPOINT_HASHED_FILES = ("model.safetensors", "normalizer.safetensors", "config.json")


def checkpoint_hash(path: str | Path) -> str:
    """SHA-256 (hex) over a checkpoint's weights, normalizer and config.json, in that order,
    each prefixed with its name and size: the same for a shipped folder and its copy, different
    when any of them changes. Reports quote it so a number is tied to a file."""
    path = Path(path)
    digest = hashlib.sha256()
    for name in CHECKPOINT_HASHED_FILES:
        file = path / name
        if not file.is_file():
            raise FileNotFoundError(f"checkpoint {path}: {name} is missing")
        data = file.read_bytes()
        digest.update(f"{name}:{len(data)}:".encode())
        digest.update(data)
    return digest.hexdigest()


def load_policy_for(scenario: Scenario, policy: str, device: str | None = None):
    from dipcom_drake.policies import load_policy

    path = resolve_policy_path(policy, scenario.task)
    loaded = load_policy(path, expected_task=scenario.task, device=device)
    spec = loaded.spec
    if tuple(spec.arms) != tuple(scenario.active_arms):
        raise ValueError(f"{path}: policy arms {spec.arms} != scenario's active arms "
                         f"{scenario.active_arms}")
    cams = {c.name: c for c in scenario.cameras}
    for cam in spec.cameras:
        if cam not in cams:
            raise ValueError(f"{path}: policy needs camera {cam!r}; scenario has {sorted(cams)}")
        shape = (3, cams[cam].height, cams[cam].width)
        if tuple(spec.image_shape) != shape:
            raise ValueError(f"{path}: policy images {spec.image_shape} but camera {cam!r} renders "
                             f"{shape}; set the camera size in the scenario")
    for key in POLICY_SAMPLING_FIELDS:
        value = getattr(scenario.driver, key)
        if value is None:
            continue
        if not hasattr(loaded.config, key):
            raise ValueError(f"{path}: driver.{key} {value:g} is set, but a "
                             f"{type(loaded.config).__name__} has no {key}")
        setattr(loaded.config, key, type(getattr(loaded.config, key))(value))
    loaded.eval()
    return loaded, path

"""Small synthetic datasets with plausible values, for tests of the data and policy code.

Per arm the tool circles above a work surface, pressing down in contact phases: valid 6-D
rotations (tool pointing down with a small wobble), a measured pose that lags the target, a
normal force of 5-20 N in contact, stiffness switching between a low and a high mode within
100-1200, and camera frames drawn from the tool position (smooth, so they compress like
renders). Everything derives from (seed, episode index): `synthetic_episode` regenerates any
episode exactly.
"""

from __future__ import annotations

import os
from typing import Sequence

import cv2
import numpy as np

from dipcom_drake.data.schema import DatasetSpec, EpisodeAttrs
from dipcom_drake.data.writer import DatasetWriter

N_STYLES = 3  # demonstrator styles cycle through 0, 1, 2


def rotation_to_6d(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices -> (..., 6): first column, then second column."""
    return np.concatenate([R[..., :, 0], R[..., :, 1]], axis=-1)


def _rotations(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """R = Rx(pi) Rz(yaw) Rx(roll) Ry(pitch): a tool pointing down, wobbling."""
    def axis(angle, i):
        c, s = np.cos(angle), np.sin(angle)
        R = np.zeros((*np.shape(angle), 3, 3))
        j, k = (i + 1) % 3, (i + 2) % 3
        R[..., i, i] = 1.0
        R[..., j, j], R[..., j, k], R[..., k, j], R[..., k, k] = c, -s, s, c
        return R
    flip = axis(np.array(np.pi), 0)
    return flip @ axis(yaw, 2) @ axis(roll, 0) @ axis(pitch, 1)


def synthetic_episode(spec: DatasetSpec, length: int, seed: int, index: int,
                      success: bool = True, contact_force: bool = False
                      ) -> tuple[dict, EpisodeAttrs]:
    """Episode `index` of a synthetic dataset made with `seed`: (episode, attrs)."""
    rng = np.random.default_rng([seed, index])
    style = index % N_STYLES
    t = np.arange(length) / spec.action_rate_hz
    obs, actions, normal_forces = {}, [], {}
    tool_xy = {}
    for a, arm in enumerate(spec.arms):
        center = np.array([0.45, 0.25 * (a - (spec.n_arms - 1) / 2), 0.10])
        radius = 0.015 + 0.005 * style + 0.002 * rng.random()
        omega = 2 * np.pi * (0.4 + 0.1 * style)
        phase = rng.uniform(0, 2 * np.pi)
        in_contact = (np.sin(2 * np.pi * t / 6.0 + rng.uniform(0, 1)) > -0.3).astype(float)
        in_contact = np.convolve(np.pad(in_contact, 4, mode="edge"), np.ones(9) / 9,
                                 mode="valid")  # smooth edges
        position = np.stack([center[0] + radius * np.cos(omega * t + phase),
                             center[1] + radius * np.sin(omega * t + phase),
                             center[2] + 0.04 * (1 - in_contact) - 0.004 * in_contact], axis=1)
        roll = 0.05 * np.sin(0.7 * t + rng.uniform(0, 6))
        pitch = 0.05 * np.cos(0.5 * t + rng.uniform(0, 6))
        yaw = 0.2 * np.sin(0.1 * t) + rng.uniform(-0.3, 0.3)
        target_rot6 = rotation_to_6d(_rotations(roll, pitch, yaw))
        lag = 3
        measured_index = np.maximum(np.arange(length) - lag, 0)
        measured_position = position[measured_index] + rng.normal(0, 2e-4, position.shape)
        measured_position[:, 2] = np.maximum(measured_position[:, 2], center[2] - 0.001)
        measured_rot6 = rotation_to_6d(_rotations(roll[measured_index], pitch[measured_index],
                                                  yaw[measured_index]))
        gripper_target = np.full((length, 1), 0.02 + 0.002 * style)
        if spec.n_arms > 1:  # release the peg at the end
            gripper_target[int(0.9 * length):] = 0.06
        gripper = gripper_target[measured_index] + rng.normal(0, 1e-4, (length, 1))
        high = in_contact > 0.5
        translational = np.where(high, 800.0 + 100 * style, 300.0)[:, None] * np.ones(3)
        rotational = np.where(high, 150.0, 100.0)[:, None] * np.ones(3)
        stiffness = np.concatenate([translational, rotational], axis=1)
        normal_force = in_contact * (8.0 + 4.0 * style + 2.0 * np.sin(3 * t)) \
            + np.abs(rng.normal(0, 0.3, length))
        wrench = np.concatenate([rng.normal(0, 0.5, (length, 2)) + 0.3 * normal_force[:, None],
                                 -normal_force[:, None],
                                 rng.normal(0, 0.05, (length, 3))], axis=1)
        obs[f"{arm}.pose"] = np.concatenate([measured_position, measured_rot6], axis=1)
        obs[f"{arm}.gripper_width"] = gripper
        obs[f"{arm}.wrench"] = wrench
        if contact_force:
            obs[f"{arm}.contact_normal_force"] = normal_force
        actions.append(np.concatenate([position, target_rot6, gripper_target, stiffness], axis=1))
        normal_forces[arm] = normal_force
        tool_xy[arm] = (measured_position[:, :2] - center[:2]) / 0.04
    for c, camera in enumerate(spec.cameras):
        obs[spec.image_key(camera)] = _render(spec.image_shape, tool_xy, c, rng)
    episode = {"obs": obs, "actions": np.concatenate(actions, axis=1), "timestamps": t}
    attrs = EpisodeAttrs(style=style, seed=int(seed) * 100_000 + index, success=success,
                         metrics={"mean_normal_force": float(np.mean(
                             [f.mean() for f in normal_forces.values()])), "synthetic": True},
                         scenario_yaml=f"task: {spec.task}\nseed: {seed}\nepisode: {index}\n")
    return episode, attrs


def _render(image_shape, tool_xy: dict, camera_index: int, rng: np.random.Generator) -> np.ndarray:
    """Frames of a smooth scene: a shaded background, static specks and one disc per tool."""
    height, width = image_shape
    yy, xx = np.mgrid[0:height, 0:width]
    background = np.stack([60 + 80 * xx / max(width - 1, 1),
                           70 + 60 * yy / max(height - 1, 1),
                           np.full(xx.shape, 110.0 + 30 * camera_index)], axis=-1).astype(np.uint8)
    for _ in range(12):
        center = (int(rng.integers(0, width)), int(rng.integers(0, height)))
        cv2.circle(background, center, max(1, width // 48), (200, 190, 170), -1)
    length = len(next(iter(tool_xy.values())))
    frames = np.empty((length, height, width, 3), dtype=np.uint8)
    colors = [(220, 60, 40), (40, 160, 220), (90, 200, 90)]
    radius = max(2, min(height, width) // 8)
    for k in range(length):
        frame = background.copy()
        for a, xy in enumerate(tool_xy.values()):
            center = (int(width * (0.5 + 0.3 * xy[k, 0])), int(height * (0.5 + 0.3 * xy[k, 1])))
            cv2.circle(frame, center, radius, colors[a % len(colors)], -1, lineType=cv2.LINE_AA)
        frames[k] = frame
    return frames


def make_synthetic_dataset(path: str | os.PathLike, spec: DatasetSpec, n_episodes: int,
                           T: int | Sequence[int], seed: int = 0, failed: Sequence[int] = (),
                           contact_force: bool = False, compression: str = "lzf") -> str:
    """Write a synthetic dataset of `n_episodes` episodes of length T (an int or one per episode).

    Episodes whose index is in `failed` get success = False (flagged 'failed_task');
    `contact_force` also records <arm>.contact_normal_force. Returns the path.
    """
    lengths = [int(T)] * n_episodes if np.isscalar(T) else [int(v) for v in T]
    if len(lengths) != n_episodes:
        raise ValueError(f"T gives {len(lengths)} lengths for {n_episodes} episodes")
    with DatasetWriter(path, spec, mode="w", compression=compression) as writer:
        for index, length in enumerate(lengths):
            episode, attrs = synthetic_episode(spec, length, seed, index,
                                               success=index not in set(failed),
                                               contact_force=contact_force)
            writer.write_episode(episode, attrs)
    return os.fspath(path)

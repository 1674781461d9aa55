"""Building blocks of the scripted demonstrators (numpy only).

A demonstrator is a small phase machine that, every action period, reads what the robot observes
and returns the 16-D action of every active arm: target tcp pose (position + 6-D rotation),
gripper width and stiffness diagonal. Like the paper's teleoperators it moves the target smoothly
(bounded speed), and switches between the arm's two stiffness modes.
"""

from __future__ import annotations

import numpy as np

from dipcom_drake.grasp import squeeze_width
from dipcom_drake.kinematics import rpy_deg_transform
from dipcom_drake.layout import (
    FORCE, POSITION, ROT6D, matrix_to_r6, pack_action, pack_arm_action, r6_to_matrix,
)
from dipcom_drake.scenario import Scenario


def arm_action(position, R, width, stiffness) -> np.ndarray:
    """One arm's 16-D action (see dipcom_drake.layout) from a tcp position and rotation matrix."""
    pose = np.concatenate([np.asarray(position, float), matrix_to_r6(np.asarray(R, float))])
    return pack_arm_action(pose, float(width), stiffness)


def yaw_about_z(a, b) -> float:
    """The angle [rad] that turns the horizontal part of vector `a` onto that of `b` about the
    world z axis."""
    return float(np.arctan2(a[0] * b[1] - a[1] * b[0], a[0] * b[0] + a[1] * b[1]))


def tcp_from_tool_tip(p_tip_W, R_WT, grasp_position_T) -> np.ndarray:
    """tcp position that puts the held object's frame origin (its tip) at p_tip_W."""
    return np.asarray(p_tip_W, float) - np.asarray(R_WT) @ np.asarray(grasp_position_T, float)


class ArmTarget:
    """A target that moves toward a goal at bounded speed (m/s), as a hand on a VR controller."""

    def __init__(self, position, R, width, stiffness):
        self.position = np.asarray(position, float).copy()
        self.R = np.asarray(R, float).copy()
        self.width = float(width)
        self.stiffness = np.asarray(stiffness, float).copy()

    def move_toward(self, goal, speed: float, dt: float) -> float:
        """Steps toward `goal`; returns the remaining distance."""
        delta = np.asarray(goal, float) - self.position
        dist = float(np.linalg.norm(delta))
        step = speed * dt
        if dist <= step:
            self.position = np.asarray(goal, float).copy()
            return 0.0
        self.position = self.position + delta * (step / dist)
        return dist - step

    def action(self) -> np.ndarray:
        return arm_action(self.position, self.R, self.width, self.stiffness)


class ScriptedExpert:
    """Base class: subclasses set `arms` and implement `act(t, obs)`.

    `obs` has, per active arm, "<arm>.pose_measured" (9), "<arm>.wrench_measured" (6),
    "<arm>.gripper_width_measured" (1), and "task_observation" (what a person would see of the
    task, defined by each task).
    """

    #: Names of the phases, in order; the first is the phase at t = 0.
    PHASES: tuple[str, ...] = ("run",)

    def __init__(self, scenario: Scenario, style: int, seed: int, dt: float):
        self.phase, self.phase_start = self.PHASES[0], 0.0
        self.style = int(style)
        self.seed = int(seed)
        self.dt = float(dt)
        self.rng = np.random.default_rng(seed)
        self.targets: dict[str, ArmTarget] = {}
        active = [arm for arm in scenario.arms if arm.active]
        for arm in active:
            X = rpy_deg_transform(arm.initial_tcp_rpy_deg, arm.initial_tcp_position)
            self.targets[arm.name] = ArmTarget(X.translation(), X.rotation().matrix(),
                                               squeeze_width(arm, scenario.objects),
                                               arm.stiffness_high.diagonal())
        self.low = {arm.name: np.array(arm.stiffness_low.diagonal()) for arm in active}
        self.high = {arm.name: np.array(arm.stiffness_high.diagonal()) for arm in active}

    @classmethod
    def for_scenario(cls, scenario: Scenario, style: int, seed: int) -> "ScriptedExpert":
        """The demonstrator acting at the scenario's action rate (a Task.make_expert)."""
        return cls(scenario, style, seed, 1.0 / scenario.controller.action_rate)

    @property
    def phase_id(self) -> int:
        """Integer id of the current phase, recorded with demonstrations."""
        return self.PHASES.index(self.phase)

    def set_phase(self, phase: str, t: float) -> None:
        self.phase, self.phase_start = phase, t

    def initial_action(self) -> np.ndarray:
        return pack_action([t.action() for t in self.targets.values()])

    def action(self) -> np.ndarray:
        return pack_action([t.action() for t in self.targets.values()])

    def act(self, t: float, obs: dict) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError


def wrist_force(obs: dict, arm: str) -> float:
    """Magnitude of the force the arm's wrist F/T sensor reads [N] (what a hand feels)."""
    return float(np.linalg.norm(obs[f"{arm}.wrench_measured"][FORCE]))


def pose_from_obs(obs: dict, arm: str):
    x = obs[f"{arm}.pose_measured"]
    return x[POSITION], r6_to_matrix(x[ROT6D])

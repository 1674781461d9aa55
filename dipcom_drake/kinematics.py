"""Arm models for control: a plant of one UR5e with its gripper (and held payload) welded.

The controllers and inverse kinematics use this small plant, never the simulation plant, just as
a controller on hardware only knows the arm's model. Its positions are the arm's 6 joints.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable

from dipcom_drake.scenario import MODELS_DIR, ArmConfig, ObjectConfig

UR5E_URDF = MODELS_DIR / "ur5e" / "ur5e.urdf"
GRIPPER_URDF = MODELS_DIR / "gripper" / "parallel_gripper.urdf"
ARM_JOINTS = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint",
              "wrist_1_joint", "wrist_2_joint", "wrist_3_joint")


def rpy_deg_transform(rpy_deg, position) -> RigidTransform:
    return RigidTransform(RollPitchYaw(np.radians(rpy_deg)), np.asarray(position, dtype=float))


# Rows of the transposed 3x4 pose matrix [R | p] that make the 9-D pose: p, R[:, 0], R[:, 1].
_POSE9_ROWS = np.array([3, 0, 1])


def pose_to_vector9(X: RigidTransform) -> np.ndarray:
    """[position 3, rotation 6-D 6]: the 6-D rotation is the first two columns of R (as
    ``layout.matrix_to_r6``), read from the 3x4 matrix [R | p] in one call."""
    return X.GetAsMatrix34().T[_POSE9_ROWS].ravel()


def base_transform(arm: ArmConfig) -> RigidTransform:
    """X_WB: the arm's base_link in the world."""
    return rpy_deg_transform(arm.base_rpy_deg, arm.base_position)


@dataclass
class ArmControlModel:
    """A plant of one arm (base welded at X_WB) + gripper (+ payload), with its tcp frame."""

    plant: MultibodyPlant
    tcp_frame: object
    context: object
    arm_instance: object
    # Indices of the 6 arm joints in the plant's velocity vector (the gripper's fingers are
    # extra dofs, held at their default opening: their mass counts, their motion does not).
    v_indices: np.ndarray
    q_lower: np.ndarray
    q_upper: np.ndarray
    effort_limits: np.ndarray

    def __post_init__(self):
        # The 1 kHz path: the arm's velocities as a slice when they are contiguous (they are:
        # the fingers come after the arm), the world frame and p = 0 looked up once.
        n = len(self.v_indices)
        start = int(self.v_indices[0])
        contiguous = np.array_equal(self.v_indices, np.arange(start, start + n))
        self._v_select = slice(start, start + n) if contiguous else self.v_indices
        self._M_select = ((self._v_select, self._v_select) if contiguous
                          else np.ix_(self.v_indices, self.v_indices))
        self._world = self.plant.world_frame()
        self._origin = np.zeros(3)

    def set_arm_state(self, q: np.ndarray, v: np.ndarray | None = None) -> None:
        self.plant.SetPositions(self.context, self.arm_instance, q)
        if v is not None:
            self.plant.SetVelocities(self.context, self.arm_instance, v)

    def tcp_pose(self, q: np.ndarray) -> RigidTransform:
        self.set_arm_state(q)
        return self.tcp_frame.CalcPoseInWorld(self.context)

    def tcp_jacobian(self, q: np.ndarray) -> np.ndarray:
        """6x6 spatial-velocity Jacobian of the tcp in the world, rows [angular; linear]."""
        self.set_arm_state(q)
        W = self.plant.world_frame()
        J = self.plant.CalcJacobianSpatialVelocity(
            self.context, JacobianWrtVariable.kV, self.tcp_frame, np.zeros(3), W, W)
        return J[:, self.v_indices]

    def gravity_torques(self, q: np.ndarray) -> np.ndarray:
        """Joint torques that hold the arm against gravity (= -generalized force of gravity)."""
        self.set_arm_state(q, np.zeros(6))
        return -self.plant.CalcGravityGeneralizedForces(self.context)[self.v_indices]

    def dynamics(self, q: np.ndarray, with_mass_matrix: bool = True):
        """Everything the impedance law needs at q, from one kinematics update:
        (R_WT 3x3, p_WT 3, J 6x6 [angular; linear], M 6x6 or None, g 6 = gravity torques).
        (Velocities stay zero in this context: none of these depend on them.)"""
        plant, ctx = self.plant, self.context
        plant.SetPositions(ctx, self.arm_instance, q)
        X = self.tcp_frame.CalcPoseInWorld(ctx)
        W = self._world
        J = plant.CalcJacobianSpatialVelocity(ctx, JacobianWrtVariable.kV, self.tcp_frame,
                                              self._origin, W, W)[:, self._v_select]
        M = None
        if with_mass_matrix:
            M = plant.CalcMassMatrix(ctx)[self._M_select]
        g = -plant.CalcGravityGeneralizedForces(ctx)[self._v_select]
        return X.rotation().matrix(), X.translation(), J, M, g

def make_arm_control_model(arm: ArmConfig, gravity,
                           objects: dict[str, ObjectConfig] | None = None) -> ArmControlModel:
    """The control model of `arm` under `gravity` (the plant's gravity vector), its held object
    (looked up in the scenario's `objects`) welded to the tcp as payload; ``objects=None``: no
    payload."""
    plant = MultibodyPlant(0.0)
    plant.mutable_gravity_field().set_gravity_vector(gravity)
    parser = Parser(plant)
    (arm_instance,) = parser.AddModels(str(UR5E_URDF))
    (gripper_instance,) = parser.AddModels(str(GRIPPER_URDF))
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("base_link", arm_instance),
                     base_transform(arm))
    plant.WeldFrames(plant.GetFrameByName("tool0", arm_instance),
                     plant.GetFrameByName("gripper_base", gripper_instance), RigidTransform())
    tcp = plant.GetFrameByName("tcp", gripper_instance)
    if objects is not None and arm.held_object:
        obj = objects[arm.held_object]
        (obj_instance,) = Parser(plant, model_name_prefix="payload").AddModels(
            str(MODELS_DIR / obj.model))
        body = plant.get_body(plant.GetBodyIndices(obj_instance)[0])
        plant.WeldFrames(tcp, body.body_frame(),
                         rpy_deg_transform(obj.grasp_rpy_deg, obj.grasp_position))
    plant.Finalize()
    joints = [plant.GetJointByName(n, arm_instance) for n in ARM_JOINTS]
    effort = np.array([plant.get_joint_actuator(idx).effort_limit()
                       for idx in plant.GetJointActuatorIndices(arm_instance)])
    context = plant.CreateDefaultContext()
    return ArmControlModel(
        plant=plant, tcp_frame=tcp, context=context, arm_instance=arm_instance,
        v_indices=np.array([j.velocity_start() for j in joints]),
        q_lower=np.array([j.position_lower_limits()[0] for j in joints]),
        q_upper=np.array([j.position_upper_limits()[0] for j in joints]),
        effort_limits=effort,
    )


def pose_error(X_current: RigidTransform, X_target: RigidTransform) -> np.ndarray:
    """Spatial error [rotation vector; position] from current to target, in the world."""
    R_err = X_target.rotation().multiply(X_current.rotation().inverse())
    aa = R_err.ToAngleAxis()
    return np.concatenate([aa.axis() * aa.angle(), X_target.translation() - X_current.translation()])


def solve_ik(model: ArmControlModel, X_WT: RigidTransform, q_seed,
             tol: float = 1e-6, max_iterations: int = 500) -> np.ndarray:
    """Damped-least-squares inverse kinematics of the tcp, staying inside joint limits.

    Raises RuntimeError when the pose is not reached within 0.1 mm / 1 mrad.
    """
    q = np.clip(np.asarray(q_seed, dtype=float), model.q_lower, model.q_upper)
    damping = 1e-3
    for _ in range(max_iterations):
        err = pose_error(model.tcp_pose(q), X_WT)
        if np.linalg.norm(err) < tol:
            break
        J = model.tcp_jacobian(q)
        dq = J.T @ np.linalg.solve(J @ J.T + damping * np.eye(6), err)
        step = np.linalg.norm(dq)
        if step > 0.2:
            dq *= 0.2 / step
        q = np.clip(q + dq, model.q_lower, model.q_upper)
    err = pose_error(model.tcp_pose(q), X_WT)
    if np.linalg.norm(err[3:]) > 1e-4 or np.linalg.norm(err[:3]) > 1e-3:
        raise RuntimeError(
            f"inverse kinematics did not reach the target pose (error {err}); "
            f"is it within reach of the arm? target p = {X_WT.translation()}")
    return q


# ------------------------------------------------------------------------------------------------
# Rotation vectors, one at a time (the 6-D rotation is in dipcom_drake.layout).


def rotation_log(R: np.ndarray) -> np.ndarray:
    """Rotation vector (axis * angle) of a 3x3 rotation matrix."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = np.asarray(R).tolist()
    cos = min(1.0, max(-1.0, 0.5 * (r00 + r11 + r22 - 1.0)))
    angle = math.acos(cos)
    wx, wy, wz = r21 - r12, r02 - r20, r10 - r01
    if angle < 1e-6:
        return np.array([0.5 * wx, 0.5 * wy, 0.5 * wz])
    if math.pi - angle < 1e-4:
        # Near a half turn: axis from the diagonal of (R + I) / 2.
        M = 0.5 * (np.asarray(R) + np.eye(3))
        k = int(np.argmax(np.diag(M)))
        axis = M[:, k] / math.sqrt(max(M[k, k], 1e-12))
        return axis * angle
    c = angle / (2.0 * math.sin(angle))
    return np.array([wx * c, wy * c, wz * c])


def rotation_exp(w: np.ndarray) -> np.ndarray:
    """3x3 rotation matrix of a rotation vector (Rodrigues)."""
    wx, wy, wz = float(w[0]), float(w[1]), float(w[2])
    angle = math.sqrt(wx * wx + wy * wy + wz * wz)
    if angle < 1e-12:
        return np.eye(3)
    if not math.isfinite(angle):
        return np.full((3, 3), np.nan)
    kx, ky, kz = wx / angle, wy / angle, wz / angle
    s, c = math.sin(angle), math.cos(angle)
    t = 1.0 - c
    return np.array([[c + t * kx * kx, t * kx * ky - s * kz, t * kx * kz + s * ky],
                     [t * kx * ky + s * kz, c + t * ky * ky, t * ky * kz - s * kx],
                     [t * kx * kz - s * ky, t * ky * kz + s * kx, c + t * kz * kz]])

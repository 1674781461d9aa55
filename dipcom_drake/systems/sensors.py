"""Sensor systems of the station: wrist force/torque, end-effector pose and gripper width.

Each turns plant outputs into what the real UR5e and gripper report, so that controllers and
policies connect to the same ports in simulation and on hardware.
"""

from __future__ import annotations

import numpy as np
from pydrake.math import RigidTransform
from pydrake.multibody.math import SpatialForce
from pydrake.systems.framework import BasicVector, LeafSystem

from dipcom_drake.layout import matrix_to_r6


def pose_to_vector9(X: RigidTransform) -> np.ndarray:
    """[position 3, rotation 6-D 6]: the 6-D rotation is the first two columns of R."""
    return np.concatenate([X.translation(), matrix_to_r6(X.rotation().matrix())])


# Rows of the transposed 3x4 pose matrix [R | p] that make the 9-D pose: p, R[:, 0], R[:, 1].
_POSE9_ROWS = np.array([3, 0, 1])
# [force; torque] from a SpatialForce's coefficients [torque; force].
_FORCE_FIRST = np.array([3, 4, 5, 0, 1, 2])


def _fixed_pose_or_none(X: RigidTransform) -> RigidTransform | None:
    """None for the identity (the sensors then skip a product that changes nothing)."""
    return None if X.IsExactlyIdentity() else X


class WrenchSensor(LeafSystem):
    """The wrist F/T sensor: the reaction wrench of the weld between flange and gripper.

    ```
                      ┌──────────────┐
    reaction_forces ─►│              │
         body_poses ─►│ WrenchSensor ├─► wrench  [fx fy fz tx ty tz]
     noise (opt.)   ─►│              │
                      └──────────────┘
    ```

    The reading is the wrench that the gripper side (gripper, held tool and whatever touches
    them) exerts ON the sensor, expressed in the sensor frame S (= the gripper base frame at the
    flange, z out of the flange), about S's origin: a tool hanging below a flange that points down
    reads +z force equal to its weight. With ``compensate_gripper_weight`` the gravity wrench of
    the gripper's own bodies is subtracted (the UR5e payload setting). Bias and the optional
    ``noise`` input (unit white noise, scaled by the std values) are added last.
    """

    def __init__(self, plant, weld_joint, gripper_bodies, gravity, config):
        super().__init__()
        self._joint_index = int(weld_joint.index())
        self._sensor_body_index = int(weld_joint.child_body().index())
        # X_BS: sensor frame S in the child body frame B.
        self._X_BS = _fixed_pose_or_none(weld_joint.frame_on_child().GetFixedPoseInBodyFrame())
        bodies = [(int(b.index()), b.default_mass(), np.asarray(b.default_com()))
                  for b in gripper_bodies]
        self._mass = sum(m for _, m, _ in bodies)
        # (Massless bodies, such as the tcp frame's, add nothing to the moment.)
        self._bodies = [b for b in bodies if b[1] != 0.0]
        self._gravity = np.asarray(gravity, dtype=float)
        self._weight = self._mass * self._gravity  # M g, world axes
        # (Massless or no gripper bodies: nothing to subtract.)
        self._compensate = bool(config.compensate_gripper_weight) and self._mass > 0
        self._bias = np.concatenate([config.force_bias, config.torque_bias]).astype(float)
        self._std = np.array([config.force_noise_std] * 3 + [config.torque_noise_std] * 3)
        self.reaction_forces_input = self.DeclareAbstractInputPort(
            "reaction_forces", plant.get_reaction_forces_output_port().Allocate())
        self.body_poses_input = self.DeclareAbstractInputPort(
            "body_poses", plant.get_body_poses_output_port().Allocate())
        self.noise_input = None
        if np.any(self._std > 0):
            self.noise_input = self.DeclareVectorInputPort("noise", 6)
        # The reading depends on its inputs only (not on time): cached until the plant steps
        # (its sampled reaction forces and poses change once per plant step), instead of
        # recomputed at every 1 kHz controller and safety-layer evaluation (issue 13).
        inputs = [self.reaction_forces_input, self.body_poses_input, self.noise_input]
        self.wrench_output = self.DeclareVectorOutputPort(
            "wrench", 6, self.CalcWrench,
            prerequisites_of_calc={p.ticket() for p in inputs if p is not None})

    def CalcWrench(self, context, output: BasicVector):
        F_CJc_Jc: SpatialForce = self.reaction_forces_input.Eval(context)[self._joint_index]
        # Force on the child (gripper) by the parent (flange), expressed in Jc = S (the weld's
        # frame on the child) about S's origin; the sensor feels the opposite.
        wrench = -F_CJc_Jc.get_coeffs()[_FORCE_FIRST]
        if self._compensate:
            # The gripper bodies' gravity wrench about S: the total weight M g acting at their
            # combined centre of mass c (sum of m_i (p_i - p_S) x g = M (c - p_S) x g),
            # expressed in S. (One cross product instead of one per body: np.cross on 3-vectors
            # was most of this sensor's cost at 1 kHz. The pose is read as one 3x4 matrix.)
            poses = self.body_poses_input.Eval(context)
            X_WS = poses[self._sensor_body_index]
            if self._X_BS is not None:
                X_WS = X_WS @ self._X_BS
            M_WS = X_WS.GetAsMatrix34()
            R_SW = np.asfortranarray(M_WS[:, :3].T)  # (the layout RotationMatrix.matrix() has)
            moment = np.zeros(3)
            for index, mass, p_BoBcm_B in self._bodies:
                moment += mass * (poses[index] @ p_BoBcm_B)
            r = moment / self._mass - M_WS[:, 3]
            g = self._weight
            t_W = (r[1] * g[2] - r[2] * g[1], r[2] * g[0] - r[0] * g[2], r[0] * g[1] - r[1] * g[0])
            wrench[:3] -= R_SW @ g
            wrench[3:] -= R_SW @ np.asarray(t_W)
        wrench += self._bias
        if self.noise_input is not None:
            wrench += self._std * self.noise_input.Eval(context)
        output.SetFromVector(wrench)


class FramePoseSensor(LeafSystem):
    """Pose of a fixed frame on a body, as the 9-D vector [p_WF (3), R_WF 6-D (6)].

    ```
               ┌─────────────────┐
    body_poses ┤ FramePoseSensor ├─► pose  (9)
               └─────────────────┘
    ```
    """

    def __init__(self, plant, frame):
        super().__init__()
        self._body_index = int(frame.body().index())
        self._X_BF = _fixed_pose_or_none(frame.GetFixedPoseInBodyFrame())
        self.body_poses_input = self.DeclareAbstractInputPort(
            "body_poses", plant.get_body_poses_output_port().Allocate())
        self.pose_output = self.DeclareVectorOutputPort(
            "pose", 9, self.CalcPose, prerequisites_of_calc={self.body_poses_input.ticket()})

    def CalcPose(self, context, output: BasicVector):
        X_WF = self.body_poses_input.Eval(context)[self._body_index]
        if self._X_BF is not None:
            X_WF = X_WF @ self._X_BF
        # (pose_to_vector9 from the 3x4 matrix [R | p] in one call: the same numbers.)
        output.SetFromVector(X_WF.GetAsMatrix34().T[_POSE9_ROWS].ravel())


class GripperWidthSensor(LeafSystem):
    """Opening width = sum of the two finger joint positions, from the gripper's state.

    ```
                   ┌────────────────────┐
    gripper_state ─┤ GripperWidthSensor ├─► width (1)
                   └────────────────────┘
    ```
    """

    def __init__(self):
        super().__init__()
        self.state_input = self.DeclareVectorInputPort("gripper_state", 4)
        self.width_output = self.DeclareVectorOutputPort("width", 1, self.CalcWidth)

    def CalcWidth(self, context, output: BasicVector):
        x = self.state_input.Eval(context)
        output.SetFromVector([x[0] + x[1]])


class GripperCommand(LeafSystem):
    """Commanded opening width -> desired state of the plant's finger PD controllers.

    ```
                   ┌────────────────┐
    width_command ─┤ GripperCommand ├─► desired_state [w/2, w/2, 0, 0]
                   └────────────────┘
    ```

    The width is clamped to [0, max_width]; a non-finite command is replaced by the last finite
    one seen by the caller's state (here: the safe default, the initial width), so the plant never
    receives a NaN target.
    """

    def __init__(self, max_width: float = 0.085, fallback_width: float = 0.085):
        super().__init__()
        self._max_width = float(max_width)
        self._fallback = float(fallback_width)
        self.width_input = self.DeclareVectorInputPort("width_command", 1)
        self.desired_state_output = self.DeclareVectorOutputPort(
            "desired_state", 4, self.CalcDesiredState)

    def CalcDesiredState(self, context, output: BasicVector):
        w = float(self.width_input.Eval(context)[0])
        if not np.isfinite(w):
            w = self._fallback
        w = min(max(w, 0.0), self._max_width)
        output.SetFromVector([0.5 * w, 0.5 * w, 0.0, 0.0])

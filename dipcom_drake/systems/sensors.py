"""Sensor systems of the station: wrist force/torque, end-effector pose and gripper width.

Each turns plant outputs into what the real UR5e and gripper report, so that controllers and
policies connect to the same ports in simulation and on hardware.
"""

from __future__ import annotations

import numpy as np
from pydrake.math import RigidTransform
from pydrake.multibody.math import SpatialForce
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem, ValueProducer

from dipcom_drake.kinematics import pose_to_vector9
from dipcom_drake.layout import FORCE, POSE_DIM, TORQUE, WRENCH_DIM

# The tare samples the raw reading this often [s] within the tare window.
TARE_SAMPLE_PERIOD = 0.005
# Per arm in the tare state: offset (6), sum of the samples (6), number of samples (1).
_TARE_OFFSET, _TARE_SUM = slice(0, WRENCH_DIM), slice(WRENCH_DIM, 2 * WRENCH_DIM)
_TARE_COUNT = 2 * WRENCH_DIM
_TARE_SIZE = 2 * WRENCH_DIM + 1
# An arm's readings, computed once per evaluation: its pose (9) then its wrench (6).
_READING_POSE, _READING_WRENCH = slice(0, POSE_DIM), slice(POSE_DIM, POSE_DIM + WRENCH_DIM)
_READING_SIZE = POSE_DIM + WRENCH_DIM

# [force; torque] from a SpatialForce's coefficients [torque; force].
_FORCE_FIRST = np.array([3, 4, 5, 0, 1, 2])
# X @ p_B (a 3-vector) without pydrake's Python wrapper around it, which only reshapes the C++
# result to the input's shape (already (3,) here) and cost about as much as the product at
# 500 Hz per gripper body. The same C++ call, so the same bits.
_transform_point = getattr(RigidTransform.__matmul__, "__wrapped__", RigidTransform.__matmul__)


def _fixed_pose_or_none(X: RigidTransform) -> RigidTransform | None:
    """None for the identity (the sensors then skip a product that changes nothing)."""
    return None if X.IsExactlyIdentity() else X


class WristFtReading:
    """How one arm's wrist F/T sensor reads: the reaction wrench of the weld between flange and
    gripper (the computation of one arm's ``<arm>.wrench`` in ArmSensors).

    The reading is the wrench that the gripper side (gripper, held tool and whatever touches
    them) exerts ON the sensor, expressed in the sensor frame S (= the gripper base frame at the
    flange, z out of the flange), about S's origin: a tool hanging below a flange that points down
    reads +z force equal to its weight. With ``compensate_gripper_weight`` the gravity wrench of
    the gripper's own bodies is subtracted (the UR5e payload setting). Bias and the optional
    noise (unit white noise, scaled by the std values) are added last.
    """

    def __init__(self, weld_joint, gripper_bodies, gravity, config):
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
        self.std = np.array([config.force_noise_std] * 3 + [config.torque_noise_std] * 3)

    @property
    def noisy(self) -> bool:
        return bool(np.any(self.std > 0))

    def read(self, forces, poses, noise=None) -> np.ndarray:
        """[fx fy fz tx ty tz] from the plant's reaction forces and body poses (the lists its
        output ports give) and unit noise (6) or None."""
        F_CJc_Jc: SpatialForce = forces[self._joint_index]
        # Force on the child (gripper) by the parent (flange), expressed in Jc = S (the weld's
        # frame on the child) about S's origin; the sensor feels the opposite.
        wrench = -F_CJc_Jc.get_coeffs()[_FORCE_FIRST]
        if self._compensate:
            # The gripper bodies' gravity wrench about S: the total weight M g acting at their
            # combined centre of mass c (sum of m_i (p_i - p_S) x g = M (c - p_S) x g),
            # expressed in S. (One cross product instead of one per body: np.cross on 3-vectors
            # was most of this sensor's cost at 1 kHz. The pose is read as one 3x4 matrix.)
            X_WS = poses[self._sensor_body_index]
            if self._X_BS is not None:
                X_WS = X_WS @ self._X_BS
            M_WS = X_WS.GetAsMatrix34()
            R_SW = np.asfortranarray(M_WS[:, :3].T)  # (the layout RotationMatrix.matrix() has)
            moment = np.zeros(3)
            for index, mass, p_BoBcm_B in self._bodies:
                moment += mass * _transform_point(poses[index], p_BoBcm_B)
            r = moment / self._mass - M_WS[:, 3]
            g = self._weight
            t_W = (r[1] * g[2] - r[2] * g[1], r[2] * g[0] - r[0] * g[2], r[0] * g[1] - r[1] * g[0])
            wrench[FORCE] -= R_SW @ g
            wrench[TORQUE] -= R_SW @ np.asarray(t_W)
        wrench += self._bias
        if noise is not None:
            wrench += self.std * noise
        return wrench


class FramePoseReading:
    """The pose of a fixed frame on a body as the 9-D vector [p_WF (3), R_WF 6-D (6)] (one
    arm's ``<arm>.pose`` in ArmSensors: its tcp frame)."""

    def __init__(self, frame):
        self._body_index = int(frame.body().index())
        self._X_BF = _fixed_pose_or_none(frame.GetFixedPoseInBodyFrame())

    def read(self, poses) -> np.ndarray:
        X_WF = poses[self._body_index]
        if self._X_BF is not None:
            X_WF = X_WF @ self._X_BF
        return pose_to_vector9(X_WF)


class ArmSensors(LeafSystem):
    """What each arm reports: its tcp pose and its wrist F/T reading (as a UR5e reports its
    tool pose and its built-in wrist force/torque sensor).

    ```
                            ┌────────────┐
          reaction_forces ─►│            ├─► <arm>.pose    (9: p_WT, R_WT 6-D), per arm
               body_poses ─►│ ArmSensors ├─► <arm>.wrench  (6: f, tau in the sensor frame)
    <arm>.noise (opt., 6) ─►│            │
                            └────────────┘
    ```

    The pose is that of ``tcp_frame`` in the world (FramePoseReading), the wrench the reaction
    wrench of the arm's flange weld (WristFtReading). The readings depend on the inputs only
    (not on time), so they are cached until the plant steps (its sampled reaction forces and
    poses change only there), whoever reads them how often. One system for all arms: the
    plant's pose and reaction-force vectors are turned into Python lists once per step, in a
    cache entry every arm's readings share (four separate sensors did it six times per step,
    most of their cost in the 500 Hz loop), and an arm's readings are computed only
    when read (a holding arm's, for the log only).

    ``arms``: (name, tcp frame, flange weld joint, gripper bodies) per arm. The ``<arm>.noise``
    inputs exist when the config's noise std is not zero (unit white noise).

    With ``config.tare`` the wrench outputs are tared, as a hardware driver zeroes the sensor
    before a task: the offset, in the discrete state, is the mean of the readings sampled every
    TARE_SAMPLE_PERIOD within the first ``config.tare_duration`` seconds (a friction-held part
    settles in the grip over the first steps), subtracted from every reading; before the
    first sample a reading is tared against itself (the plant's sampled reaction forces are
    not yet valid when initialization events run). A
    ``config.force_drift_rate`` adds rate * t along the sensor z axis (a drifting sensor).
    """

    def __init__(self, plant, arms, gravity, config):
        super().__init__()
        self._names = [name for name, *_ in arms]
        self._poses = [FramePoseReading(frame) for _, frame, _, _ in arms]
        self._wrenches = [WristFtReading(joint, bodies, gravity, config)
                          for _, _, joint, bodies in arms]
        self.reaction_forces_input = self.DeclareAbstractInputPort(
            "reaction_forces", plant.get_reaction_forces_output_port().Allocate())
        self.body_poses_input = self.DeclareAbstractInputPort(
            "body_poses", plant.get_body_poses_output_port().Allocate())
        self.noise_inputs = {}
        if self._wrenches and self._wrenches[0].noisy:
            self.noise_inputs = {n: self.DeclareVectorInputPort(f"{n}.noise", 6)
                                 for n in self._names}
        self._plant_outputs = self.DeclareCacheEntry(
            "plant_outputs", ValueProducer(allocate=lambda: AbstractValue.Make(()),
                                           calc=self.CalcPlantOutputs),
            prerequisites_of_calc={self.reaction_forces_input.ticket(),
                                   self.body_poses_input.ticket()})
        self.pose_outputs, self.wrench_outputs = {}, {}
        self._readings = []
        for i, name in enumerate(self._names):
            prerequisites = {self._plant_outputs.ticket()}
            if self.noise_inputs:
                prerequisites.add(self.noise_inputs[name].ticket())
            readings = self.DeclareCacheEntry(
                f"{name}.readings",
                ValueProducer(allocate=lambda: AbstractValue.Make(np.zeros(_READING_SIZE)),
                              calc=self._readings_calc(i)),
                prerequisites_of_calc=prerequisites)
            self.pose_outputs[name] = self.DeclareVectorOutputPort(
                f"{name}.pose", POSE_DIM, self._slice_calc(readings, _READING_POSE),
                prerequisites_of_calc={readings.ticket()})
            self._readings.append(readings)
        self._tare = bool(getattr(config, "tare", False))
        self._tare_duration = float(getattr(config, "tare_duration", 0.1))
        self._drift = np.zeros(6)
        self._drift[2] = float(getattr(config, "force_drift_rate", 0.0))
        wrench_prerequisites = set()
        if self._tare:
            self._tare_index = self.DeclareDiscreteState(_TARE_SIZE * len(self._names))
            self.DeclarePeriodicDiscreteUpdateEvent(TARE_SAMPLE_PERIOD, TARE_SAMPLE_PERIOD,
                                                    self._TareSample)
            wrench_prerequisites.add(self.discrete_state_ticket(self._tare_index))
        if self._drift[2] != 0.0:
            wrench_prerequisites.add(self.time_ticket())
        for i, name in enumerate(self._names):
            readings = self._readings[i]
            calc = (self._wrench_calc(i) if wrench_prerequisites
                    else self._slice_calc(readings, _READING_WRENCH))
            self.wrench_outputs[name] = self.DeclareVectorOutputPort(
                f"{name}.wrench", WRENCH_DIM, calc,
                prerequisites_of_calc={readings.ticket()} | wrench_prerequisites)

    def CalcPlantOutputs(self, context, value):
        """The plant's reaction forces and body poses as Python lists (one conversion each)."""
        value.set_value((self.reaction_forces_input.Eval(context),
                         self.body_poses_input.Eval(context)))

    def _readings_calc(self, i: int):
        name = self._names[i]

        def calc(context, value):
            forces, poses = self._plant_outputs.Eval(context)
            noise = self.noise_inputs[name].Eval(context) if self.noise_inputs else None
            out = np.empty(_READING_SIZE)
            out[_READING_POSE] = self._poses[i].read(poses)
            out[_READING_WRENCH] = self._wrenches[i].read(forces, poses, noise)
            value.set_value(out)
        return calc

    def _raw_wrench(self, context, i: int) -> np.ndarray:
        return self._readings[i].Eval(context)[_READING_WRENCH]

    def _TareSample(self, context, discrete_state):
        """Within the tare window: one more sample into each arm's mean."""
        if context.get_time() > self._tare_duration + 1e-9:
            return EventStatus.DidNothing()
        tare = np.array(context.get_discrete_state(self._tare_index).get_value())
        for i in range(len(self._names)):
            arm = tare[_TARE_SIZE * i:_TARE_SIZE * (i + 1)]  # (a view)
            arm[_TARE_SUM] += self._raw_wrench(context, i)
            arm[_TARE_COUNT] += 1.0
            arm[_TARE_OFFSET] = arm[_TARE_SUM] / arm[_TARE_COUNT]
        discrete_state.set_value(self._tare_index, tare)
        return EventStatus.Succeeded()

    def _wrench_calc(self, i: int):
        readings = self._readings[i]
        arm = slice(_TARE_SIZE * i, _TARE_SIZE * (i + 1))

        def calc(context, output: BasicVector):
            wrench = readings.Eval(context)[_READING_WRENCH]
            if self._tare:
                tare = context.get_discrete_state(self._tare_index).get_value()[arm]
                # Before the first sample the reading is tared against itself.
                wrench = wrench - (tare[_TARE_OFFSET] if tare[_TARE_COUNT] > 0 else wrench)
            output.SetFromVector(wrench + self._drift * context.get_time())
        return calc

    @staticmethod
    def _slice_calc(readings, part: slice):
        def calc(context, output: BasicVector):
            output.SetFromVector(readings.Eval(context)[part])
        return calc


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

"""Stiffness-scheduled Cartesian impedance controller of one UR5e arm."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import BasicVector, LeafSystem

from dipcom_drake.kinematics import pose_error
from dipcom_drake.policies.rotation import rotation_6d_to_matrix

# Indices of the event counters on the `events` output.
EVENT_NAMES = ("rejected_target", "rejected_stiffness", "stiffness_clamped", "wrench_saturated",
               "torque_clamped")


def vector9_to_pose(x) -> RigidTransform:
    x = np.asarray(x, dtype=float)
    return RigidTransform(RotationMatrix(rotation_6d_to_matrix(x[3:9])), x[:3])


class CartesianImpedanceController(LeafSystem):
    r"""Cartesian impedance control of the tool centre point at a scheduled stiffness.

    ```
                     ┌──────────────────────────────┐
    target_pose (9) ─►│                              ├─► actuation (6)
    stiffness   (6) ─►│ CartesianImpedanceController ├─► events    (5 counters)
    state      (12) ─►│                              ├─► stiffness_applied (6)
                     └──────────────────────────────┘  ├─► commanded_wrench (6)
    ```

    Control law, evaluated every ``period`` seconds (1 kHz default) in a discrete update whose
    result is held until the next update (as on hardware):

        e   = [ p_d - p ;  log(R_d R^T) ]             pose error, world axes   (6)
        V   = J v                                       tcp twist, [v ; w]        (6)
        F   = sat( K e - D V )                          commanded tcp wrench      (6)
        tau = J^T F + g(q) + (I - J^T Jbar^T) (Kn (q_rest - q) - Dn v)
        tau = clamp(tau, -tau_max, tau_max)

    * K = diag(stiffness): [kx ky kz] in N/m and [krx kry krz] in N m/rad, along WORLD axes.
    * D is derived from K so any K stays well damped: with the task-space inertia
      Lambda = (J M^-1 J^T)^-1, D_ii = 2 zeta sqrt(K_ii Lambda_ii) (the diagonal rule), with
      ``damping_ratio`` zeta (1 = critical).
    * Stiffness is clamped to the scenario bounds (``stiffness_clamped`` counts clamped inputs)
      and rate limited (``stiffness_rate_limit`` x max stiffness per second), so a mode switch of
      the demonstrators ramps in tens of milliseconds instead of jumping.
    * F is saturated to ``max_force`` / ``max_torque`` by norm (``wrench_saturated`` counts).
    * g(q) is the gravity torque of the arm, gripper and held payload from the arm's control model.
    * Jbar = M^-1 J^T Lambda; the posture term acts only in the null space (empty for a 6-joint
      arm away from singularities) and pulls toward ``q_rest``.
    * A non-finite target or stiffness is rejected: the controller keeps its last valid value and
      counts the event. Output torques are always finite and within the effort limits.
    """

    def __init__(self, control_model, config, q_rest, initial_pose9, initial_stiffness):
        super().__init__()
        self._model = control_model
        self._period = float(config.period)
        self._zeta = float(config.damping_ratio)
        self._k_min = np.array([config.min_translational_stiffness] * 3
                               + [config.min_rotational_stiffness] * 3)
        self._k_max = np.array([config.max_translational_stiffness] * 3
                               + [config.max_rotational_stiffness] * 3)
        self._k_rate = config.stiffness_rate_limit * self._k_max * self._period
        self._f_max = float(config.max_force)
        self._t_max = float(config.max_torque)
        self._kn = float(config.nullspace_stiffness)
        self._dn = float(config.nullspace_damping)
        self._tau_max = np.asarray(control_model.effort_limits, dtype=float)
        self._q_rest = np.asarray(q_rest, dtype=float)

        self.target_input = self.DeclareVectorInputPort("target_pose", 9)
        self.stiffness_input = self.DeclareVectorInputPort("stiffness", 6)
        self.state_input = self.DeclareVectorInputPort("state", 12)

        initial_stiffness = np.clip(np.asarray(initial_stiffness, float), self._k_min, self._k_max)
        # Discrete state groups: last valid target (9), applied stiffness (6), event counts (5),
        # actuation (6), commanded wrench (6).
        self._target_index = self.DeclareDiscreteState(np.asarray(initial_pose9, dtype=float))
        self._k_index = self.DeclareDiscreteState(initial_stiffness)
        self._events_index = self.DeclareDiscreteState(np.zeros(len(EVENT_NAMES)))
        self._tau_index = self.DeclareDiscreteState(np.zeros(6))
        self._wrench_index = self.DeclareDiscreteState(np.zeros(6))
        self.DeclarePeriodicDiscreteUpdateEvent(self._period, 0.0, self.Update)
        self.DeclareInitializationDiscreteUpdateEvent(self.Update)

        self.actuation_output = self.DeclareStateOutputPort("actuation", self._tau_index)
        self.events_output = self.DeclareStateOutputPort("events", self._events_index)
        self.stiffness_output = self.DeclareStateOutputPort("stiffness_applied", self._k_index)
        self.wrench_output = self.DeclareStateOutputPort("commanded_wrench", self._wrench_index)

    def Update(self, context, discrete_state):
        events = context.get_discrete_state(self._events_index).get_value().copy()
        target = context.get_discrete_state(self._target_index).get_value().copy()
        k_prev = context.get_discrete_state(self._k_index).get_value().copy()

        new_target = self.target_input.Eval(context)
        if np.all(np.isfinite(new_target)) and np.linalg.norm(new_target[3:6]) > 1e-6 \
                and np.linalg.norm(new_target[6:9]) > 1e-6:
            target = np.array(new_target)
        else:
            events[0] += 1
        k_cmd = self.stiffness_input.Eval(context)
        if np.all(np.isfinite(k_cmd)):
            k_clamped = np.clip(k_cmd, self._k_min, self._k_max)
            if np.any(k_clamped != k_cmd):
                events[2] += 1
        else:
            events[1] += 1
            k_clamped = k_prev
        k = k_prev + np.clip(k_clamped - k_prev, -self._k_rate, self._k_rate)

        x = self.state_input.Eval(context)
        q, v = x[:6], x[6:]
        tau, wrench, saturated = self.compute_torque(q, v, vector9_to_pose(target), k)
        if saturated:
            events[3] += 1
        tau_clamped = np.clip(tau, -self._tau_max, self._tau_max)
        if np.any(tau_clamped != tau):
            events[4] += 1
        if not np.all(np.isfinite(tau_clamped)):  # never hand a NaN to the plant
            tau_clamped = np.clip(np.nan_to_num(self._model.gravity_torques(q)),
                                  -self._tau_max, self._tau_max)
        discrete_state.set_value(self._target_index, target)
        discrete_state.set_value(self._k_index, k)
        discrete_state.set_value(self._events_index, events)
        discrete_state.set_value(self._tau_index, tau_clamped)
        discrete_state.set_value(self._wrench_index, wrench)

    def compute_torque(self, q, v, X_WT_desired: RigidTransform, k: np.ndarray):
        """The control law above for one state; returns (tau, commanded wrench [f; t], saturated)."""
        model = self._model
        X_WT = model.tcp_pose(q)
        J = model.tcp_jacobian(q)  # rows [angular; linear]
        M = model.mass_matrix(q)
        g = model.gravity_torques(q)
        err = pose_error(X_WT, X_WT_desired)  # [rotation; translation]
        twist = J @ v
        k_al = np.concatenate([k[3:], k[:3]])  # stiffness in [angular; linear] order
        M_inv_Jt = np.linalg.solve(M, J.T)
        Lambda = np.linalg.pinv(J @ M_inv_Jt, rcond=1e-4)
        d = 2.0 * self._zeta * np.sqrt(k_al * np.clip(np.diag(Lambda), 1e-6, 1e3))
        F = k_al * err - d * twist  # [torque; force]
        force, torque = F[3:], F[:3]
        saturated = False
        fn, tn = np.linalg.norm(force), np.linalg.norm(torque)
        if fn > self._f_max:
            force *= self._f_max / fn
            saturated = True
        if tn > self._t_max:
            torque *= self._t_max / tn
            saturated = True
        F = np.concatenate([torque, force])
        J_bar = M_inv_Jt @ Lambda
        N = np.eye(6) - J.T @ J_bar.T
        tau = J.T @ F + g + N @ (self._kn * (self._q_rest - q) - self._dn * v)
        return tau, np.concatenate([force, torque]), saturated

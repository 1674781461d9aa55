"""Stiffness-scheduled Cartesian impedance controller of one UR5e arm."""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import LeafSystem

from dipcom_drake.kinematics import rotation_log
from dipcom_drake.layout import (
    POSE_DIM, POSITION, ROT6D, ROT6D_COLUMN_1, ROT6D_COLUMN_2, STIFFNESS_DIM, r6_to_matrix,
)

# Indices of the event counters on the `events` output.
EVENT_NAMES = ("rejected_target", "rejected_stiffness", "stiffness_clamped", "wrench_saturated",
               "torque_clamped")
(_REJECTED_TARGET, _REJECTED_STIFFNESS, _STIFFNESS_CLAMPED, _WRENCH_SATURATED,
 _TORQUE_CLAMPED) = range(len(EVENT_NAMES))
_SIZES = (("target", POSE_DIM), ("stiffness", STIFFNESS_DIM), ("events", len(EVENT_NAMES)),
          ("tau", 6), ("wrench", 6), ("lambda", 6), ("step", 1), ("target_twist", 6))
_SLICES = {}
_offset = 0
for _name, _n in _SIZES:
    _SLICES[_name] = slice(_offset, _offset + _n)
    _offset += _n
_STATE_SIZE = _offset
_TARGET, _STIFFNESS, _EVENTS, _TAU, _WRENCH, _LAMBDA, _TWIST = (
    _SLICES[k] for k in ("target", "stiffness", "events", "tau", "wrench", "lambda",
                         "target_twist"))
_STEP = _SLICES["step"].start
# [angular; linear] order of a [linear; angular] 6-vector.
_ANGULAR_FIRST = np.array([3, 4, 5, 0, 1, 2])
# Time constant of the low-pass filter on the target's twist V_d ("error" damping) [s].
TARGET_TWIST_TIME_CONSTANT = 0.05


def plant_step_schedule(period: float, plant_time_step: float | None,
                        what: str) -> tuple[float, float]:
    """(update period, offset) of a system updating every `period` s in front of a plant that
    steps every `plant_time_step` s (a multiple of it; `what` names the period in the error).

    The plant reads its inputs only at its own steps and its state changes only there: of the
    updates between two plant steps only the last one reaches it (computed from the newest
    state, with the newest target). So only that one runs: period = the plant step, offset =
    one `period` less. Without a plant step (or one not longer): (period, 0)."""
    period = float(period)
    if plant_time_step is None or plant_time_step <= period * (1 + 1e-9):
        return period, 0.0
    steps = plant_time_step / period
    if abs(steps - round(steps)) > 1e-6:
        raise ValueError(f"plant time step {plant_time_step} is not a multiple of the "
                         f"{what} {period}")
    return float(plant_time_step), plant_time_step - period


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
    result is held until the next update (as on hardware). With ``plant_time_step`` longer
    than the period (a multiple of it), only the update just before each plant step runs
    (period = the plant step, offset = one control period less): the others would see the
    same plant state and their output would never reach the plant. The physics is that of the
    1 kHz controller; the rates and the V_d filter use the actual update period.

        e   = [ p_d - p ;  log(R_d R^T) ]             pose error, world axes   (6)
        V   = J v                                       tcp twist, [v ; w]        (6)
        F   = sat( K e - D (V - V_d) )                  commanded tcp wrench      (6)
        tau = J^T F + g(q) + (I - J^T Jbar^T) (Kn (q_rest - q) - Dn v)
        tau = clamp(tau, -tau_max, tau_max)

    * K = diag(stiffness): [kx ky kz] in N/m and [krx kry krz] in N m/rad, along WORLD axes.
    * D is derived from K so any K stays well damped: with the task-space inertia
      Lambda = (J M^-1 J^T)^-1, D_ii = 2 zeta sqrt(K_ii Lambda_ii) (the diagonal rule), with
      ``damping_ratio`` zeta (1 = critical). Lambda changes slowly with q; it is refreshed every
      ``inertia_refresh_steps`` control steps (and kept in the state in between).
    * Stiffness is clamped to the scenario bounds (``stiffness_clamped`` counts clamped inputs)
      and rate limited (``stiffness_rate_limit`` x max stiffness per second), so a mode switch of
      the demonstrators ramps in tens of milliseconds instead of jumping.
    * V_d, the target's twist, depends on ``damping_reference``: "twist" (the default) damps
      the tcp's own motion, V_d = 0; "error" damps only the deviation from a moving target:
      V_d is the change of the (interpolated) target over the last control period, clipped to
      ``max_target_speed`` / ``max_target_angular_speed`` (0 on a step whose target was
      rejected), then low-passed (first order, time constant
      ``controller.target_twist_time_constant`` of the scenario, default 50 ms; the constructor
      argument overrides it; kept in the state). The filter passes
      a steady motion (a circle at 1 Hz keeps 95 % of its speed) and damps action-to-action
      jitter: a target that jumps back and forth every 33 ms action step moves its raw
      finite difference by the full jump speed, and a learned policy's jitter then reaches
      the arm as a damping force D V_d. It applies to every action source (interpolated
      actions, the safety layer's output). At rest both laws are the same.
    * F is saturated to ``max_force`` / ``max_torque`` by norm (``wrench_saturated`` counts).
    * g(q) is the gravity torque of the arm, gripper and held payload from the arm's control model.
    * Jbar = M^-1 J^T Lambda; the posture term acts only in the null space (empty for a 6-joint
      arm away from singularities) and pulls toward ``q_rest``; it is applied on the steps that
      refresh Lambda.
    * A non-finite target or stiffness is rejected: the controller keeps its last valid value and
      counts the event. Output torques are always finite and within the effort limits.
    """

    def __init__(self, control_model, config, q_rest, initial_pose9, initial_stiffness,
                 target_twist_time_constant: float | None = None,
                 plant_time_step: float | None = None):
        super().__init__()
        self._model = control_model
        self._period, offset = plant_step_schedule(config.period, plant_time_step,
                                                   "control period")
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
        self._refresh_steps = max(1, int(config.inertia_refresh_steps))
        self._track_target = config.damping_reference == "error"
        self._v_max = float(config.max_target_speed)
        self._w_max = float(config.max_target_angular_speed)
        if target_twist_time_constant is None:  # the scenario's value (older configs: default)
            target_twist_time_constant = getattr(config, "target_twist_time_constant",
                                                 TARGET_TWIST_TIME_CONSTANT)
        tc = float(target_twist_time_constant)
        if not tc >= 0.0:
            raise ValueError(f"target_twist_time_constant must be >= 0, got {tc}")
        # Discrete first-order low-pass: V_d += alpha (raw - V_d) every period.
        self._twist_alpha = self._period / (tc + self._period)
        self._k_min_max = (self._k_min, self._k_max)

        self.target_input = self.DeclareVectorInputPort("target_pose", 9)
        self.stiffness_input = self.DeclareVectorInputPort("stiffness", 6)
        self.state_input = self.DeclareVectorInputPort("state", 12)

        initial_stiffness = np.clip(np.asarray(initial_stiffness, float), self._k_min, self._k_max)
        # One discrete state vector (one read and one write per step), laid out as _SLICES:
        # last valid target, applied stiffness, event counts, actuation, commanded wrench,
        # diagonal of the task-space inertia (refreshed every `inertia_refresh_steps`), step.
        x0 = np.zeros(_STATE_SIZE)
        x0[_SLICES["target"]] = initial_pose9
        x0[_SLICES["stiffness"]] = initial_stiffness
        x0[_SLICES["lambda"]] = -1.0  # not computed yet
        self.DeclareDiscreteState(x0)
        self.DeclarePeriodicDiscreteUpdateEvent(self._period, offset, self.Update)
        self.DeclareInitializationDiscreteUpdateEvent(self.Update)

        self.actuation_output = self._declare_state_slice_output("actuation", "tau")
        self.events_output = self._declare_state_slice_output("events", "events")
        self.stiffness_output = self._declare_state_slice_output("stiffness_applied", "stiffness")
        self.wrench_output = self._declare_state_slice_output("commanded_wrench", "wrench")

    def _declare_state_slice_output(self, name, key):
        sl = _SLICES[key]

        def calc(context, output):
            output.SetFromVector(context.get_discrete_state_vector().value()[sl])

        return self.DeclareVectorOutputPort(name, sl.stop - sl.start, calc,
                                            prerequisites_of_calc={self.xd_ticket()})

    def Update(self, context, discrete_state):
        x = context.get_discrete_state_vector().value().copy()
        events = x[_EVENTS]
        k_prev = x[_STIFFNESS].copy()
        first_step = x[_STEP] == 0

        new_target = self.target_input.Eval(context)
        raw_twist = None  # the target's clipped finite difference ("error" damping)
        column_1, column_2 = new_target[ROT6D_COLUMN_1], new_target[ROT6D_COLUMN_2]
        if np.isfinite(new_target).all() and column_1 @ column_1 > 1e-12 \
                and column_2 @ column_2 > 1e-12:
            if self._track_target and not first_step:
                raw_twist = self.target_twist(x[_TARGET], new_target)
            x[_TARGET] = new_target
        else:
            events[_REJECTED_TARGET] += 1
        target = x[_TARGET]
        k_cmd = self.stiffness_input.Eval(context)
        if np.isfinite(k_cmd).all():
            k_clamped = np.minimum(np.maximum(k_cmd, self._k_min), self._k_max)
            if (k_clamped != k_cmd).any():
                events[_STIFFNESS_CLAMPED] += 1
        else:
            events[_REJECTED_STIFFNESS] += 1
            k_clamped = k_prev
        k = k_prev + np.minimum(np.maximum(k_clamped - k_prev, -self._k_rate), self._k_rate)
        x[_STIFFNESS] = k

        target_twist = None
        if self._track_target:
            vd = x[_TWIST]
            vd += self._twist_alpha * ((0.0 if raw_twist is None else raw_twist) - vd)
            target_twist = vd

        state = self.state_input.Eval(context)
        q, v = state[:6], state[6:]
        refresh = x[_STEP] % self._refresh_steps == 0 or x[_LAMBDA.start] < 0
        tau, wrench, saturated, lambda_diag = self.compute_torque(
            q, v, target, k, None if refresh else x[_LAMBDA], target_twist=target_twist)
        x[_LAMBDA] = lambda_diag
        if saturated:
            events[_WRENCH_SATURATED] += 1
        tau_clamped = np.minimum(np.maximum(tau, -self._tau_max), self._tau_max)
        if (tau_clamped != tau).any():
            events[_TORQUE_CLAMPED] += 1
        if not np.isfinite(tau_clamped).all():  # never hand a NaN to the plant
            tau_clamped = np.clip(np.nan_to_num(self._model.gravity_torques(q)),
                                  -self._tau_max, self._tau_max)
        x[_TAU] = tau_clamped
        x[_WRENCH] = wrench
        x[_STEP] += 1
        discrete_state.get_mutable_vector().SetFromVector(x)

    def target_twist(self, previous9: np.ndarray, target9: np.ndarray, R_d=None) -> np.ndarray:
        """V_d = [w_d; v_d] of a target that moved from `previous9` to `target9` in one control
        period, world axes, clipped by norm to the maximum target speeds (before the low-pass
        filter of the control law). `R_d`: the rotation matrix of `target9` when the caller
        has it."""
        if R_d is None:
            R_d = r6_to_matrix(target9[ROT6D])
        w = rotation_log(R_d @ r6_to_matrix(previous9[ROT6D]).T)
        w = w / self._period
        v = (target9[POSITION] - previous9[POSITION]) / self._period
        for vec, limit in ((w, self._w_max), (v, self._v_max)):
            n = math.sqrt(vec @ vec)
            if n > limit:
                vec *= limit / n
        return np.concatenate((w, v))

    def compute_torque(self, q, v, target9: np.ndarray, k: np.ndarray, lambda_diag=None,
                       previous_target9=None, target_twist=None):
        """The control law above for one state. V_d is `target_twist` ([w; v], used as given)
        or, if None, the unfiltered step `previous_target9` -> `target9` (both None: V_d = 0).

        `lambda_diag` is the cached diagonal of the task-space inertia; None recomputes it (and
        then applies the null-space posture term, which needs the full inertia).
        Returns (tau, commanded wrench [f; t], saturated, lambda_diag)."""
        R, p, J, M, g = self._model.dynamics(q, with_mass_matrix=lambda_diag is None)
        R_d = r6_to_matrix(target9[ROT6D])
        err = np.empty(6)  # [angular; linear]
        err[:3] = rotation_log(R_d @ R.T)
        err[3:] = target9[POSITION] - p
        twist = J @ v
        if target_twist is not None:
            twist -= target_twist
        elif previous_target9 is not None:
            twist -= self.target_twist(previous_target9, target9, R_d)
        k_al = k[_ANGULAR_FIRST]  # stiffness in [angular; linear] order
        Lambda = None
        if lambda_diag is None:
            M_inv_Jt = np.linalg.solve(M, J.T)
            A = J @ M_inv_Jt
            try:
                Lambda = np.linalg.inv(A)
            except np.linalg.LinAlgError:
                Lambda = np.linalg.pinv(A, rcond=1e-4)
            lambda_diag = np.clip(np.diag(Lambda), 1e-6, 1e3)
        d = 2.0 * self._zeta * np.sqrt(k_al * lambda_diag)
        F = k_al * err - d * twist  # [torque; force]
        saturated = False
        fn = math.sqrt(F[3:] @ F[3:])
        tn = math.sqrt(F[:3] @ F[:3])
        if fn > self._f_max:
            F[3:] *= self._f_max / fn
            saturated = True
        if tn > self._t_max:
            F[:3] *= self._t_max / tn
            saturated = True
        tau = J.T @ F + g
        if Lambda is not None and (self._kn > 0.0 or self._dn > 0.0):
            N = np.eye(6) - J.T @ (M_inv_Jt @ Lambda).T
            tau += N @ (self._kn * (self._q_rest - q) - self._dn * v)
        return tau, F[_ANGULAR_FIRST], saturated, lambda_diag

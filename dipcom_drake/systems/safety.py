"""The safety layer: bounds on what reaches the impedance controllers.

``SafetyLayer`` sits between the action interpolator (or anything producing the 16-D action
of every active arm) and the Cartesian impedance controllers:

```
 ActionInterpolator ─► SafetyLayer ─► CartesianImpedanceController (per active arm) ─► station
                          ▲   ▲   ▲
   station: <arm>.state_estimated, <arm>.pose_measured, <arm>.wrench_measured
```

``safety_config_for(scenario, task_workspace)`` gives the layer's :class:`SafetyConfig` (the
scenario's ``safety`` settings, workspace boxes from the task's ``Task.workspace``, handed in by
the cell's builder, placed in the scenario's geometry, stiffness bounds from its controller);
``add_safety_layer`` adds the layer to a builder and connects its measured inputs to the
station.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem, ValueProducer

from dipcom_drake.config_checks import check_fields
from dipcom_drake.kinematics import rotation_exp, rotation_log
from dipcom_drake.scenario import ControllerConfig, SafetySettings
from dipcom_drake.systems.impedance_controller import plant_step_schedule
from dipcom_drake.layout import (
    ACTION_DIM_PER_ARM, ACTION_TARGETS, FORCE, GRIPPER, POSE_DIM, POSITION, ROT6D, STIFFNESS,
    WRENCH_DIM_PER_ARM, arm_slice, is_orthonormal_r6, matrix_to_r6, robust_r6_to_matrix,
)

# Indices of the event counters on the `events` outputs. Each counts UPDATE PERIODS (in a cell
# the plant step, see SafetyLayer) in which the layer did that (summed over arms on `events`,
# per arm on `<arm>.events`).
EVENT_NAMES = (
    "non_finite_action",       # action not finite: the arm's last safe action was used instead
    "invalid_rotation",        # 6-D rotation degenerate (zero or parallel columns): last safe used
    "invalid_measurement",     # measured state, pose or wrench not finite, or joints or tcp far
                               # outside what the arm can reach: last safe output held
    "stiffness_clamped",       # a stiffness entry outside the bounds was clamped
    "gripper_clamped",         # gripper width outside its range was clamped
    "contact_force_limit",     # measured force over the limit: back-off (stiffness down, target
                               # toward the measured pose)
    "joint_limit_margin",      # a joint within the margin of a limit: target pulled back
    "workspace_clamped",       # target position outside the workspace box was clamped
    "position_rate_limited",   # target position step limited
    "rotation_rate_limited",   # target rotation step limited
    "approach_speed_limited",  # in free air, the target's descent limited to max_approach_speed
)
(_NON_FINITE_ACTION, _INVALID_ROTATION, _INVALID_MEASUREMENT, _STIFFNESS_CLAMPED,
 _GRIPPER_CLAMPED, _CONTACT_FORCE_LIMIT, _JOINT_LIMIT_MARGIN, _WORKSPACE_CLAMPED,
 _POSITION_RATE_LIMITED, _ROTATION_RATE_LIMITED, _APPROACH_SPEED_LIMITED) = range(len(EVENT_NAMES))

# Every target position is first clamped to this cube [m] (finite arithmetic for garbage input).
GLOBAL_POSITION_BOUND = 1e3
# A measured joint position beyond its limit by more than this [rad] is a broken reading.
JOINT_READING_TOLERANCE = 0.1
# Gripper opening range of the parallel gripper [m] (scenario.ArmConfig.initial_gripper_width).
GRIPPER_WIDTH_RANGE = (0.0, 0.085)


@dataclass
class WorkspaceBox:
    # Lower corner [x, y, z] of the allowed target tcp positions, world frame [m].
    lower: list[float] = field(default_factory=lambda: [-math.inf] * 3)
    # Upper corner [x, y, z] [m].
    upper: list[float] = field(default_factory=lambda: [math.inf] * 3)

    def __post_init__(self):
        if len(self.lower) != 3 or len(self.upper) != 3:
            raise ValueError(f"WorkspaceBox needs 3 lower and 3 upper values, got "
                             f"{self.lower} / {self.upper}")
        for lo, hi in zip(self.lower, self.upper):
            if math.isnan(lo) or math.isnan(hi) or lo > hi:
                raise ValueError(f"WorkspaceBox lower {self.lower} must be <= upper {self.upper}")

    def contains(self, p) -> bool:
        p = np.asarray(p, dtype=float)
        return bool(np.all(p >= np.asarray(self.lower)) and np.all(p <= np.asarray(self.upper)))


@dataclass
class SafetyConfig:
    # Allowed target tcp positions per arm {arm name: WorkspaceBox}; an arm without a box is
    # unbounded in position (every other bound still holds).
    workspace: dict[str, WorkspaceBox] = field(default_factory=dict)
    # Largest target tcp speed [m/s]: the target position moves at most this far per period.
    # (Twice the scripted demonstrators' largest move: the grinding expert puts its target back
    # onto the pestle, up to 8 cm, within one 30 Hz action step before lifting.) Every default
    # here is the scenario's (SafetySettings, ControllerConfig), written once there.
    max_target_speed: float = SafetySettings.max_target_speed
    # Largest target angular speed [rad/s]: the target rotation turns at most this per period.
    max_target_angular_speed: float = SafetySettings.max_target_angular_speed
    # Stiffness bounds, translational [N/m] and rotational [N m/rad] (the controller's bounds;
    # safety_config_for copies them from scenario.controller).
    min_translational_stiffness: float = ControllerConfig.min_translational_stiffness
    max_translational_stiffness: float = ControllerConfig.max_translational_stiffness
    min_rotational_stiffness: float = ControllerConfig.min_rotational_stiffness
    max_rotational_stiffness: float = ControllerConfig.max_rotational_stiffness
    # Joint-limit margin [rad]: a joint closer than this to a limit is not moved further toward
    # it; the target is pulled back to the margin (a damped least-squares joint-space step).
    joint_limit_margin: float = SafetySettings.joint_limit_margin
    # Measured wrist force norm [N] above which the layer backs off; inf disables the limit. (The
    # controller saturates its commanded force at 60 N; the demonstrators' contact transients
    # reach about 60 N.)
    max_contact_force: float = SafetySettings.max_contact_force
    # Stiffness during a back-off [N/m], [N m/rad]: each entry is min(commanded, this).
    backoff_translational_stiffness: float = ControllerConfig.min_translational_stiffness
    backoff_rotational_stiffness: float = ControllerConfig.min_rotational_stiffness
    # A back-off lasts this long after the last reading over the limit [s].
    backoff_duration: float = SafetySettings.backoff_duration
    # Largest downward (world -z) target speed [m/s] while the measured force norm is below
    # approach_contact_force: in free air the target descends at most this fast, so the tool
    # lands at about this speed whatever the policy commands; inf: no limit. (The scripted
    # eraser demonstrator lands at 4-5 mm/s, benchmarks/protocol/2026-12-25_eraser-varied-failures.)
    max_approach_speed: float = SafetySettings.max_approach_speed
    # Force norm [N] at which the tool counts as touching and the approach limit lets go.
    # (The raw wrist reading: an untared bias above this leaves the limit off.)
    approach_contact_force: float = SafetySettings.approach_contact_force
    # Update period [s]: the controller's period (safety_config_for copies it).
    period: float = ControllerConfig.period

    def __post_init__(self):
        def positive(value) -> bool:
            return isinstance(value, (int, float)) and value > 0 and not math.isnan(value)

        check_fields(self, positive, "> 0", names=(
            "max_target_speed", "max_target_angular_speed", "period",
            "min_translational_stiffness", "min_rotational_stiffness", "max_contact_force",
            "backoff_translational_stiffness", "backoff_rotational_stiffness",
            "max_approach_speed", "approach_contact_force"))
        check_fields(self, math.isfinite, "finite", show_value=False,
                     names=("max_target_speed", "max_target_angular_speed", "period",
                            "approach_contact_force"))
        if not (self.min_translational_stiffness <= self.max_translational_stiffness
                and self.min_rotational_stiffness <= self.max_rotational_stiffness):
            raise ValueError("SafetyConfig: min stiffness must be <= max stiffness")
        if not (0.0 <= self.joint_limit_margin < math.pi):
            raise ValueError(f"SafetyConfig.joint_limit_margin must be in [0, pi), got "
                             f"{self.joint_limit_margin}")
        if not (0.0 <= self.backoff_duration < math.inf):
            raise ValueError(f"SafetyConfig.backoff_duration must be >= 0 and finite, got "
                             f"{self.backoff_duration}")
        self.workspace = {name: box if isinstance(box, WorkspaceBox) else WorkspaceBox(**box)
                          for name, box in self.workspace.items()}

    @property
    def stiffness_lower(self) -> np.ndarray:
        return np.array([self.min_translational_stiffness] * 3 + [self.min_rotational_stiffness] * 3)

    @property
    def stiffness_upper(self) -> np.ndarray:
        return np.array([self.max_translational_stiffness] * 3 + [self.max_rotational_stiffness] * 3)

    @property
    def backoff_stiffness(self) -> np.ndarray:
        k = np.array([self.backoff_translational_stiffness] * 3
                     + [self.backoff_rotational_stiffness] * 3)
        return np.clip(k, self.stiffness_lower, self.stiffness_upper)

    def box(self, arm: str) -> tuple[np.ndarray, np.ndarray]:
        b = self.workspace.get(arm, WorkspaceBox())
        return np.asarray(b.lower, dtype=float), np.asarray(b.upper, dtype=float)


# ------------------------------------------------------------------------------------------------
# Per-task workspace boxes.


def workspace_boxes_for(scenario, task_workspace) -> dict[str, WorkspaceBox]:
    """Boxes of the active arms' target tcp positions for the scenario's task: the offsets of
    `task_workspace` (its ``Task.workspace``, {arm: (anchor, lower, upper)}: see
    dipcom_drake.tasks.base) added to the anchors of this scenario (anchor "start": the arm's
    initial tcp position, else the object of that name).

    The box bounds the TARGET, which a soft press puts below the contact surface by F/K
    (grinding at 300 N/m and 20 N: 7 cm), so its floor is below the surfaces. The tasks' boxes
    cover every target of the scripted demonstrators (grinding down to z = 0.05, eraser to
    0.006, peg r1 to 0.23) with at least 4 cm to spare (tests/test_safety.py checks the start
    poses and these numbers; the contact-force limit, not the box, bounds how hard a tool
    presses)."""
    boxes = {}
    active = {a.name: a for a in scenario.arms if a.active}
    for arm, (anchor, lower, upper) in task_workspace.items():
        if arm not in active:
            continue
        if anchor == "start":
            origin = np.asarray(active[arm].initial_tcp_position, dtype=float)
        else:
            origin = np.asarray(scenario.objects[anchor].position, dtype=float)
        lo = origin + np.asarray(lower)
        hi = origin + np.asarray(upper)
        boxes[arm] = WorkspaceBox(lower=[float(v) for v in lo], upper=[float(v) for v in hi])
    return boxes


def safety_config_for(scenario, task_workspace, **overrides) -> SafetyConfig:
    """The SafetyConfig of a scenario: its ``safety`` settings (speeds, joint margin, contact
    force limit and back-off), the workspace boxes of its task's `task_workspace`
    (``TASKS[scenario.task].workspace``, see :func:`workspace_boxes_for`), and its controller's
    stiffness bounds and period; ``overrides`` replace fields (e.g. ``max_contact_force=40.0``)."""
    c = scenario.controller
    settings = {name: getattr(scenario.safety, name)
                for name in ("max_target_speed", "max_target_angular_speed", "joint_limit_margin",
                             "max_contact_force", "backoff_duration", "max_approach_speed",
                             "approach_contact_force")}
    fields = dict(workspace=workspace_boxes_for(scenario, task_workspace), period=c.period,
                  **settings,
                  min_translational_stiffness=c.min_translational_stiffness,
                  max_translational_stiffness=c.max_translational_stiffness,
                  min_rotational_stiffness=c.min_rotational_stiffness,
                  max_rotational_stiffness=c.max_rotational_stiffness,
                  backoff_translational_stiffness=c.min_translational_stiffness,
                  backoff_rotational_stiffness=c.min_rotational_stiffness)
    names = {f.name for f in dataclasses.fields(SafetyConfig)}
    unknown = sorted(set(overrides) - names)
    if unknown:
        raise ValueError(f"unknown SafetyConfig fields {unknown}; fields are {sorted(names)}")
    fields.update(overrides)
    return SafetyConfig(**fields)


# ------------------------------------------------------------------------------------------------
# Small robust functions (inputs may be garbage).


def _all_finite(x) -> bool:
    return bool(np.isfinite(x).all())


class SafetyLayer(LeafSystem):
    """Keeps the targets of every active arm inside safe bounds, at the control rate.

    ```
                                ┌─────────────┐
            action (16 n) ─────►│             ├─► <arm>.target_pose   (9)  ┐
    <arm>.state_estimated (12) ►│             ├─► <arm>.gripper_width (1)  ├ per active arm
    <arm>.pose_measured    (9) ►│ SafetyLayer ├─► <arm>.stiffness     (6)  ┘
    <arm>.wrench_measured  (6) ►│             ├─► action (16 n)  the safe action
                                │             ├─► events (11)    counters, summed over arms
                                └─────────────┘─► <arm>.events (11)
    ```

    The target pose and stiffness outputs are a direct-feedthrough function of the inputs and of
    the state (the last safe action, the event counters and the back-off timers), so the layer
    adds no delay to the controllers; a periodic discrete update every ``config.period`` stores
    what was output (and the counters). With ``plant_time_step`` longer than the period (a
    multiple of it), the layer updates as the controllers do: once per plant step, at the
    controllers' update just before it (period = the plant step, offset = one control period
    less; the updates in between reach no controller), and the rate limits and back-off timer
    use that period (the same limits per second). The gripper-width outputs are the stored
    safe width of the last update: the plant's finger controllers read them at the plant step,
    one control period after that update, as a gripper command streamed at the control rate
    (and the plant's read then costs no second evaluation of the law). Per arm, in this order:

    1. A non-finite action (or a degenerate 6-D rotation) is replaced by the arm's last safe
       action. The rotation is re-orthonormalized.
    2. Stiffness is clamped to the bounds; the gripper width to [0, 0.085] m.
    3. Contact-force limit: while the measured force norm exceeds ``max_contact_force`` (and for
       ``backoff_duration`` after), stiffness is at most the back-off stiffness and the target is
       the measured tcp pose (the elastic force goes to zero).
    4. The target position is clamped to the arm's workspace box.
    5. Joint-limit margin: if a measured joint is within ``joint_limit_margin`` of a limit, the
       target's joint-space step (damped least squares from the measured pose) may not move it
       further toward the limit and is pulled back to the margin (then clamped to the box again).
    6. Rate limit: the target moves at most ``max_target_speed * period`` and turns at most
       ``max_target_angular_speed * period`` from the last safe target.
    7. Approach limit: while the measured force norm is below ``approach_contact_force`` (and
       no back-off runs), the target descends (world -z) at most ``max_approach_speed * period``
       below the last safe target. It never raises a target: off by default (inf).

    An invalid measurement (state, pose or wrench not finite, a joint beyond its limit by more
    than 0.1 rad, a tcp beyond 1 km, a measured rotation that is not orthonormal) holds the
    arm's last safe action. Every
    output is finite, in bounds and a valid rotation, whatever the inputs. The initial action
    is clamped into the bounds (so the first output already is).
    """

    def __init__(self, arm_names, control_models: dict, config: SafetyConfig,
                 initial_action: np.ndarray, plant_time_step: float | None = None):
        super().__init__()
        self._arms = list(arm_names)
        self._n = len(self._arms)
        self._config = config
        # (As the controllers: only the update just before each plant step, the one they read.)
        self._period, offset = plant_step_schedule(config.period, plant_time_step,
                                                   "safety period")
        self._k_lo, self._k_hi = config.stiffness_lower, config.stiffness_upper
        self._k_backoff = config.backoff_stiffness
        self._boxes = [config.box(a) for a in self._arms]
        self._models = [control_models[a] for a in self._arms]
        self._q_lo = [np.asarray(m.q_lower, float) + config.joint_limit_margin for m in self._models]
        self._q_hi = [np.asarray(m.q_upper, float) - config.joint_limit_margin for m in self._models]
        # Measured joint positions beyond the limits by more than this are broken readings.
        self._q_valid_lo = [np.asarray(m.q_lower, float) - JOINT_READING_TOLERANCE
                            for m in self._models]
        self._q_valid_hi = [np.asarray(m.q_upper, float) + JOINT_READING_TOLERANCE
                            for m in self._models]
        # (The same bounds as lists, for the scalar arithmetic of safe_arm_action.)
        self._k_lo_l, self._k_hi_l = self._k_lo.tolist(), self._k_hi.tolist()
        self._k_backoff_l = np.asarray(self._k_backoff, float).tolist()
        self._boxes_l = [(lo.tolist(), hi.tolist()) for lo, hi in self._boxes]
        self._q_lo_l = [x.tolist() for x in self._q_lo]
        self._q_hi_l = [x.tolist() for x in self._q_hi]
        self._q_valid_lo_l = [x.tolist() for x in self._q_valid_lo]
        self._q_valid_hi_l = [x.tolist() for x in self._q_valid_hi]
        self._max_step = config.max_target_speed * self._period
        self._max_turn = config.max_target_angular_speed * self._period
        self._cos_max_turn = math.cos(min(self._max_turn, math.pi)) + 1e-12
        self._f_max = float(config.max_contact_force)
        self._max_descent = config.max_approach_speed * self._period  # inf: no limit
        self._f_touch = float(config.approach_contact_force)
        n_events = len(EVENT_NAMES)
        size = ACTION_DIM_PER_ARM * self._n

        a0 = np.asarray(initial_action, dtype=float)
        if a0.shape != (size,):
            raise ValueError(f"initial_action must have {size} values, got shape {a0.shape}")
        a0 = np.concatenate([self._clamp_initial(a0[arm_slice(i)], i) for i in range(self._n)])
        # One discrete state vector: last safe action (16 n), event counts (n x events),
        # remaining back-off time per arm [s].
        self._o_counts = size
        self._o_backoff = size + self._n * n_events
        x0 = np.zeros(self._o_backoff + self._n)
        x0[:size] = a0
        self.DeclareDiscreteState(x0)
        self.DeclarePeriodicDiscreteUpdateEvent(self._period, offset, self.Update)
        self.DeclareInitializationDiscreteUpdateEvent(self.Update)

        self.action_input = self.DeclareVectorInputPort("action", size)
        self.inputs = {}
        for arm in self._arms:
            for name, n in (("state_estimated", 12), ("pose_measured", POSE_DIM),
                            ("wrench_measured", WRENCH_DIM_PER_ARM)):
                key = f"{arm}.{name}"
                self.inputs[key] = self.DeclareVectorInputPort(key, n)

        self._cache = self.DeclareCacheEntry(
            "safe", ValueProducer(allocate=lambda: AbstractValue.Make((np.zeros(1),) * 3),
                                  calc=self.CalcSafe),
            prerequisites_of_calc={self.all_sources_ticket()})
        self.ports = {}
        for i, arm in enumerate(self._arms):
            o = arm_slice(i).start
            for name, part in ACTION_TARGETS.items():
                n = part.stop - part.start
                if name == "gripper_width":  # (the stored width: see the class comment)
                    self.ports[f"{arm}.{name}"] = self.DeclareVectorOutputPort(
                        f"{arm}.{name}", n, self._state_slice_calc(o + part.start, n),
                        prerequisites_of_calc={self.xd_ticket()})
                    continue
                self.ports[f"{arm}.{name}"] = self.DeclareVectorOutputPort(
                    f"{arm}.{name}", n, self._slice_calc(o + part.start, n),
                    prerequisites_of_calc={self._cache.ticket()})
        self.action_output = self.DeclareVectorOutputPort(
            "action", size, self._slice_calc(0, size), prerequisites_of_calc={self._cache.ticket()})
        self.events_output = self.DeclareVectorOutputPort(
            "events", n_events, self.CalcEvents, prerequisites_of_calc={self.xd_ticket()})
        self.arm_events_outputs = {
            arm: self.DeclareVectorOutputPort(f"{arm}.events", n_events, self._arm_events_calc(i),
                                              prerequisites_of_calc={self.xd_ticket()})
            for i, arm in enumerate(self._arms)}

    # -- ports ----------------------------------------------------------------------------------
    def _slice_calc(self, offset: int, n: int):
        def calc(context, output: BasicVector):
            output.SetFromVector(self._cache.Eval(context)[0][offset:offset + n])
        return calc

    def _state_slice_calc(self, offset: int, n: int):
        def calc(context, output: BasicVector):
            output.SetFromVector(context.get_discrete_state_vector().value()[offset:offset + n])
        return calc

    @property
    def update_period(self) -> float:
        """Seconds between the layer's updates (the plant step in a cell; see the class comment)."""
        return self._period

    def _counts(self, context) -> np.ndarray:
        x = context.get_discrete_state_vector().value()
        return x[self._o_counts:self._o_backoff].reshape(self._n, len(EVENT_NAMES))

    def CalcEvents(self, context, output: BasicVector):
        output.SetFromVector(self._counts(context).sum(axis=0))

    def _arm_events_calc(self, i: int):
        def calc(context, output: BasicVector):
            output.SetFromVector(self._counts(context)[i])
        return calc

    # -- the law -----------------------------------------------------------------------------------
    def Update(self, context, discrete_state):
        safe, flags, backoff = self._cache.Eval(context)
        x = context.get_discrete_state_vector().value().copy()
        size = self._o_counts
        x[:size] = safe
        x[self._o_counts:self._o_backoff] += flags.ravel()
        x[self._o_backoff:] = backoff
        discrete_state.get_mutable_vector().SetFromVector(x)

    def CalcSafe(self, context, value):
        x = context.get_discrete_state_vector().value()
        action = self.action_input.Eval(context)
        safe = np.empty(self._o_counts)
        flags = np.zeros((self._n, len(EVENT_NAMES)))
        backoff = np.array(x[self._o_backoff:])
        for i, arm in enumerate(self._arms):
            sl = arm_slice(i)
            state = self.inputs[f"{arm}.state_estimated"].Eval(context)
            pose = self.inputs[f"{arm}.pose_measured"].Eval(context)
            wrench = self.inputs[f"{arm}.wrench_measured"].Eval(context)
            safe[sl], backoff[i] = self.safe_arm_action(
                i, action[sl], x[sl], state, pose, wrench, backoff[i], flags[i])
        value.set_value((safe, flags, backoff))

    def _clamp_initial(self, a: np.ndarray, i: int) -> np.ndarray:
        out = np.array(a, dtype=float)
        R = robust_r6_to_matrix(out[ROT6D]) if np.all(np.isfinite(out)) else None
        if R is None:
            raise ValueError(f"initial action of {self._arms[i]} is not finite or its rotation "
                             "is degenerate")
        lo, hi = self._boxes[i]
        out[POSITION] = np.clip(out[POSITION], lo, hi)
        out[ROT6D] = matrix_to_r6(R)
        out[GRIPPER] = np.clip(out[GRIPPER], *GRIPPER_WIDTH_RANGE)
        out[STIFFNESS] = np.clip(out[STIFFNESS], self._k_lo, self._k_hi)
        return out

    def safe_arm_action(self, i: int, a, last, state, pose, wrench, backoff: float, flags):
        """One arm's safe action from its commanded action `a`, its last safe action `last` and
        its measurements; returns (safe action, remaining back-off time) and sets `flags`.

        (Scalar Python arithmetic on lists: at 1 kHz on 3- and 6-vectors numpy's per-call
        overhead was most of this layer's cost. The rare paths, a joint near its limit and a
        turn over the rate limit, use the numpy functions.)"""
        state_l = np.asarray(state, dtype=float).tolist()
        pose_l = np.asarray(pose, dtype=float).tolist()
        wrench_l = np.asarray(wrench, dtype=float).tolist()
        last = np.asarray(last)
        q = state_l[:6]
        q_lo_valid, q_hi_valid = self._q_valid_lo_l[i], self._q_valid_hi_l[i]
        isfinite = math.isfinite
        bound = GLOBAL_POSITION_BOUND
        if not (all(map(isfinite, state_l)) and all(map(isfinite, pose_l))
                and all(map(isfinite, wrench_l))) \
                or any(qj < lo for qj, lo in zip(q, q_lo_valid)) \
                or any(qj > hi for qj, hi in zip(q, q_hi_valid)) \
                or any(abs(x) > bound for x in pose_l[POSITION]) \
                or not is_orthonormal_r6(pose_l[ROT6D]):
            flags[_INVALID_MEASUREMENT] = 1
            return np.array(last), backoff
        # 1. Validity.
        R_last = robust_r6_to_matrix(last[ROT6D])  # always valid: outputs are orthonormal
        a_l = np.asarray(a, dtype=float).tolist()
        if not all(map(isfinite, a_l)):
            flags[_NON_FINITE_ACTION] = 1
            a_l = last.tolist()
        R_d = robust_r6_to_matrix(a_l[ROT6D])
        if R_d is None:
            flags[_INVALID_ROTATION] = 1
            a_l, R_d = last.tolist(), R_last
        # (Positions beyond GLOBAL_POSITION_BOUND are garbage; bounding them keeps the arithmetic
        # below finite for an arm without a workspace box.)
        p_d = [min(max(x, -bound), bound) for x in a_l[POSITION]]
        # 2. Stiffness and gripper bounds.
        k_cmd = a_l[STIFFNESS]
        k = [min(max(x, lo), hi) for x, lo, hi in zip(k_cmd, self._k_lo_l, self._k_hi_l)]
        if k != k_cmd:
            flags[_STIFFNESS_CLAMPED] = 1
        width = min(max(a_l[GRIPPER], GRIPPER_WIDTH_RANGE[0]), GRIPPER_WIDTH_RANGE[1])
        if width != a_l[GRIPPER]:
            flags[_GRIPPER_CLAMPED] = 1
        # 3. Contact-force limit with a hold time.
        p_meas = pose_l[POSITION]
        force = math.hypot(*wrench_l[FORCE])
        over = force > self._f_max
        if over:
            flags[_CONTACT_FORCE_LIMIT] = 1
            backoff = self._config.backoff_duration
        elif backoff > 0:
            backoff = max(0.0, backoff - self._period)
        R_meas = None  # (computed when needed)
        if over or backoff > 0:
            k = [min(x, kb) for x, kb in zip(k, self._k_backoff_l)]
            R_meas = robust_r6_to_matrix(pose_l[ROT6D])
            p_d, R_d = list(p_meas), R_meas
        # 4. Workspace box (also before the joint-limit step, which is linearized).
        lo, hi = self._boxes_l[i]
        clipped = [min(max(x, l_), h_) for x, l_, h_ in zip(p_d, lo, hi)]
        if clipped != p_d:
            flags[_WORKSPACE_CLAMPED] = 1
        p_d = clipped
        # 5. Joint-limit margin.
        q_lo, q_hi = self._q_lo_l[i], self._q_hi_l[i]
        if any(qj < l_ for qj, l_ in zip(q, q_lo)) or any(qj > h_ for qj, h_ in zip(q, q_hi)):
            if R_meas is None:
                R_meas = robust_r6_to_matrix(pose_l[ROT6D])
            p_new, R_d, changed = self._joint_limit_target(
                i, np.array(q), np.array(p_meas), R_meas, np.array(p_d), R_d)
            if changed:
                flags[_JOINT_LIMIT_MARGIN] = 1
                p_d = [min(max(x, l_), h_) for x, l_, h_ in zip(p_new.tolist(), lo, hi)]
        # 6. Rate limits against the last safe target.
        lx, ly, lz = last[POSITION].tolist()
        sx, sy, sz = p_d[0] - lx, p_d[1] - ly, p_d[2] - lz
        if math.sqrt(sx * sx + sy * sy + sz * sz) > self._max_step:
            # (The limited step in numpy, as before this path was made scalar.)
            step = np.array(p_d) - last[POSITION]
            dist = math.sqrt(step @ step)
            if dist > self._max_step:
                p_d = (last[POSITION] + step * (self._max_step / dist)).tolist()
                flags[_POSITION_RATE_LIMITED] = 1
        # (cos of the turn from the trace of R_d R_last^T; the log only when it is limited.)
        if 0.5 * (float((R_d * R_last).sum()) - 1.0) < self._cos_max_turn:
            w = rotation_log(R_d @ R_last.T)
            angle = math.sqrt(w @ w)
            if angle > self._max_turn:
                R_d = rotation_exp(w * (self._max_turn / angle)) @ R_last
                flags[_ROTATION_RATE_LIMITED] = 1
        # 7. Approach limit: in free air the target descends at most max_descent per period.
        if force < self._f_touch and not (over or backoff > 0) and p_d[2] < lz - self._max_descent:
            p_d = [p_d[0], p_d[1], lz - self._max_descent]
            flags[_APPROACH_SPEED_LIMITED] = 1
        out = np.empty(ACTION_DIM_PER_ARM)
        # (The rate-limited step stays in the convex box; the clamp only removes rounding.)
        out[POSITION] = [min(max(x, l_), h_) for x, l_, h_ in zip(p_d, lo, hi)]
        out[ROT6D] = matrix_to_r6(R_d)
        out[GRIPPER] = width
        out[STIFFNESS] = k
        return out, backoff

    def _joint_limit_target(self, i, q, p_meas, R_meas, p_d, R_d):
        """Target whose joint-space step from q keeps joints out of the limit margins."""
        J = self._models[i].tcp_jacobian(q)  # [angular; linear]
        e = np.concatenate((rotation_log(R_d @ R_meas.T), p_d - p_meas))
        dq = J.T @ np.linalg.solve(J @ J.T + 1e-4 * np.eye(6), e)
        lo, hi = self._q_lo[i], self._q_hi[i]
        dq_safe = dq.copy()
        below, above = q < lo, q > hi
        dq_safe[below] = np.maximum(dq[below], lo[below] - q[below])
        dq_safe[above] = np.minimum(dq[above], hi[above] - q[above])
        if np.array_equal(dq_safe, dq):
            return p_d, R_d, False
        e_safe = J @ dq_safe
        return p_meas + e_safe[3:], rotation_exp(e_safe[:3]) @ R_meas, True


def add_safety_layer(builder, station, action_port, scenario, config: SafetyConfig,
                     control_models: dict, initial_action: np.ndarray,
                     name: str = "safety_layer") -> SafetyLayer:
    """Adds a SafetyLayer fed by ``action_port`` (16 n) with its measured inputs connected to the
    station's ``<arm>.state_estimated / pose_measured / wrench_measured``; returns it. Its
    ``ports`` dict has the same keys as ActionInterpolator.ports. `control_models`: {arm: its
    control model, its held object as payload} (``make_arm_control_model``), every active arm."""
    layer = builder.AddNamedSystem(name, SafetyLayer(
        scenario.active_arms, control_models, config, initial_action,
        plant_time_step=scenario.plant.time_step))
    builder.Connect(action_port, layer.action_input)
    for key, port in layer.inputs.items():
        builder.Connect(station.GetOutputPort(key), port)
    return layer


def safety_event_counts(layer: SafetyLayer, root_context) -> dict[str, int]:
    """{event name: count summed over arms} of a SafetyLayer in a diagram's context."""
    counts = layer.events_output.Eval(layer.GetMyContextFromRoot(root_context))
    return {name: int(c) for name, c in zip(EVENT_NAMES, counts)}

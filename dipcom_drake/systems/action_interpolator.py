"""Interpolation of low-rate actions for the 1 kHz controller."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem, ValueProducer

from dipcom_drake.kinematics import rotation_exp, rotation_log
from dipcom_drake.layout import (
    ACTION_DIM_PER_ARM, ACTION_TARGETS, GRIPPER, ROT6D, arm_slice, matrix_to_r6, r6_to_matrix,
)


def slerp_matrix(R0: np.ndarray, R1: np.ndarray, s: float) -> np.ndarray:
    """Geodesic interpolation between rotation matrices, s in [0, 1]."""
    return R0 @ rotation_exp(s * rotation_log(R0.T @ R1))


def interpolate_arm_action(a0: np.ndarray, a1: np.ndarray, s: float) -> np.ndarray:
    """Linear in position, gripper and stiffness; slerp in rotation."""
    out = (1.0 - s) * a0 + s * a1
    out[ROT6D] = matrix_to_r6(slerp_matrix(r6_to_matrix(a0[ROT6D]), r6_to_matrix(a1[ROT6D]), s))
    return out


class ActionInterpolator(LeafSystem):
    """Samples actions at the action rate and interpolates them for the controller.

    ```
                  ┌────────────────────┐
    action (16n) ─►│ ActionInterpolator ├─► r1.target_pose (9), r1.gripper_width (1),
                  └────────────────────┘   r1.stiffness (6), ... one group per arm
    ```

    Every action period T the input is sampled; between samples the output moves from the
    previous sample to the newest one over T (linear in position, gripper and stiffness, slerp in
    rotation), so the 1 kHz loop never sees a step. This adds one action period of latency, as a
    real interpolating streamer does. A non-finite sample is ignored (the last one is kept) and
    counted on ``rejected``.
    """

    def __init__(self, arm_names, action_period: float, initial_action: np.ndarray):
        super().__init__()
        self._arms = list(arm_names)
        self._n = len(self._arms)
        self._T = float(action_period)
        initial_action = np.asarray(initial_action, dtype=float)
        assert initial_action.shape == (ACTION_DIM_PER_ARM * self._n,)
        self.action_input = self.DeclareVectorInputPort("action", ACTION_DIM_PER_ARM * self._n)
        # State: previous sample, newest sample, time of the newest sample, rejected count.
        self._prev = self.DeclareDiscreteState(initial_action)
        self._next = self.DeclareDiscreteState(initial_action)
        self._t = self.DeclareDiscreteState(np.array([-1.0]))
        self._rejected = self.DeclareDiscreteState(np.zeros(1))
        self.DeclarePeriodicDiscreteUpdateEvent(self._T, 0.0, self.Sample)
        self.DeclareInitializationDiscreteUpdateEvent(self.Sample)
        size = ACTION_DIM_PER_ARM * self._n
        # The segment (prev -> next) in the form the 1 kHz evaluation needs, computed once per
        # sample: per arm the start rotation R0 and the rotation vector of R0^T R1.
        self._segment_cache = self.DeclareCacheEntry(
            "segment",
            ValueProducer(allocate=lambda: AbstractValue.Make(()),
                          calc=self.CalcSegment),
            prerequisites_of_calc={self.xd_ticket()})
        self._interp_cache = self.DeclareCacheEntry(
            "interpolated",
            ValueProducer(allocate=lambda: AbstractValue.Make(np.zeros(size)),
                          calc=self.CalcInterpolated),
            prerequisites_of_calc={self.time_ticket(), self.xd_ticket()})
        # The gripper widths alone (linear, the same numbers as the full interpolation): the
        # plant's finger controllers read them at the plant step, a time the controllers'
        # update does not evaluate, where the full interpolation with its slerps is not needed.
        self._gripper_index = np.array([arm_slice(i).start + GRIPPER for i in range(self._n)])
        self._gripper_cache = self.DeclareCacheEntry(
            "gripper_widths",
            ValueProducer(allocate=lambda: AbstractValue.Make(np.zeros(self._n)),
                          calc=self.CalcGripperWidths),
            prerequisites_of_calc={self.time_ticket(), self.xd_ticket()})
        self.ports = {}
        for i, arm in enumerate(self._arms):
            o = arm_slice(i).start
            for name, part in ACTION_TARGETS.items():
                n = part.stop - part.start
                if name == "gripper_width":
                    self.ports[f"{arm}.{name}"] = self.DeclareVectorOutputPort(
                        f"{arm}.{name}", n, self._slice_calc(i, 1, self._gripper_cache),
                        prerequisites_of_calc={self._gripper_cache.ticket()})
                    continue
                self.ports[f"{arm}.{name}"] = self.DeclareVectorOutputPort(
                    f"{arm}.{name}", n, self._slice_calc(o + part.start, n),
                    prerequisites_of_calc={self._interp_cache.ticket()})
        # (The outputs depend on time and the state only: no direct feedthrough of the input,
        # and no recomputation when only the upstream action changes.)
        self.action_output = self.DeclareVectorOutputPort(
            "interpolated_action", size, self._slice_calc(0, size),
            prerequisites_of_calc={self._interp_cache.ticket()})
        self.rejected_output = self.DeclareStateOutputPort("rejected", self._rejected)

    def Sample(self, context, discrete_state):
        a = self.action_input.Eval(context)
        t = context.get_time()
        if not np.all(np.isfinite(a)):
            r = context.get_discrete_state(self._rejected).get_value()
            discrete_state.set_value(self._rejected, r + 1)
            a = context.get_discrete_state(self._next).get_value()
        t_last = context.get_discrete_state(self._t).get_value()[0]
        # The new segment starts from where the output is now.
        current = self._interpolate(context) if t_last >= 0 else np.asarray(a, dtype=float)
        discrete_state.set_value(self._prev, current)
        discrete_state.set_value(self._next, np.asarray(a, dtype=float))
        discrete_state.set_value(self._t, [t])

    def CalcSegment(self, context, value):
        a0 = np.array(context.get_discrete_state(self._prev).get_value())
        a1 = np.array(context.get_discrete_state(self._next).get_value())
        t0 = float(context.get_discrete_state(self._t).get_value()[0])
        rotations = []
        for i in range(self._n):
            o = arm_slice(i).start + ROT6D.start
            R0 = r6_to_matrix(a0[o:o + 6])
            w01 = rotation_log(R0.T @ r6_to_matrix(a1[o:o + 6]))
            # (A segment without a turn keeps R0: rotation_exp(0) is the identity.)
            rotations.append((o, R0, tuple(float(w) for w in w01) if w01.any() else None))
        value.set_value((t0, a0, a1 - a0, a1, tuple(rotations)))

    def _interpolate(self, context) -> np.ndarray:
        """Linear in position, gripper and stiffness, slerp in rotation (as
        ``interpolate_arm_action``, which the tests compare against), from the cached segment."""
        t0, a0, delta, a1, rotations = self._segment_cache.Eval(context)
        s = (context.get_time() - t0) / self._T
        if s >= 1.0:
            return a1.copy()
        s = max(s, 0.0)
        out = a0 + s * delta
        for o, R0, w01 in rotations:  # o: where the arm's 6-D rotation starts
            if w01 is None:
                R = R0
            else:
                wx, wy, wz = w01
                R = R0 @ rotation_exp((s * wx, s * wy, s * wz))
            out[o:o + 3] = R[:, 0]
            out[o + 3:o + 6] = R[:, 1]
        return out

    def CalcInterpolated(self, context, value):
        value.set_value(self._interpolate(context))

    def CalcGripperWidths(self, context, value):
        """Every arm's interpolated gripper width (the entries ``_interpolate`` gives them)."""
        t0, a0, delta, a1, _ = self._segment_cache.Eval(context)
        s = (context.get_time() - t0) / self._T
        g = self._gripper_index
        value.set_value(a1[g] if s >= 1.0 else a0[g] + max(s, 0.0) * delta[g])

    def _slice_calc(self, offset: int, size: int, cache=None):
        """An output calc: `size` values from `offset` of `cache` (default: the interpolation)."""
        cache = self._interp_cache if cache is None else cache

        def calc(context, output: BasicVector):
            output.SetFromVector(cache.Eval(context)[offset:offset + size])
        return calc

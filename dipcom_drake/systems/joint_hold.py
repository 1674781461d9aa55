"""Joint-space hold controller: keeps a parked arm at a configuration."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem


class JointHoldController(LeafSystem):
    """tau = g(q) + Kp (q_desired - q) - Kd v, clamped to the joint effort limits.

    ```
                    ┌─────────────────────┐
    state (q, v) ──►│ JointHoldController ├──► actuation (6)
                    └─────────────────────┘
    ```

    ``q_desired`` is a numeric parameter of the Context (default: the configuration given at
    construction), so one diagram can hold different poses. Gravity comes from the arm's control
    model (see :mod:`dipcom_drake.kinematics`), as on hardware, not from the simulation plant.
    """

    def __init__(self, control_model, q_desired, kp: float, kd: float):
        super().__init__()
        self._model = control_model
        self._kp = float(kp)
        self._kd = float(kd)
        self._limits = np.asarray(control_model.effort_limits, dtype=float)
        self.q_desired_index = self.DeclareNumericParameter(
            BasicVector(np.asarray(q_desired, dtype=float)))
        self.state_input = self.DeclareVectorInputPort("state", 12)
        self.actuation_output = self.DeclareVectorOutputPort(
            "actuation", 6, self.CalcActuation)

    def CalcActuation(self, context, output: BasicVector):
        x = self.state_input.Eval(context)
        q, v = x[:6], x[6:]
        q_d = context.get_numeric_parameter(self.q_desired_index).get_value()
        tau = self._model.gravity_torques(q) + self._kp * (q_d - q) - self._kd * v
        output.SetFromVector(np.clip(tau, -self._limits, self._limits))

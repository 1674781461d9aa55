"""A LeafSystem that runs a scripted demonstrator at the action rate."""

from __future__ import annotations

import copy

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from dipcom_drake.layout import ACTION_DIM_PER_ARM, POSE_DIM, WRENCH_DIM_PER_ARM


class ScriptedExpertSystem(LeafSystem):
    """Runs a scripted expert (see :class:`dipcom_drake.tasks.base.ScriptedExpert`).

    ```
                          ┌──────────────────────┐
    <arm>.pose_measured ─►│                      │
    <arm>.wrench_measured►│ ScriptedExpertSystem ├─► action (16 per active arm)
    <arm>.gripper_width ─►│                      ├─► phase  (1: the expert's phase id)
    task_observation    ─►│                      │
                          └──────────────────────┘
    ```

    Every action period the expert decides from what the robot observes (poses, wrenches, gripper
    widths, and the task observation: what a human demonstrator would see). The expert object,
    including its phase machine, lives in the Context's abstract state: each update acts on a copy
    and stores it, so a Context can be cloned, reset or re-seeded like any other.
    """

    def __init__(self, expert, arm_names, period: float, task_observation_size: int):
        super().__init__()
        self._arms = list(arm_names)
        self._period = float(period)
        self.inputs = {}
        for arm in self._arms:
            self.inputs[f"{arm}.pose_measured"] = self.DeclareVectorInputPort(
                f"{arm}.pose_measured", POSE_DIM)
            self.inputs[f"{arm}.wrench_measured"] = self.DeclareVectorInputPort(
                f"{arm}.wrench_measured", WRENCH_DIM_PER_ARM)
            self.inputs[f"{arm}.gripper_width_measured"] = self.DeclareVectorInputPort(
                f"{arm}.gripper_width_measured", 1)
        self.task_observation_input = None
        if task_observation_size > 0:
            self.task_observation_input = self.DeclareVectorInputPort(
                "task_observation", task_observation_size)
        self._expert_index = self.DeclareAbstractState(AbstractValue.Make(copy.deepcopy(expert)))
        n = ACTION_DIM_PER_ARM * len(self._arms)
        self._action_index = self.DeclareDiscreteState(np.asarray(expert.initial_action(), float))
        self._phase_index = self.DeclareDiscreteState(np.zeros(1))
        self.DeclarePeriodicUnrestrictedUpdateEvent(self._period, 0.0, self.Update)
        self.DeclareInitializationUnrestrictedUpdateEvent(self.Update)
        self.action_output = self.DeclareStateOutputPort("action", self._action_index)
        self.phase_output = self.DeclareStateOutputPort("phase", self._phase_index)
        assert n == len(expert.initial_action())

    def observation(self, context) -> dict:
        obs = {name: np.array(port.Eval(context)) for name, port in self.inputs.items()}
        if self.task_observation_input is not None:
            obs["task_observation"] = np.array(self.task_observation_input.Eval(context))
        return obs

    def Update(self, context, state):
        expert = copy.deepcopy(context.get_abstract_state(self._expert_index).get_value())
        action = np.asarray(expert.act(context.get_time(), self.observation(context)), float)
        state.get_mutable_abstract_state(self._expert_index).set_value(expert)
        state.get_mutable_discrete_state(self._action_index).set_value(action)
        state.get_mutable_discrete_state(self._phase_index).set_value([float(expert.phase_id)])

"""The full simulation diagram: the station plus what drives it.

``build_cell(scenario, ...)`` wires, around the station of :mod:`dipcom_drake.station`:

```
  action source ──► ActionInterpolator ──► CartesianImpedanceController (per active arm) ──► station
  (hold / scripted       (30 Hz -> 1 kHz)        target, stiffness ─┘        gripper width ──► station
   expert / policy)                                                  passive arm: JointHold ──► station
```

An *action source* is a function ``(builder, station, info, scenario) -> OutputPort`` giving the
16-D action of every active arm (laid out as :mod:`dipcom_drake.layout` says). With none,
the active arms hold their start pose at their high stiffness mode. The task's own systems (task
state, metrics, visuals) are added by its :class:`dipcom_drake.tasks.Task`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from dipcom_drake.kinematics import make_arm_control_model, rpy_deg_transform
from dipcom_drake.layout import arm_block, pack_action, pack_arm_action, unpack_arm_action
from dipcom_drake.scenario import Scenario
from dipcom_drake.station import StationInfo, make_station, squeeze_width
from dipcom_drake.systems.action_interpolator import ActionInterpolator
from dipcom_drake.systems.impedance_controller import CartesianImpedanceController
from dipcom_drake.systems.joint_hold import JointHoldController
from dipcom_drake.systems.safety import SafetyConfig, add_safety_layer
from dipcom_drake.systems.sensors import pose_to_vector9


@dataclass
class Cell:
    diagram: Diagram
    station: Diagram
    info: StationInfo
    scenario: Scenario
    # Named systems of the cell diagram (controllers, interpolator, task systems, driver).
    systems: dict = field(default_factory=dict)
    # Task output ports of the cell diagram by name (metrics, contact force, ...).
    task_ports: dict = field(default_factory=dict)


def initial_action(scenario: Scenario) -> np.ndarray:
    """The action that holds every active arm at its start pose, high stiffness, holding grip."""
    parts = []
    for name in scenario.active_arms:
        arm = scenario.arm(name)
        X = rpy_deg_transform(arm.initial_tcp_rpy_deg, arm.initial_tcp_position)
        parts.append(pack_arm_action(pose_to_vector9(X), squeeze_width(scenario, name),
                                     arm.stiffness_high.diagonal()))
    return pack_action(parts)


def build_cell(scenario: Scenario, meshcat: Meshcat | None = None, cameras: bool = True,
               action_source=None, task_systems: bool = True,
               safety: SafetyConfig | None = None, frame_hold: bool = True) -> Cell:
    builder = DiagramBuilder()
    station, info = make_station(scenario, meshcat=meshcat, cameras=cameras,
                                 frame_hold=frame_hold)
    builder.AddNamedSystem("station", station)
    cell = Cell(diagram=None, station=station, info=info, scenario=scenario)
    active = scenario.active_arms
    a0 = initial_action(scenario)

    if task_systems:
        from dipcom_drake.tasks import TASKS

        cell.task_ports = TASKS[scenario.task].add_systems(builder, cell)

    if action_source is None:
        source = builder.AddNamedSystem("hold_action", ConstantVectorSource(a0))
        action_port = source.get_output_port()
    else:
        action_port = action_source(builder, cell)
    interpolator = builder.AddNamedSystem(
        "action_interpolator",
        ActionInterpolator(active, 1.0 / scenario.controller.action_rate, a0))
    builder.Connect(action_port, interpolator.action_input)
    cell.systems["action_interpolator"] = interpolator
    targets = interpolator.ports
    if safety is not None:
        layer = add_safety_layer(builder, station, interpolator.action_output, scenario, safety, a0)
        cell.systems["safety_layer"] = layer
        targets = layer.ports

    for arm in scenario.arms:
        n = arm.name
        model = make_arm_control_model(scenario, n)
        state = station.GetOutputPort(f"{n}.state_estimated")
        if n in active:
            pose0, _, stiffness0 = unpack_arm_action(arm_block(a0, active.index(n)))
            controller = builder.AddNamedSystem(
                f"{n}.impedance_controller",
                CartesianImpedanceController(model, scenario.controller, info.initial_q[n],
                                             pose0, stiffness0,
                                             plant_time_step=scenario.plant.time_step))
            builder.Connect(targets[f"{n}.target_pose"], controller.target_input)
            builder.Connect(targets[f"{n}.stiffness"], controller.stiffness_input)
            builder.Connect(state, controller.state_input)
            builder.Connect(controller.actuation_output, station.GetInputPort(f"{n}.actuation"))
            builder.Connect(targets[f"{n}.gripper_width"],
                            station.GetInputPort(f"{n}.gripper_width_command"))
            cell.systems[f"{n}.controller"] = controller
        else:
            hold = builder.AddNamedSystem(
                f"{n}.hold_controller",
                JointHoldController(model, info.initial_q[n], scenario.controller.hold_kp,
                                    scenario.controller.hold_kd))
            builder.Connect(state, hold.state_input)
            builder.Connect(hold.actuation_output, station.GetInputPort(f"{n}.actuation"))
            width = builder.AddNamedSystem(
                f"{n}.gripper_hold", ConstantVectorSource([squeeze_width(scenario, n)]))
            builder.Connect(width.get_output_port(),
                            station.GetInputPort(f"{n}.gripper_width_command"))
            cell.systems[f"{n}.controller"] = hold
    cell.diagram = builder.Build()
    cell.diagram.set_name(f"cell_{scenario.task}")
    return cell

"""The full simulation diagram: the station plus what drives it.

``build_cell(scenario, ...)`` wires, around the station of :mod:`dipcom_drake.station`, one
controller per arm and the gripper commands. With no driver given, every arm holds its start
configuration (joint hold + gravity compensation) and every gripper holds its start width.
"""

from __future__ import annotations

from dataclasses import dataclass

from pydrake.geometry import Meshcat
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from dipcom_drake.kinematics import make_arm_control_model
from dipcom_drake.scenario import Scenario
from dipcom_drake.station import StationInfo, initial_gripper_width, make_station
from dipcom_drake.systems.joint_hold import JointHoldController


@dataclass
class Cell:
    diagram: Diagram
    station: Diagram
    info: StationInfo


def squeeze_width(scenario: Scenario, arm_name: str) -> float:
    """The width command that holds the arm's object: a little narrower than the object, so the
    force-limited finger PD squeezes it."""
    arm = scenario.arm(arm_name)
    width = initial_gripper_width(scenario, arm_name)
    if arm.held_object and scenario.objects[arm.held_object].grasp == "friction":
        width = max(0.0, width - 0.01)
    return width


def build_cell(scenario: Scenario, meshcat: Meshcat | None = None,
               cameras: bool = True) -> Cell:
    builder = DiagramBuilder()
    station, info = make_station(scenario, meshcat=meshcat, cameras=cameras)
    builder.AddNamedSystem("station", station)
    for arm in scenario.arms:
        n = arm.name
        model = make_arm_control_model(scenario, n)
        hold = builder.AddNamedSystem(
            f"{n}.hold_controller",
            JointHoldController(model, info.initial_q[n], scenario.controller.hold_kp,
                                scenario.controller.hold_kd))
        builder.Connect(station.GetOutputPort(f"{n}.state_estimated"), hold.state_input)
        builder.Connect(hold.actuation_output, station.GetInputPort(f"{n}.actuation"))
        width = builder.AddNamedSystem(
            f"{n}.gripper_hold", ConstantVectorSource([squeeze_width(scenario, n)]))
        builder.Connect(width.get_output_port(), station.GetInputPort(f"{n}.gripper_width_command"))
    diagram = builder.Build()
    diagram.set_name(f"cell_{scenario.task}")
    return Cell(diagram=diagram, station=station, info=info)

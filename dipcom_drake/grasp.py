"""The gripper widths of a scenario's grasps: the opening at t = 0 and the command that holds.

Facts of the scenario alone (its arms and objects), read by the station (the fingers' start),
the cell (the hold command, the first action), the scripted demonstrators and teleoperation.
"""

from __future__ import annotations

from dipcom_drake.scenario import Scenario

# Gap left between the pads and a welded tool, so the pads look closed but never touch it.
WELDED_TOOL_PAD_GAP = 0.004


def initial_gripper_width(scenario: Scenario, arm_name: str) -> float:
    """The gripper opening at t = 0: the held object's width (friction grasp), a little more
    (welded tool), or the arm's configured width."""
    arm = scenario.arm(arm_name)
    if not arm.held_object:
        return arm.initial_gripper_width
    obj = scenario.objects[arm.held_object]
    if obj.grasp == "friction":
        return obj.grasp_width
    return min(obj.grasp_width + WELDED_TOOL_PAD_GAP, 0.085)


def squeeze_width(scenario: Scenario, arm_name: str) -> float:
    """The width command that holds the arm's object: a little narrower than the object, so the
    force-limited finger PD squeezes it (friction grasp); the start width otherwise."""
    arm = scenario.arm(arm_name)
    width = initial_gripper_width(scenario, arm_name)
    if arm.held_object and scenario.objects[arm.held_object].grasp == "friction":
        width = max(0.0, width - 0.01)
    return width

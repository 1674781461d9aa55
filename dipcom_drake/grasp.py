"""An arm's grasp: the gripper opening at t = 0, the command that holds, and the pads' contact.

The widths are facts of the arm's config and the scenario's objects alone, read by the station
(the fingers' start), the cell (the hold command, the first action), the scripted demonstrators
and teleoperation; the station also matches the pads to a part held by friction.
"""

from __future__ import annotations

from pydrake.geometry import AddRigidHydroelasticProperties, ProximityProperties, RoleAssign

from dipcom_drake.scenario import ArmConfig, ObjectConfig

# Gap left between the pads and a welded tool, so the pads look closed but never touch it.
WELDED_TOOL_PAD_GAP = 0.004


def initial_gripper_width(arm: ArmConfig, objects: dict[str, ObjectConfig]) -> float:
    """The gripper opening of `arm` at t = 0: its held object's width (friction grasp; the
    object is looked up in the scenario's `objects`), a little more (welded tool), or the arm's
    configured width."""
    if not arm.held_object:
        return arm.initial_gripper_width
    obj = objects[arm.held_object]
    if obj.grasp == "friction":
        return obj.grasp_width
    return min(obj.grasp_width + WELDED_TOOL_PAD_GAP, 0.085)


def squeeze_width(arm: ArmConfig, objects: dict[str, ObjectConfig]) -> float:
    """The width command that holds `arm`'s object: a little narrower than the object, so the
    force-limited finger PD squeezes it (friction grasp); the start width otherwise."""
    width = initial_gripper_width(arm, objects)
    if arm.held_object and objects[arm.held_object].grasp == "friction":
        width = max(0.0, width - 0.01)
    return width


def _is_compliant(inspector, geometry_id) -> bool:
    # (The compliance-type enum has no Python binding; only compliant geometry has a modulus.)
    props = inspector.GetProximityProperties(geometry_id)
    return props is not None and props.HasProperty("hydroelastic", "hydroelastic_modulus")


def match_pads_to_held_object(plant, scene_graph, obj_instance, gripper_instance) -> None:
    """A friction grasp of a compliant part (the pegs) uses rigid pads: the pads of the gripper
    `gripper_instance` that holds the part `obj_instance` by friction.

    Compliant pads on a compliant part make a compliant-compliant pair, about twice as costly to
    simulate as a rigid pad on the compliant part, and hold no better. Pads stay compliant for
    rigid parts (the hole blocks), since a rigid-rigid pair would fall back to point contact.
    """
    inspector = scene_graph.model_inspector()
    obj_geometries = [g for b in plant.GetBodyIndices(obj_instance)
                      for g in plant.GetCollisionGeometriesForBody(plant.get_body(b))]
    if not any(_is_compliant(inspector, g) for g in obj_geometries):
        return
    for b in plant.GetBodyIndices(gripper_instance):
        for g in plant.GetCollisionGeometriesForBody(plant.get_body(b)):
            if not _is_compliant(inspector, g):
                continue
            props = ProximityProperties(inspector.GetProximityProperties(g))
            hint = props.GetProperty("hydroelastic", "resolution_hint")
            for key in ("compliance_type", "hydroelastic_modulus", "resolution_hint"):
                if props.HasProperty("hydroelastic", key):
                    props.RemoveProperty("hydroelastic", key)
            AddRigidHydroelasticProperties(hint, props)
            scene_graph.AssignRole(plant.get_source_id(), g, props, RoleAssign.kReplace)

"""Checks of the generated robot and object models (dipcom_drake/assets.py -> models/)."""
import math
from pathlib import Path

import numpy as np
import pytest
from pydrake.geometry import Box, Capsule, Cylinder, Mesh, SceneGraph
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import ContactModel, MultibodyPlant

from dipcom_drake import assets
from dipcom_drake.assets import MODEL_FILES, MODELS_DIR, PART_DIMENSIONS

D = PART_DIMENSIONS


def load(key):
    """(plant, scene_graph, model_instance) of one model, finalized."""
    plant = MultibodyPlant(time_step=1e-3)
    scene_graph = SceneGraph()
    plant.RegisterAsSourceForSceneGraph(scene_graph)
    plant.set_contact_model(ContactModel.kHydroelasticWithFallback)
    (instance,) = Parser(plant).AddModels(str(MODELS_DIR / MODEL_FILES[key]))
    plant.Finalize()
    return plant, scene_graph, instance


def collision_shapes(plant, scene_graph, body_name):
    """[(shape, X_BG)] of the proximity geometries of one body."""
    inspector = scene_graph.model_inspector()
    body = plant.GetBodyByName(body_name)
    out = []
    for geometry_id in plant.GetCollisionGeometriesForBody(body):
        out.append((inspector.GetShape(geometry_id), inspector.GetPoseInFrame(geometry_id)))
    return out


def ray_to_boxes(boxes, phi, z):
    """Distance from the z axis along direction phi (in the xy plane, at height z) to the
    first box in ``boxes`` = [(Box, X_BG)]; inf if none."""
    best = math.inf
    origin = np.array([0.0, 0.0, z])
    direction = np.array([math.cos(phi), math.sin(phi), 0.0])
    for shape, X in boxes:
        R, p = X.rotation().matrix(), X.translation()
        o, d = R.T @ (origin - p), R.T @ direction
        half = 0.5 * np.array([shape.width(), shape.depth(), shape.height()])
        t_lo, t_hi = -math.inf, math.inf
        for k in range(3):
            if abs(d[k]) < 1e-12:
                if abs(o[k]) > half[k]:
                    break
                continue
            a, b = (-half[k] - o[k]) / d[k], (half[k] - o[k]) / d[k]
            t_lo, t_hi = max(t_lo, min(a, b)), min(t_hi, max(a, b))
        else:
            if t_hi >= max(t_lo, 0.0):
                best = min(best, max(t_lo, 0.0))
    return best


def point_in_boxes(boxes, point):
    for shape, X in boxes:
        local = X.inverse().multiply(point)
        half = 0.5 * np.array([shape.width(), shape.depth(), shape.height()])
        if np.all(np.abs(local) <= half + 1e-9):
            return True
    return False


@pytest.mark.parametrize("key", sorted(MODEL_FILES))
def test_every_model_parses_and_finalizes(key):
    plant, _, instance = load(key)
    assert plant.num_bodies() > 1
    assert len(plant.GetBodyIndices(instance)) >= 1


def test_ur5e_tool0_matches_dh_forward_kinematics():
    plant, _, _ = load("ur5e")
    context = plant.CreateDefaultContext()
    tool0 = plant.GetFrameByName("tool0")
    base = plant.GetFrameByName("base_link")
    joints = [plant.GetJointByName(n) for n in assets.UR5E_JOINT_NAMES]
    rng = np.random.default_rng(20261214)
    for _ in range(20):
        q = rng.uniform(-math.pi, math.pi, 6)
        for joint, qi in zip(joints, q):
            joint.set_angle(context, qi)
        X = plant.CalcRelativeTransform(context, base, tool0).GetAsMatrix4()
        X_dh = assets.ur5e_dh_forward_kinematics(q)
        assert np.linalg.norm(X[:3, 3] - X_dh[:3, 3]) < 1e-3
        R_err = X[:3, :3].T @ X_dh[:3, :3]
        angle = math.acos(np.clip((np.trace(R_err) - 1) / 2, -1, 1))
        assert angle < 1e-3


def test_ur5e_zero_pose_reaches_published_reach():
    X = assets.ur5e_dh_forward_kinematics(np.zeros(6))
    # UR5e at zero: tool0 at x = a2 + a3, y = -(d4 + d6), z = d1 - d5.
    np.testing.assert_allclose(X[:3, 3], [-0.8172, -0.2329, 0.0628], atol=1e-9)


def test_ur5e_masses_limits_and_no_collision_geometry():
    plant, scene_graph, _ = load("ur5e")
    context = plant.CreateDefaultContext()
    for name, mass in assets.UR5E_LINK_MASSES.items():
        body = plant.GetBodyByName(name)
        assert body.get_mass(context) == pytest.approx(mass)
        assert not plant.GetCollisionGeometriesForBody(body)
        assert plant.GetVisualGeometriesForBody(body)
    for i, name in enumerate(assets.UR5E_JOINT_NAMES):
        joint = plant.GetJointByName(name)
        assert joint.position_upper_limits()[0] == pytest.approx(assets.UR5E_POSITION_LIMITS[i])
        assert joint.velocity_upper_limits()[0] == pytest.approx(math.pi)
        actuator = plant.GetJointActuatorByName(name.replace("_joint", "_motor"))
        assert actuator.effort_limit() == pytest.approx(assets.UR5E_EFFORT_LIMITS[i])
        reflected = actuator.calc_reflected_inertia(context)
        assert reflected == pytest.approx(assets.UR5E_REFLECTED_INERTIA[i], rel=1e-6)


def test_meshes_are_watertight_with_positive_volume():
    for rel in assets.MESH_FILES.values():
        vertices, faces = assets.read_obj(MODELS_DIR / rel)
        counts = assets.mesh_edge_use_counts(faces)
        assert set(counts.values()) == {2}
        assert assets.mesh_is_watertight(faces)
        assert assets.mesh_signed_volume(vertices, faces) > 0
        assert len(faces) < 3520


def test_mortar_geometry():
    vertices, _ = assets.read_obj(MODELS_DIR / assets.MESH_FILES["mortar_bowl"])
    r = np.hypot(vertices[:, 0], vertices[:, 1])
    on_axis = vertices[r < 1e-9, 2]
    assert sorted(on_axis) == pytest.approx([0.0, D["mortar_inner_floor_height"]])
    assert vertices[:, 2].max() == pytest.approx(D["mortar_rim_height"])
    inner_rim = vertices[np.isclose(vertices[:, 2], D["mortar_rim_height"]), :]
    assert np.hypot(inner_rim[:, 0], inner_rim[:, 1]).min() == pytest.approx(
        D["mortar_inner_radius"], abs=1e-6)
    assert D["mortar_rim_height"] - D["mortar_inner_floor_height"] == pytest.approx(
        D["mortar_depth"])
    plant, scene_graph, _ = load("mortar")
    ((shape, _),) = collision_shapes(plant, scene_graph, "mortar")
    assert isinstance(shape, Mesh)


def test_round_hole_is_2mm_larger_than_round_peg():
    plant, scene_graph, _ = load("round_peg")
    ((peg, X_peg),) = collision_shapes(plant, scene_graph, "round_peg")
    assert isinstance(peg, Cylinder)
    assert X_peg.translation()[2] - 0.5 * peg.length() == pytest.approx(0.0)  # origin at end
    plant, scene_graph, _ = load("round_hole_block")
    ((shape, X_mesh),) = collision_shapes(plant, scene_graph, "round_hole_block")
    assert isinstance(shape, Mesh)
    vertices, faces = assets.read_obj(Path(shape.source().path()))
    vertices = vertices @ X_mesh.rotation().matrix().T + X_mesh.translation()
    r = np.hypot(vertices[:, 0], vertices[:, 1])
    # The bore polygon: vertices at the opening (z = 0) inside the block outline.
    bore = vertices[(np.abs(vertices[:, 2]) < 1e-9) & (r < 0.02)]
    angles = np.arctan2(bore[:, 1], bore[:, 0])
    bore = bore[np.argsort(angles)]
    edge_distances = []
    for a, b in zip(bore, np.roll(bore, -1, axis=0)):
        t = b[:2] - a[:2]
        edge_distances.append(abs(a[0] * t[1] - a[1] * t[0]) / np.linalg.norm(t))
    inscribed = min(edge_distances)
    assert len(bore) == D["round_hole_polygon_sides"]
    assert inscribed == pytest.approx(peg.radius() + 0.001, abs=1e-6)
    assert 2 * inscribed - 2 * peg.radius() == pytest.approx(0.002, abs=2e-6)
    assert max(edge_distances) - inscribed < 1e-6          # a regular polygon
    # The bore walls go straight down to a flat floor at -hole_depth: every vertex within the
    # bore outline, between the opening and the block's bottom face, is on the floor.
    r_vertex = np.hypot(bore[:, 0], bore[:, 1]).max()
    inside = vertices[(r < r_vertex + 1e-9) & (vertices[:, 2] < -1e-9)
                      & (vertices[:, 2] > -D["hole_block_size"][2] + 1e-9)]
    assert len(inside) >= D["round_hole_polygon_sides"]
    np.testing.assert_allclose(inside[:, 2], -D["hole_depth"], atol=1e-9)
    on_axis = vertices[r < 1e-9, 2]
    assert sorted(on_axis) == pytest.approx([-D["hole_block_size"][2]])
    assert vertices[:, 2].max() == pytest.approx(0.0)
    half = 0.5 * D["hole_block_size"][0]
    assert np.abs(vertices[:, :2]).max() == pytest.approx(half)


def test_round_hole_floor_is_the_bore_polygon_in_few_large_triangles():
    """The bore floor covers exactly the bore's polygon, faces up into the bore, and its middle
    is one square of two triangles (a fan of 24 thin triangles meeting at the axis made the
    resting peg's contact surface 283 faces; see assets.square_centred_floor)."""
    vertices, faces = assets.round_hole_block_mesh()
    depth, n = D["hole_depth"], D["round_hole_polygon_sides"]
    tri = vertices[faces]
    floor = tri[np.all(np.abs(tri[:, :, 2] + depth) < 1e-9, axis=1)]
    normals = np.cross(floor[:, 1] - floor[:, 0], floor[:, 2] - floor[:, 0])
    assert np.all(normals[:, 2] > 0)                       # up, out of the material
    r_vertex = D["round_hole_radius"] / math.cos(math.pi / n)
    polygon_area = 0.5 * n * r_vertex ** 2 * math.sin(2 * math.pi / n)
    assert 0.5 * normals[:, 2].sum() == pytest.approx(polygon_area, rel=1e-4)  # rounded vertices
    # Triangles reaching within 5 mm of the axis (a centred 10 mm disk): 2, not 24.
    def distance_to_axis(t):
        best = min(np.hypot(*p[:2]) for p in t)
        for a, b in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0])):
            d = b[:2] - a[:2]
            s = np.clip(-a[:2] @ d / (d @ d), 0.0, 1.0)
            best = min(best, np.hypot(*(a[:2] + s * d)))
        inside = all((b[0] - a[0]) * -a[1] - (b[1] - a[1]) * -a[0] >= 0  # axis left of a->b
                     for a, b in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0])))
        return 0.0 if inside else best
    assert sum(distance_to_axis(t) < 0.005 for t in floor) == 2
    assert len(floor) == n + 4 + 2


def test_round_hole_collision_surface_is_the_visual_one_with_a_one_square_floor():
    """The collision OBJ is the watertight visual mesh with the bore floor as one square of two
    triangles that covers the bore polygon and ends inside the block's outline."""
    depth, n = D["hole_depth"], D["round_hole_polygon_sides"]
    half = 0.5 * D["hole_block_size"][0]
    r_vertex = D["round_hole_radius"] / math.cos(math.pi / n)
    v, f = assets.read_obj(MODELS_DIR / assets.COLLISION_MESH_FILES["round_hole_block"])
    tri = v[f]
    on_floor = np.all(np.abs(tri[:, :, 2] + depth) < 1e-9, axis=1)
    floor = tri[on_floor]
    assert len(floor) == 2
    normals = np.cross(floor[:, 1] - floor[:, 0], floor[:, 2] - floor[:, 0])
    assert np.all(normals[:, 2] > 0)                       # up, into the bore
    corners = np.unique(floor.reshape(-1, 3), axis=0)
    assert len(corners) == 4
    assert np.all(np.abs(corners[:, :2]) > r_vertex)       # the square holds the bore polygon
    assert np.all(np.abs(corners[:, :2]) < half)           # and stays inside the block
    # Every other face is a face of the visual mesh, and the visual mesh has no other faces
    # off the floor.
    def face_set(triangles):
        return {tuple(sorted(map(tuple, np.round(t, 9)))) for t in triangles}
    v_vis, f_vis = assets.round_hole_block_mesh()
    tri_vis = v_vis[f_vis]
    vis_off_floor = tri_vis[~np.all(np.abs(tri_vis[:, :, 2] + depth) < 1e-9, axis=1)]
    assert face_set(tri[~on_floor]) == face_set(vis_off_floor)
    # Edges used once: the square's 4 outer edges and the n bottom edges of the bore walls.
    counts = assets.mesh_edge_use_counts(f)
    assert set(counts.values()) == {1, 2}
    assert sum(c == 1 for c in counts.values()) == 4 + n


@pytest.mark.parametrize("surface", ["visual", "collision"])
def test_round_peg_resting_on_the_bore_floor_weighs_its_weight(surface, tmp_path):
    """The released peg standing on the bore floor: the same contact force and area on the
    watertight mesh and on the collision mesh, in far fewer contact faces on the latter."""
    from pydrake.math import RigidTransform
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, MultibodyPlantConfig
    from pydrake.multibody.plant import ApplyMultibodyPlantConfig
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder

    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=2e-3)
    ApplyMultibodyPlantConfig(MultibodyPlantConfig(
        time_step=2e-3, contact_model="hydroelastic_with_fallback",
        discrete_contact_approximation="lagged"), plant)
    sdf = (MODELS_DIR / MODEL_FILES["round_hole_block"]).read_text()
    obj = (assets.MESH_FILES if surface == "visual" else assets.COLLISION_MESH_FILES)[
        "round_hole_block"]
    sdf = sdf.replace(f"<uri>{Path(assets.COLLISION_MESH_FILES['round_hole_block']).name}</uri>",
                      f"<uri>{MODELS_DIR / obj}</uri>")
    sdf = sdf.replace(f"<uri>{Path(assets.MESH_FILES['round_hole_block']).name}</uri>",
                      f"<uri>{MODELS_DIR / assets.MESH_FILES['round_hole_block']}</uri>")
    (tmp_path / "block.sdf").write_text(sdf)
    (block,) = Parser(plant).AddModels(str(tmp_path / "block.sdf"))
    (peg,) = Parser(plant).AddModels(str(MODELS_DIR / MODEL_FILES["round_peg"]))
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("round_hole_block", block))
    plant.Finalize()
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyContextFromRoot(context)
    # Standing on the floor, off the axis (as released: within the 1 mm clearance).
    plant.SetFreeBodyPose(plant_context, plant.GetBodyByName("round_peg", peg),
                          RigidTransform([0.0004, -0.0003, -D["hole_depth"]]))
    Simulator(diagram, context).AdvanceTo(0.3)
    results = plant.get_contact_results_output_port().Eval(plant_context)
    assert results.num_hydroelastic_contacts() == 1
    info = results.hydroelastic_contact_info(0)
    contact = info.contact_surface()
    weight = plant.GetBodyByName("round_peg", peg).default_mass() * 9.81
    assert abs(info.F_Ac_W().translational()[2]) == pytest.approx(weight, rel=0.01)
    area = sum(contact.area(i) for i in range(contact.num_faces()))
    assert area == pytest.approx(math.pi * 0.01 ** 2, rel=0.05)
    if surface == "collision":
        assert contact.num_faces() < 60
    else:
        assert contact.num_faces() > 80


def test_cuboid_hole_is_2mm_larger_than_cuboid_peg():
    plant, scene_graph, _ = load("cuboid_peg")
    ((peg, _),) = collision_shapes(plant, scene_graph, "cuboid_peg")
    assert isinstance(peg, Box) and peg.width() == pytest.approx(peg.depth())
    plant, scene_graph, _ = load("cuboid_hole_block")
    boxes = collision_shapes(plant, scene_graph, "cuboid_hole_block")
    z = -0.5 * D["hole_depth"]
    side_x = ray_to_boxes(boxes, 0.0, z) + ray_to_boxes(boxes, math.pi, z)
    side_y = ray_to_boxes(boxes, 0.5 * math.pi, z) + ray_to_boxes(boxes, 1.5 * math.pi, z)
    assert side_x == pytest.approx(peg.width() + 0.002, abs=1e-9)
    assert side_y == pytest.approx(peg.depth() + 0.002, abs=1e-9)


def test_object_frame_conventions():
    """Origins where assets.py says they are (tip, rubbing face, bottom face, top face)."""
    plant, scene_graph, _ = load("pestle")
    ((capsule, X),) = collision_shapes(plant, scene_graph, "pestle")
    assert isinstance(capsule, Capsule)
    assert X.translation()[2] - 0.5 * capsule.length() - capsule.radius() == pytest.approx(0.0)
    assert X.translation()[2] + 0.5 * capsule.length() + capsule.radius() == pytest.approx(
        D["pestle_length"])
    for key, bottom, top in (("eraser", 0.0, D["eraser_size"][2]),
                             ("notepad", 0.0, D["notepad_top_height"]),
                             ("cuboid_peg", 0.0, D["peg_length"]),
                             ("table", -D["table_size"][2], 0.0)):
        plant, scene_graph, instance = load(key)
        body = plant.get_body(plant.GetBodyIndices(instance)[0])
        ((box, X),) = collision_shapes(plant, scene_graph, body.name())
        assert isinstance(box, Box)
        np.testing.assert_allclose(X.translation()[:2], 0.0, atol=1e-12)
        assert X.translation()[2] - 0.5 * box.height() == pytest.approx(bottom), key
        assert X.translation()[2] + 0.5 * box.height() == pytest.approx(top), key


def test_compliant_and_rigid_roles():
    expectations = {"round_peg": "compliant", "cuboid_peg": "compliant",
                    "pestle": "compliant", "eraser": "compliant", "notepad": "compliant",
                    "mortar": "rigid", "round_hole_block": "rigid",
                    "cuboid_hole_block": "rigid", "table": "rigid"}
    for key, kind in expectations.items():
        plant, scene_graph, instance = load(key)
        inspector = scene_graph.model_inspector()
        body = plant.get_body(plant.GetBodyIndices(instance)[0])
        for geometry_id in plant.GetCollisionGeometriesForBody(body):
            props = inspector.GetProximityProperties(geometry_id)
            assert props.HasProperty("hydroelastic", "compliance_type"), key
            # (The compliance enum is not bound in Python; only compliant ones have a modulus.)
            has_modulus = props.HasProperty("hydroelastic", "hydroelastic_modulus")
            assert has_modulus == (kind == "compliant"), key
            assert props.HasProperty("material", "coulomb_friction")
            assert props.HasProperty("material", "hunt_crossley_dissipation")


def test_gripper_width_range_and_pads():
    plant, scene_graph, _ = load("gripper")
    total_lower, total_upper = 0.0, 0.0
    for side, sign in (("left", 1), ("right", -1)):
        joint = plant.GetJointByName(f"{side}_finger_joint")
        total_lower += joint.position_lower_limits()[0]
        total_upper += joint.position_upper_limits()[0]
        np.testing.assert_allclose(joint.translation_axis(), [0, sign, 0])
        actuator = plant.GetJointActuatorByName(f"{side}_finger_motor")
        assert actuator.effort_limit() == pytest.approx(40.0)
        ((pad, X_pad),) = collision_shapes(plant, scene_graph, f"{side}_finger")
        inner_face = X_pad.translation()[1] - sign * 0.5 * pad.depth()
        assert inner_face == pytest.approx(0.0, abs=1e-12)  # at q = 0 the pads meet at y = 0
        assert X_pad.translation()[2] == pytest.approx(D["gripper_tcp_offset"])
    assert total_lower == pytest.approx(0.0)
    assert total_upper == pytest.approx(0.085)
    context = plant.CreateDefaultContext()
    assert plant.GetBodyByName("gripper_base").get_mass(context) == pytest.approx(0.9)
    X_tcp = plant.CalcRelativeTransform(context, plant.GetFrameByName("gripper_base"),
                                        plant.GetFrameByName("tcp"))
    np.testing.assert_allclose(X_tcp.translation(), [0, 0, D["gripper_tcp_offset"]])


def test_graspable_parts_fit_the_gripper():
    widths = {"pestle": 2 * D["pestle_radius"], "eraser": D["eraser_size"][1],
              "round_peg": 2 * D["round_peg_radius"], "cuboid_peg": D["cuboid_peg_side"],
              "round_hole_block": D["hole_block_size"][0],
              "cuboid_hole_block": D["hole_block_size"][0]}
    for key, width in widths.items():
        assert 0.005 < width < D["gripper_max_width"] - 0.01, key


def test_generation_is_deterministic_and_committed(tmp_path):
    assets.main(["--out", str(tmp_path / "a")])
    assets.main(["--out", str(tmp_path / "b")])
    files = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*")
                   if p.is_file())
    assert files
    for rel in files:
        generated = (tmp_path / "a" / rel).read_bytes()
        assert generated == (tmp_path / "b" / rel).read_bytes(), rel
        assert generated == (MODELS_DIR / rel).read_bytes(), f"models/{rel} is stale"

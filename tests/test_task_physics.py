"""Task physics of A (powder grinding) and B (pencil eraser): the laws against hand-computed
cases, the metrics on constructed states, contact extraction on a tiny hydroelastic scene, and
the run-time visuals seen by a camera.

Nothing here depends on the robot or the task models: the scene is a compliant box (the tool)
resting on a rigid box welded to the world (the mortar floor or the notepad).
"""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.geometry import (
    AddCompliantHydroelasticProperties, AddContactMaterial, AddRigidHydroelasticProperties,
    Box, ClippingRange, ColorRenderCamera, DepthRange, DepthRenderCamera,
    MakeRenderEngineVtk, ProximityProperties, RenderCameraCore, RenderEngineVtkParams,
)
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.math import SpatialVelocity
from pydrake.multibody.plant import (
    AddMultibodyPlant, CoulombFriction, MultibodyPlantConfig,
)
from pydrake.multibody.tree import SpatialInertia
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.sensors import CameraInfo, RgbdSensor

from dipcom_drake.tasks import pencil, powder
from dipcom_drake.tasks.contact import (
    ContactPatches, GridSamples, PlanarGrid, contact_patches,
    geometry_body_map, sample_patches_on_grid,
)

BOX = (0.05, 0.05, 0.02)  # the compliant tool box [m]
GRAVITY = 9.81


# ---------------------------------------------------------------------------------------
# A tiny hydroelastic scene.
# ---------------------------------------------------------------------------------------
def build_scene(mass=1.0, mu=0.5, box_xy=(0.0, 0.0), task=None, task_params=None,
                representation="polygon", camera=False):
    """A compliant box of ``mass`` resting on a rigid 0.3 x 0.3 m slab whose top is z = 0.
    ``task``: "powder" or "pencil" adds that task system (with visuals) on the slab's top."""
    builder = DiagramBuilder()
    config = MultibodyPlantConfig(time_step=1e-3, contact_model="hydroelastic",
                                  discrete_contact_approximation="lagged",
                                  contact_surface_representation=representation)
    plant, scene_graph = AddMultibodyPlant(config, builder)
    rigid = ProximityProperties()
    AddRigidHydroelasticProperties(0.01, rigid)
    AddContactMaterial(2.0, None, CoulombFriction(mu, mu), rigid)
    slab_id = plant.RegisterCollisionGeometry(plant.world_body(), RigidTransform([0, 0, -0.05]),
                                              Box(0.3, 0.3, 0.1), "slab", rigid)
    plant.RegisterVisualGeometry(plant.world_body(), RigidTransform([0, 0, -0.05]),
                                 Box(0.3, 0.3, 0.1), "slab_visual", [0.95, 0.95, 0.95, 1.0])
    body = plant.AddRigidBody("tool", SpatialInertia.SolidBoxWithMass(mass, *BOX))
    soft = ProximityProperties()
    AddCompliantHydroelasticProperties(0.01, 2e6, soft)
    AddContactMaterial(2.0, None, CoulombFriction(mu, mu), soft)
    tool_id = plant.RegisterCollisionGeometry(body, RigidTransform(), Box(*BOX), "tool", soft)
    plant.Finalize()
    system = None
    if task == "powder":
        system = builder.AddSystem(powder.PowderBed(
            plant, [tool_id], [slab_id], RigidTransform(), 0.0, task_params,
            scene_graph=scene_graph))
    elif task == "pencil":
        system = builder.AddSystem(pencil.PencilMarks(
            plant, [tool_id], [slab_id], RigidTransform(), (0.21, 0.15), task_params,
            scene_graph=scene_graph))
    if system is not None:
        builder.Connect(plant.get_contact_results_output_port(), system.contact_results_input)
        builder.Connect(plant.get_body_poses_output_port(), system.body_poses_input)
        builder.Connect(plant.get_body_spatial_velocities_output_port(),
                        system.body_spatial_velocities_input)
    sensor = None
    if camera:
        scene_graph.AddRenderer("vtk", MakeRenderEngineVtk(RenderEngineVtkParams()))
        core = RenderCameraCore("vtk", CameraInfo(64, 64, np.pi / 4), ClippingRange(0.01, 2.0),
                                RigidTransform())
        X_WC = RigidTransform(RollPitchYaw(np.pi, 0, 0), [0, 0, 0.13 if task == "pencil"
                                                          else 0.07])
        sensor = builder.AddSystem(RgbdSensor(
            scene_graph.world_frame_id(), X_WC, ColorRenderCamera(core, False),
            DepthRenderCamera(core, DepthRange(0.02, 1.9))))
        builder.Connect(scene_graph.get_query_output_port(), sensor.query_object_input_port())
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyMutableContextFromRoot(context)
    plant.SetFreeBodyPose(plant_context, body,
                          RigidTransform([box_xy[0], box_xy[1], 0.5 * BOX[2] - 1e-5]))
    return dict(diagram=diagram, context=context, plant=plant, scene_graph=scene_graph,
                body=body, tool_id=tool_id, slab_id=slab_id, system=system, sensor=sensor)


def set_tool_velocity(scene, w=(0.0, 0.0, 0.0), v=(0.0, 0.0, 0.0)):
    plant = scene["plant"]
    plant.SetFreeBodySpatialVelocity(plant.GetMyMutableContextFromRoot(scene["context"]),
                                     scene["body"], SpatialVelocity(np.array(w), np.array(v)))


def rendered(scene) -> np.ndarray:
    sensor = scene["sensor"]
    image = sensor.color_image_output_port().Eval(sensor.GetMyContextFromRoot(scene["context"]))
    return np.array(image.data[:, :, :3], dtype=float)


# ---------------------------------------------------------------------------------------
# Synthetic contact footprints for the laws.
# ---------------------------------------------------------------------------------------
def uniform_samples(grid: PlanarGrid, pressure: float, speed: float, s: int = 2,
                    cells=None) -> GridSamples:
    """Every lattice point of the chosen cells (default all) at one pressure and speed."""
    cells = np.arange(grid.num_cells) if cells is None else np.asarray(cells)
    cell = np.repeat(cells, s * s)
    return GridSamples(cell, np.full(cell.shape, float(pressure)),
                       np.full(cell.shape, float(speed)), 1.0 / (s * s))


def paraboloid_patch(center, radius, force, velocity, rings=4, sectors=16) -> ContactPatches:
    """A Hertz-like contact: p = p_peak (1 - rho^2 / a^2), p_peak = 2 F / (pi a^2), as a polar
    triangle mesh in a horizontal plane, sliding at ``velocity``."""
    p_peak = 2.0 * force / (np.pi * radius ** 2)
    r = np.linspace(0.0, radius, rings + 1)
    th = np.linspace(0.0, 2 * np.pi, sectors + 1)
    tris = []
    for i in range(rings):
        for j in range(sectors):
            a, b = (r[i], th[j]), (r[i + 1], th[j])
            c, d = (r[i + 1], th[j + 1]), (r[i], th[j + 1])
            tris.extend([[a, b, c], [a, c, d]] if i > 0 else [[a, b, c]])
    P = np.array([[[rr * np.cos(t) + center[0], rr * np.sin(t) + center[1], center[2]]
                   for rr, t in tri] for tri in tris])
    rho2 = (P[:, :, 0] - center[0]) ** 2 + (P[:, :, 1] - center[1]) ** 2
    pv = np.maximum(p_peak * (1.0 - rho2 / radius ** 2), 0.0)
    n = P.shape[0]
    vel = np.tile(np.asarray(velocity, dtype=float), (n, 1))
    return ContactPatches(
        centroid_W=P.mean(axis=1), pressure=pv.mean(axis=1), area=np.zeros(n),
        normal_W=np.tile([0.0, 0.0, 1.0], (n, 1)), slip_velocity_W=vel,
        slip_speed=np.linalg.norm(vel, axis=1), relative_angular_velocity_W=np.zeros((n, 3)),
        relative_velocity_W=vel, triangles_W=P, triangle_pressure=pv,
        triangle_sample=np.arange(n), normal_force=force,
        force_on_a_W=np.array([0.0, 0.0, force]))


def scripted_grinding(force, speed, duration=80.0, on=5.0, off=2.0, circle_radius=0.012,
                      params=None) -> float:
    """Percent fine after an expert-like schedule: circles of ``circle_radius`` at ``speed``
    with ``force`` for ``on`` seconds, lifted for ``off`` seconds, repeated. The contact patch
    follows the pestle measurement in the powder module's docstring (43.5 mm^2 at 15 N, area
    ~ sqrt(F))."""
    params = params or powder.PowderParams()
    layout = powder.make_powder_layout(RigidTransform(), 0.012, params)
    state = powder.initial_powder_state(layout, params)
    dt = params.powder_update_period
    radius = np.sqrt(43.5e-6 * np.sqrt(force / 15.0) / np.pi)
    angle = 0.0
    for step in range(int(round(duration / dt))):
        if (step * dt) % (on + off) >= on:
            continue
        angle += speed / circle_radius * dt
        center = [circle_radius * np.cos(angle), circle_radius * np.sin(angle), 0.012]
        velocity = speed * np.array([-np.sin(angle), np.cos(angle), 0.0])
        samples = sample_patches_on_grid(paraboloid_patch(center, radius, force, velocity),
                                         layout.grid, int(params.powder_supersample))
        state = powder.powder_update(state, samples, layout, params, dt)
    return powder.percent_fine(state)


# ---------------------------------------------------------------------------------------
# Task A: the comminution law and the metric.
# ---------------------------------------------------------------------------------------
def test_comminution_law_matches_hand_computation():
    params = powder.PowderParams()
    layout = powder.make_powder_layout(RigidTransform(), 0.0, params)
    state = powder.initial_powder_state(layout, params)
    p, v, dt, steps = 4.5e5, 0.08, params.powder_update_period, 100
    samples = uniform_samples(layout.grid, p, v, int(params.powder_supersample),
                              layout.grid_of_cell)
    for _ in range(steps):
        state = powder.powder_update(state, samples, layout, params, dt)
    # Hand computation: m_c / m_c0 = exp(-k (p - p0)^a v^b T).
    T = steps * dt
    expected_fine = 1.0 - np.exp(-params.grind_rate * (4.5e5 - 2.5e5) ** 0.5 * 0.08 * T)
    assert powder.fine_fraction(state) == pytest.approx(expected_fine, rel=1e-6)
    assert np.sum(state) == pytest.approx(params.powder_mass, rel=1e-12)


def test_no_motion_or_no_pressure_grinds_nothing():
    params = powder.PowderParams()
    layout = powder.make_powder_layout(RigidTransform(), 0.0, params)
    state0 = powder.initial_powder_state(layout, params)
    cells = layout.grid_of_cell
    for p, v in ((6e5, 0.0), (params.grind_pressure_threshold, 0.2), (1e5, 0.2)):
        state = state0
        for _ in range(50):
            state = powder.powder_update(state, uniform_samples(layout.grid, p, v, 2, cells),
                                         layout, params, 0.02)
        assert powder.fine_fraction(state) == 0.0


def test_stirring_conserves_mass_and_mixes():
    params = powder.PowderParams()
    layout = powder.make_powder_layout(RigidTransform(), 0.0, params)
    n = layout.num_cells
    m_f = np.where(layout.cell_xy[:, 0] > 0, 1.0, 0.0)
    mixed = m_f
    for _ in range(1000):  # 20 s of full stirring
        mixed = powder.stir_step(mixed, layout.edges, params.stir_diffusivity, 0.02,
                                 params.powder_cell_size)
    assert np.sum(mixed) == pytest.approx(np.sum(m_f), rel=1e-12)
    assert np.std(mixed) < 0.15 * np.std(m_f)  # e-folding time R^2 / (3.4 D) = 9 s
    assert layout.num_cells == n


def test_powder_metric_on_constructed_states():
    n = 10
    all_fine = np.concatenate([np.zeros(n), np.ones(n)])
    none_fine = np.concatenate([np.ones(n), np.zeros(n)])
    half = np.concatenate([np.full(n, 0.5), np.full(n, 0.5)])
    assert powder.percent_fine(all_fine) == pytest.approx(100.0)
    assert powder.percent_fine(none_fine) == pytest.approx(0.0)
    assert powder.percent_fine(half) == pytest.approx(50.0)
    np.testing.assert_allclose(powder.cell_fine_fraction(half), 0.5)


def test_scripted_expert_reaches_the_demonstrations_level():
    # 80 s, 5 s of circles then 2 s lifted to look: 57 s of grinding on 12 mm circles at
    # 0.1 m/s, the motion k is calibrated on (powder module docstring).
    expert = scripted_grinding(15.0, 0.1)
    assert 70.0 <= expert <= 85.0
    assert scripted_grinding(15.0, 0.0, duration=20.0) == 0.0     # pressing without moving
    assert scripted_grinding(2.0, 0.1) < 8.0                      # moving, not pressing


# ---------------------------------------------------------------------------------------
# Task B: the erasing and tearing laws and the metrics.
# ---------------------------------------------------------------------------------------
def pencil_layout(params=None):
    return pencil.make_pencil_layout(RigidTransform(), (0.21, 0.15),
                                     params or pencil.PencilParams())


def test_word_is_written_at_the_documented_size():
    params = pencil.PencilParams()
    layout = pencil_layout(params)
    g0 = layout.initial_graphite.reshape(layout.grid.rows, layout.grid.cols)
    marked = g0 >= params.visible_graphite
    cols = np.flatnonzero(marked.any(axis=0))
    width = (cols[-1] - cols[0] + 1) * params.marks_cell_size
    assert 0.100 <= width <= 0.120
    assert 500 < np.count_nonzero(marked) < 3000
    assert g0.max() == pytest.approx(1.0, abs=1e-3) and g0.min() >= 0.0


def test_erasing_law_matches_hand_computation():
    params = pencil.PencilParams()
    layout = pencil_layout(params)
    state = pencil.initial_marks_state(layout)
    p, v, dt, steps = 1.2e4, 0.1, params.marks_update_period, 25
    samples = uniform_samples(layout.grid, p, v, int(params.marks_supersample))
    for _ in range(steps):
        state = pencil.marks_update(state, samples, layout, params, dt)
    T = steps * dt
    ratio = np.exp(-0.01 * (1.2e4 - 2000.0) * 0.1 * T)
    n = layout.num_cells
    np.testing.assert_allclose(state[:n], layout.initial_graphite * ratio, rtol=1e-6)
    assert pencil.percent_erased(state, layout.initial_graphite) == pytest.approx(
        100.0 * (1.0 - ratio), rel=1e-6)
    assert not pencil.paper_damaged(state, params)  # 12 kPa < 32 kPa


def test_no_motion_or_no_pressure_erases_nothing():
    params = pencil.PencilParams()
    layout = pencil_layout(params)
    state0 = pencil.initial_marks_state(layout)
    for p, v in ((2e4, 0.0), (2000.0, 0.2), (500.0, 0.2)):
        state = state0
        for _ in range(20):
            state = pencil.marks_update(state, uniform_samples(layout.grid, p, v), layout,
                                        params, 0.02)
        np.testing.assert_array_equal(state[:layout.num_cells], layout.initial_graphite)


def test_tearing_law_matches_hand_computation():
    params = pencil.PencilParams()
    layout = pencil_layout(params)
    state = pencil.initial_marks_state(layout)
    p, dt, steps = 4.8e4, 0.02, 10
    for _ in range(steps):
        state = pencil.marks_update(state, uniform_samples(layout.grid, p, 0.0), layout, params,
                                    dt)
    n = layout.num_cells
    damage = state[n:].reshape(layout.grid.rows, layout.grid.cols)
    # Far from the sheet's edges the smoothed pressure of a uniform load is the load itself.
    centre = damage[layout.grid.rows // 2, layout.grid.cols // 2]
    assert centre == pytest.approx((4.8e4 / 3.2e4 - 1.0) * steps * dt, rel=1e-6)
    assert pencil.paper_damaged(state, params)
    # 30 kPa everywhere: below the tear pressure, no damage at all.
    state = pencil.marks_update(pencil.initial_marks_state(layout),
                                uniform_samples(layout.grid, 3.0e4, 0.0), layout, params, 1.0)
    assert not np.any(state[n:] > 0)


def test_pencil_metrics_on_constructed_states():
    params = pencil.PencilParams()
    layout = pencil_layout(params)
    g0 = layout.initial_graphite
    n = layout.num_cells
    zeros = np.zeros(n)
    initial = pencil.initial_marks_state(layout)
    erased = np.concatenate([zeros, zeros])
    half = np.concatenate([0.5 * g0, zeros])
    assert pencil.percent_erased(initial, g0) == pytest.approx(0.0)
    assert pencil.percent_erased(erased, g0) == pytest.approx(100.0)
    assert pencil.percent_erased(half, g0) == pytest.approx(50.0)
    assert pencil.marks_success(erased, g0, params)
    assert not pencil.marks_success(initial, g0, params)
    torn = erased.copy()
    torn[n + 5] = params.tear_damage_limit
    assert not pencil.marks_success(torn, g0, params)
    # 98 % of the marked cells erased is not a success.
    marked = np.flatnonzero(g0 >= params.visible_graphite)
    almost = erased.copy()
    almost[marked[:int(0.02 * marked.size) + 1]] = 1.0
    assert not pencil.marks_success(almost, g0, params)


def test_image_metric_agrees_with_state_metric():
    params = pencil.PencilParams()
    layout = pencil_layout(params)
    g0 = layout.initial_graphite
    n = layout.num_cells
    before = pencil.render_top_down(pencil.initial_marks_state(layout), layout, params)
    assert before.dtype == np.uint8 and before.shape == (200, 280)
    x = layout.grid.cell_centers()[:, 0]
    rng = np.random.default_rng(0)
    marked = np.flatnonzero(g0 > 0)
    cases = {
        "all": np.zeros(n),
        "none": g0.copy(),
        "left half": np.where(x < 0.0, 0.0, g0),
        "right third": np.where(x > 0.018, 0.0, g0),
        "random 30 %": np.where(np.isin(np.arange(n), rng.choice(marked, marked.size * 3 // 10,
                                                                 replace=False)), 0.0, g0),
    }
    for name, graphite in cases.items():
        state = np.concatenate([graphite, np.zeros(n)])
        by_state = pencil.percent_erased(state, g0)
        by_image = pencil.percent_erased_from_images(
            before, pencil.render_top_down(state, layout, params), params.image_threshold)
        assert by_image == pytest.approx(by_state, abs=3.0), name
    assert pencil.percent_erased_from_images(before, before) == 0.0


def test_visual_rectangles_cover_the_marks():
    params = pencil.PencilParams()
    layout = pencil_layout(params)
    state = pencil.initial_marks_state(layout)
    rects = pencil.mark_rectangles(state, layout, params)
    assert 0 < len(rects) <= params.visual_max_boxes
    covered = np.zeros((layout.grid.rows, layout.grid.cols), dtype=bool)
    for i0, i1, j0, j1, level in rects:
        assert not covered[i0:i1, j0:j1].any()  # no overlaps
        covered[i0:i1, j0:j1] = True
    visible = (layout.initial_graphite >= params.visible_graphite).reshape(covered.shape)
    np.testing.assert_array_equal(covered, visible)


# ---------------------------------------------------------------------------------------
# Contact extraction on the tiny hydroelastic scene.
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("representation", ["polygon", "triangle"])
def test_contact_patches_weigh_the_resting_box(representation):
    mass = 1.0
    scene = build_scene(mass=mass, representation=representation)
    Simulator(scene["diagram"], scene["context"]).AdvanceTo(0.3)
    plant = scene["plant"]
    plant_context = plant.GetMyContextFromRoot(scene["context"])
    set_tool_velocity(scene, w=(0.0, 0.0, 2.0))
    results = plant.get_contact_results_output_port().Eval(plant_context)
    query = scene["scene_graph"].get_query_output_port().Eval(
        scene["scene_graph"].GetMyContextFromRoot(scene["context"]))
    patches = contact_patches(results, query, [scene["tool_id"]], [scene["slab_id"]], plant,
                              plant_context)
    assert patches.num_samples > 0
    assert patches.normal_force == pytest.approx(mass * GRAVITY, rel=0.02)
    assert patches.force_on_a_W[2] == pytest.approx(mass * GRAVITY, rel=0.02)
    np.testing.assert_allclose(patches.normal_W, np.tile([0, 0, 1.0], (patches.num_samples, 1)),
                               atol=1e-4)  # from the slab (B) into the tool (A)
    assert np.sum(patches.area) == pytest.approx(BOX[0] * BOX[1], rel=1e-6)
    # The centroid pressure is Drake's field evaluated at the centroid.
    surface = results.hydroelastic_contact_info(0).contact_surface()
    field = surface.tri_e_MN() if surface.is_triangle() else surface.poly_e_MN()
    drake_p = [field.EvaluateCartesian(f, surface.centroid(f)) for f in range(surface.num_faces())]
    np.testing.assert_allclose(np.sort(patches.pressure), np.sort(drake_p), rtol=1e-6,
                               atol=1e-6 * max(drake_p))
    # Spinning at 2 rad/s about the box's axis: slip = 2 r at each centroid.
    X = plant.EvalBodyPoseInWorld(plant_context, scene["body"])
    r = np.linalg.norm(patches.centroid_W[:, :2] - X.translation()[:2], axis=1)
    np.testing.assert_allclose(patches.slip_speed, 2.0 * r, atol=2e-3)
    # Swapping the sets flips the normal and the force; the dict lookup gives the same samples.
    swapped = contact_patches(results, geometry_body_map(plant, [scene["tool_id"],
                                                                 scene["slab_id"]]),
                              [scene["slab_id"]], [scene["tool_id"]], plant, plant_context)
    np.testing.assert_allclose(swapped.normal_W, -patches.normal_W)
    np.testing.assert_allclose(swapped.force_on_a_W, -patches.force_on_a_W)
    # The grid footprint carries the same force.
    grid = PlanarGrid(RigidTransform(), -0.05, -0.05, 0.002, 50, 50)
    samples = sample_patches_on_grid(patches, grid, 2)
    footprint_force = np.sum(samples.cell_mean(samples.pressure, grid.num_cells)) * 0.002 ** 2
    assert footprint_force == pytest.approx(mass * GRAVITY, rel=0.02)
    assert np.sum(samples.coverage(grid.num_cells)) * 0.002 ** 2 == pytest.approx(
        BOX[0] * BOX[1], rel=0.01)


def test_contact_patches_ignore_other_geometries():
    scene = build_scene()
    Simulator(scene["diagram"], scene["context"]).AdvanceTo(0.05)
    plant = scene["plant"]
    plant_context = plant.GetMyContextFromRoot(scene["context"])
    results = plant.get_contact_results_output_port().Eval(plant_context)
    inspector = scene["scene_graph"].model_inspector()
    patches = contact_patches(results, inspector, [scene["tool_id"]], [], plant, plant_context)
    assert patches.num_samples == 0 and patches.normal_force == 0.0


# ---------------------------------------------------------------------------------------
# The systems in the tiny scene.
# ---------------------------------------------------------------------------------------
def test_powder_bed_grinds_under_a_spinning_box():
    """A frictionless 1 kg box spinning at w on the bed: every cell sees p = m g / A and slides
    at w r, so (a = b = 1, p0 = 0, no stirring) m_c / m_c0 = exp(-k p w r T)."""
    k, w, T = 0.01, 2.0, 0.5
    params = dict(grind_rate=k, grind_pressure_threshold=0.0, grind_pressure_exponent=1.0,
                  stir_diffusivity=0.0)
    scene = build_scene(mu=0.0, task="powder", task_params=params)
    bed = scene["system"]
    simulator = Simulator(scene["diagram"], scene["context"])
    simulator.AdvanceTo(0.2)
    bed_context = bed.GetMyContextFromRoot(scene["context"])
    assert bed.fine_fraction_output.Eval(bed_context)[0] < 1e-4  # resting: no grinding
    set_tool_velocity(scene, w=(0.0, 0.0, w))
    simulator.AdvanceTo(0.2 + T)
    p = GRAVITY / (BOX[0] * BOX[1])
    r = np.linalg.norm(bed.layout.cell_xy, axis=1)
    expected = 1.0 - np.mean(np.exp(-k * p * w * r * T))
    fine = bed.fine_fraction_output.Eval(bed_context)[0]
    assert fine == pytest.approx(expected, rel=0.03)
    per_cell = bed.cell_fine_fraction_output.Eval(bed_context)
    assert per_cell.shape == (bed.layout.num_cells,)
    assert per_cell[np.argmax(r)] > per_cell[np.argmin(r)]
    for port in (bed.fine_fraction_output, bed.cell_fine_fraction_output):
        for i in range(bed.num_input_ports()):
            assert not bed.HasDirectFeedthrough(i, port.get_index())


def test_pencil_marks_erase_under_a_sliding_box():
    """A frictionless 1 kg box sliding at 0.1 m/s across the word: a cell it passes over
    entirely is rubbed for the box's 50 mm, so G / G0 = exp(-k_e (p - p_min) 0.05)."""
    scene = build_scene(mu=0.0, box_xy=(-0.07, 0.0), task="pencil")
    marks = scene["system"]
    params = marks.params
    simulator = Simulator(scene["diagram"], scene["context"])
    simulator.AdvanceTo(0.1)
    context = marks.GetMyContextFromRoot(scene["context"])
    assert marks.percent_erased_output.Eval(context)[0] < 1e-3
    set_tool_velocity(scene, v=(0.1, 0.0, 0.0))
    simulator.AdvanceTo(1.5)
    graphite = marks.graphite_output.Eval(context)
    g0 = marks.layout.initial_graphite
    xy = marks.layout.grid.cell_centers()
    lane = (np.abs(xy[:, 0]) < 0.03) & (np.abs(xy[:, 1]) < 0.015) & (g0 > 0.5)
    p = GRAVITY / (BOX[0] * BOX[1])
    ratio = np.exp(-params.erase_rate * (p - params.erase_pressure_threshold) * BOX[0])
    np.testing.assert_allclose(graphite[lane] / g0[lane], ratio, rtol=0.05)
    outside = np.abs(xy[:, 1]) > 0.03
    np.testing.assert_array_equal(graphite[outside], g0[outside])
    assert 0.0 < marks.percent_erased_output.Eval(context)[0] < 100.0
    assert marks.paper_damaged_output.Eval(context)[0] == 0.0
    assert marks.success_output.Eval(context)[0] == 0.0


# ---------------------------------------------------------------------------------------
# Visuals: the cameras see the task state change.
# ---------------------------------------------------------------------------------------
def test_powder_visuals_change_the_rendered_image():
    scene = build_scene(box_xy=(0.12, 0.0), task="powder", camera=True)
    bed = scene["system"]
    context = scene["context"]
    before = rendered(scene)
    bed_context = bed.GetMyMutableContextFromRoot(context)
    state = bed.get_state_vector(bed_context)
    n = bed.layout.num_cells
    bed.set_state_vector(bed_context, np.concatenate([np.zeros(n), state[:n] + state[n:]]))
    changed = bed.UpdateVisuals(context)
    assert changed == bed.layout.num_tiles
    after = rendered(scene)
    # The bed fills the middle of the view; coarse brown turned to light tan there.
    centre = (slice(24, 40), slice(24, 40))
    assert after[centre].mean() > before[centre].mean() + 40.0
    np.testing.assert_allclose(before[centre].mean(axis=(0, 1)) / 255.0, powder.COARSE_RGB,
                               atol=0.2)
    assert bed.UpdateVisuals(context) == 0  # nothing changed since
    # No proximity role: the tiles never touch anything.
    inspector = scene["scene_graph"].get_query_output_port().Eval(
        scene["scene_graph"].GetMyContextFromRoot(context)).inspector()
    for gid in inspector.GetAllGeometryIds():
        if inspector.BelongsToSource(gid, bed.visual_source_id):
            assert inspector.GetProximityProperties(gid) is None


def test_pencil_visuals_fade_when_erased():
    scene = build_scene(box_xy=(0.12, 0.0), task="pencil", camera=True)
    marks = scene["system"]
    context = scene["context"]
    before = rendered(scene)
    marks_context = marks.GetMyMutableContextFromRoot(context)
    state = marks.get_state_vector(marks_context)
    n = marks.layout.num_cells
    state[:n] = 0.0
    marks.set_state_vector(marks_context, state)
    assert marks.UpdateVisuals(context) > 0
    after = rendered(scene)
    dark_before = np.count_nonzero(before.mean(axis=2) < 128)
    dark_after = np.count_nonzero(after.mean(axis=2) < 128)
    assert dark_before > 20 and dark_after == 0

"""The simulation cell: every task builds and runs, sensors read physics, cameras see the cell."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from dipcom_drake.cell import build_cell
from dipcom_drake.scenario import TASK_NAMES
from dipcom_drake.scenario_load import load_scenario

G = 9.81
PORTS_PER_ARM = ("actuation", "gripper_width_command")
OUTPUTS_PER_ARM = ("state_estimated", "position_measured", "velocity_estimated",
                   "pose_measured", "wrench_measured", "gripper_width_measured")


def _run(task, duration, cameras=False, overrides=None):
    scenario = load_scenario(task, overrides=overrides)
    cell = build_cell(scenario, cameras=cameras)
    simulator = Simulator(cell.diagram)
    simulator.Initialize()
    simulator.AdvanceTo(duration)
    station_context = cell.station.GetMyContextFromRoot(simulator.get_context())
    return scenario, cell, simulator, station_context


@pytest.mark.parametrize("task", TASK_NAMES)
def test_every_task_builds_and_simulates_50ms(task):
    scenario, cell, simulator, ctx = _run(task, 0.05, cameras=True)
    station = cell.station
    for arm in ("r1", "r2"):
        for name in PORTS_PER_ARM:
            assert station.HasInputPort(f"{arm}.{name}")
        for name in OUTPUTS_PER_ARM:
            assert station.HasOutputPort(f"{arm}.{name}")
        pose = station.GetOutputPort(f"{arm}.pose_measured").Eval(ctx)
        # Held at the start pose: the tcp is where the scenario puts it, to 2 mm.
        assert np.linalg.norm(pose[:3] - scenario.arm(arm).initial_tcp_position) < 2e-3
        assert np.all(np.isfinite(station.GetOutputPort(f"{arm}.wrench_measured").Eval(ctx)))
    for cam in scenario.camera_names:
        assert station.HasOutputPort(f"{cam}.rgb_image")


RAW = "wrench_sensor: {tare: false}"


def test_wrench_sensor_reads_the_held_peg_weight():
    scenario, cell, simulator, ctx = _run("peg", 1.0, overrides=RAW)
    plant = cell.info.plant
    plant_context = plant.GetMyContextFromRoot(simulator.get_context())
    peg_mass = plant.CalcTotalMass(plant_context, [cell.info.object_instances["peg"]])
    wrench = cell.station.GetOutputPort("r1.wrench_measured").Eval(ctx)
    # Tool pointing down: the sensor's z axis points down, the load is the peg's weight.
    assert wrench[2] == pytest.approx(peg_mass * G, rel=0.02)
    assert np.linalg.norm(wrench[:2]) < 0.02 * peg_mass * G


def test_gripper_weight_compensation_is_the_per_body_gravity_wrench_at_any_pose():
    """The sensor subtracts, body by body, each gripper body's weight acting at its centre of
    mass, about the sensor origin, in the sensor frame (the reference below); checked at a
    tilted arm pose, where the torque part is not zero."""
    scenario, cell, simulator, ctx = _run("peg", 0.1, overrides=RAW)
    plant = cell.info.plant
    root = simulator.get_mutable_context()
    plant_context = plant.GetMyMutableContextFromRoot(root)
    arm = cell.info.arm_instances["r1"]
    rng = np.random.default_rng(3)
    q_arm = plant.GetPositions(plant_context, arm) + rng.uniform(-0.6, 0.6, plant.num_positions(arm))
    plant.SetPositions(plant_context, arm, q_arm)
    sensor = cell.station.GetSubsystemByName("arm_sensors")
    sctx = sensor.GetMyContextFromRoot(root)
    # The reference, from the plant: the weld's frame on the gripper is S, the gripper's bodies.
    joint = cell.info.ft_joints["r1"]
    F = sensor.reaction_forces_input.Eval(sctx)[int(joint.index())]
    raw = -np.concatenate([F.translational(), F.rotational()])
    X_WS = joint.frame_on_child().CalcPoseInWorld(plant_context)
    R_SW = X_WS.rotation().inverse()
    expected = raw.copy()
    for index in plant.GetBodyIndices(cell.info.gripper_instances["r1"]):
        body = plant.get_body(index)
        mass = body.default_mass()
        p_SBcm_S = X_WS.inverse() @ (body.body_frame().CalcPoseInWorld(plant_context)
                                     @ body.default_com())
        f_S = R_SW @ (mass * np.asarray(scenario.plant.gravity))
        expected[:3] -= f_S
        expected[3:] -= np.cross(p_SBcm_S, f_S)
    expected += np.concatenate([scenario.wrench_sensor.force_bias,
                                scenario.wrench_sensor.torque_bias])
    got = sensor.wrench_outputs["r1"].Eval(sctx)
    np.testing.assert_allclose(got, expected, atol=1e-9)
    assert np.abs(expected[3:] - raw[3:]).max() > 1e-3  # the tilt gives the torque a part


def test_raw_wrench_includes_the_gripper():
    scenario, cell, simulator, ctx = _run(
        "peg", 1.0, overrides="wrench_sensor: {compensate_gripper_weight: false, tare: false}")
    plant = cell.info.plant
    plant_context = plant.GetMyContextFromRoot(simulator.get_context())
    mass = plant.CalcTotalMass(plant_context, [cell.info.object_instances["peg"],
                                               cell.info.gripper_instances["r1"]])
    wrench = cell.station.GetOutputPort("r1.wrench_measured").Eval(ctx)
    assert wrench[2] == pytest.approx(mass * G, rel=0.02)


def test_the_tare_removes_the_held_tool_and_a_bias_and_leaves_a_drift():
    """Tared at the start in free space, as a hardware driver zeroes its F/T sensor: the held
    peg's weight (friction grasp, settling in the first steps) and a 5 N bias are gone; a
    drift that starts with the episode is not."""
    _, cell, sim, ctx = _run("peg", 1.0, overrides="wrench_sensor: {force_bias: [0, 0, 5]}")
    tared = cell.station.GetOutputPort("r1.wrench_measured").Eval(ctx)
    assert np.abs(tared[:3]).max() < 0.05
    _, cell, sim, ctx = _run("peg", 1.0, overrides=RAW[:-1] + ", force_bias: [0, 0, 5]}")
    raw = cell.station.GetOutputPort("r1.wrench_measured").Eval(ctx)
    assert raw[2] > 5.5  # the peg's weight (about 1 N) and the bias
    rate = 2.0 / 60.0
    _, cell, sim, ctx = _run("grinding", 3.0,
                             overrides="wrench_sensor: {force_drift_rate: %r}" % rate)
    drifted = cell.station.GetOutputPort("r1.wrench_measured").Eval(ctx)
    # The tare window's mean drift (about rate x 0.05 s) is taken off with the pestle's weight.
    assert drifted[2] == pytest.approx(rate * 3.0, abs=rate * 0.1)
    assert np.abs(drifted[:2]).max() < 1e-3


def test_cameras_render_configured_size_and_not_blank():
    scenario, cell, _, ctx = _run("peg", 0.05, cameras=True)
    for cam in scenario.cameras:
        image = cell.station.GetOutputPort(f"{cam.name}.rgb_image").Eval(ctx)
        rgb = np.asarray(image.data)[..., :3]
        assert rgb.shape == (cam.height, cam.width, 3)
        # Not blank: a real scene has spread in colour, not one flat value.
        assert rgb.std() > 5.0, cam.name
        assert len(np.unique(rgb.reshape(-1, 3), axis=0)) > 20, cam.name


@pytest.mark.parametrize("task", TASK_NAMES)
def test_every_task_diagram_builds_with_its_demonstrator_and_draws(task):
    from dipcom_drake.cell import expert_action_source

    scenario = load_scenario(task)
    cell = build_cell(scenario, cameras=True,
                      action_source=expert_action_source(scenario, style=0, seed=0))
    dot = cell.diagram.GetGraphvizString(max_depth=1)
    for name in ("station", "action_interpolator", "scripted_expert", "r1.impedance_controller"):
        assert name in dot


def test_the_graphviz_picture_draws_the_cell_that_runs(tmp_path):
    """`simulate --graphviz` of a learned policy draws policy -> ensemble -> interpolator ->
    safety layer -> controllers (the loop of diagrams/<task>_dipcom.svg); of the scripted
    demonstrator, no safety layer."""
    import re

    from dipcom_drake import simulate

    names = {}
    for policy in ("dipcom", "scripted"):
        path = tmp_path / f"{policy}.dot"
        assert simulate.main(["--task", "peg", "--policy", policy, "--graphviz", str(path),
                              "--no-meshcat"]) == 0
        names[policy] = set(re.findall(r"name=([A-Za-z0-9_.]+)", path.read_text()))
    for name in ("policy", "temporal_ensemble", "action_interpolator", "safety_layer",
                 "r1.impedance_controller", "r2.impedance_controller"):
        assert name in names["dipcom"], name
    assert "scripted_expert" in names["scripted"]
    assert "safety_layer" not in names["scripted"] and "policy" not in names["scripted"]


def test_a_policy_loads_after_the_cameras_rendered():
    """Rendering first and then importing torchvision (which imports triton) used to segfault:
    Mesa's llvmpipe and triton both carry an LLVM. Importing dipcom_drake loads triton first."""
    import subprocess
    import sys

    code = ("from pydrake.systems.analysis import Simulator\n"
            "from dipcom_drake.cell import build_cell, expert_action_source\n"
            "from dipcom_drake.scenario_load import load_scenario\n"
            "sc = load_scenario('peg')\n"
            "cell = build_cell(sc, cameras=True, action_source=expert_action_source(sc, 0, 0))\n"
            "sim = Simulator(cell.diagram); sim.Initialize(); sim.AdvanceTo(0.07)\n"
            "import torchvision\n"
            "print('loaded')\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0 and "loaded" in out.stdout, out.stderr[-2000:]

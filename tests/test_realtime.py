"""Real time: the pieces that make the cell faster keep their behaviour, and the
tools that report the speed work."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from dipcom_drake.cell import build_cell, initial_action
from dipcom_drake.kinematics import make_arm_control_model
from dipcom_drake.scenario_load import load_scenario
from dipcom_drake.systems.impedance_controller import _SLICES, CartesianImpedanceController


def test_controller_runs_once_per_plant_step_just_before_it():
    scenario = load_scenario("grinding")
    assert scenario.controller.period == pytest.approx(0.001)
    model = make_arm_control_model(scenario.arms_by_name["r1"], scenario.plant.gravity,
                                   scenario.objects)
    a0 = initial_action(scenario)
    from dipcom_drake.station import make_station

    _, info = make_station(scenario, cameras=False)
    q0 = info.initial_q["r1"]
    controller = CartesianImpedanceController(model, scenario.controller, q0, a0[:9],
                                              a0[10:16], plant_time_step=0.002)
    context = controller.CreateDefaultContext()
    controller.target_input.FixValue(context, a0[:9])
    controller.stiffness_input.FixValue(context, a0[10:16])
    controller.state_input.FixValue(context, np.concatenate([q0, np.zeros(6)]))
    simulator = Simulator(controller, context)
    simulator.Initialize()
    steps = []
    for t in (0.0005, 0.0015, 0.0025, 0.0035, 0.0105):
        simulator.AdvanceTo(t)
        steps.append(simulator.get_context().get_discrete_state_vector().value()[
            _SLICES["step"]][0])
    # Initialization at 0, then updates at 1, 3, 5, ... ms (the last 1 ms before each step).
    assert steps == [1, 2, 2, 3, 6]
    with pytest.raises(ValueError, match="not a multiple"):
        CartesianImpedanceController(model, scenario.controller, q0, a0[:9], a0[10:16],
                                     plant_time_step=0.0025)


def test_task_visuals_are_one_geometry_per_level():
    from pydrake.geometry import Role

    from dipcom_drake.tasks import pencil, powder

    for task, source in (("eraser", pencil.VISUAL_SOURCE_NAME),
                         ("grinding", powder.VISUAL_SOURCE_NAME)):
        cell = build_cell(load_scenario(task), cameras=False)
        inspector = cell.info.scene_graph.model_inspector()
        names = [inspector.GetName(g) for g in inspector.GetAllGeometryIds(Role.kPerception)
                 if inspector.GetName(g).startswith(source + "/")]
        levels = {name.split("/")[1] for name in names}
        assert 0 < len(names) == len(levels) <= 17, task


def test_simulate_summary_is_short_and_names_the_numbers():
    from dipcom_drake.simulate import format_summary

    result = {"task": "peg", "policy": "scripted", "style": 1, "seed": 3, "sim_time_s": 10.0,
              "wall_time_s": 8.0, "real_time_factor": 1.25,
              "metrics": {"success": 1.0, "max_insertion_depth_mm": 38.0},
              "force": {"r1.contact_normal_force": {"mean_in_contact_N": 1.0, "max_N": 2.5,
                                                    "fraction_in_contact": 0.5}},
              "controller_events": {"wrench_saturated": 0, "torque_clamped": 2},
              "policy_latency": None}
    text = format_summary(result)
    assert len(text.splitlines()) <= 8
    for part in ("peg", "scripted", "success 1", "max_insertion_depth_mm 38", "2.5 N",
                 "torque_clamped 2", "real-time factor 1.25"):
        assert part in text, part
    assert "wrench_saturated" not in text


def test_progress_bar_shows_the_running_real_time_factor():
    from dipcom_drake.simulate import progress_with_rtf

    class Bar:
        n, postfix = 0, ""

        def update(self, k):
            self.n += k

        def set_postfix_str(self, text, refresh=True):
            self.postfix = text

    bar = Bar()
    progress = progress_with_rtf(bar, action_rate=30.0, every=1)
    for k in range(3):
        progress(k, 3)
    assert bar.n == 3 and bar.postfix.startswith("rtf ")


def test_meshcat_opens_on_the_work_area_from_the_front():
    from dipcom_drake.media import MESHCAT_VIEW_OFFSET, work_area

    for task in ("grinding", "eraser", "peg", "peg_cuboid"):
        scenario = load_scenario(task)
        centre = work_area(scenario)
        assert 0.3 < centre[0] < 0.7 and abs(centre[1]) < 0.3 and 0.0 <= centre[2] < 0.3
    offset = np.asarray(MESHCAT_VIEW_OFFSET)
    assert offset[0] > 0 and 0.3 < np.linalg.norm(offset) < 0.6  # front (+x), close


def test_profile_table_names_the_systems_and_the_rest():
    from dipcom_drake.benchmark import profile_sim

    report = profile_sim("peg", 0.1)
    names = [r["system"] for r in report["rows"]]
    assert {"r1.impedance_controller", "r2.impedance_controller",
            "action_interpolator"} <= set(names)
    assert any(n.startswith("Drake C++") for n in names)
    assert any(n.startswith("rendering") for n in names)
    assert sum(r["fraction"] for r in report["rows"]) == pytest.approx(1.0, abs=0.2)


def test_interpolator_outputs_depend_on_time_and_state_only():
    """The interpolated targets are a function of time and the sampled segment: no direct
    feedthrough of the action input (so a new upstream action does not recompute them between
    samples), and the value is the interpolation of the samples, not of the live input."""
    from dipcom_drake.systems.action_interpolator import ActionInterpolator

    scenario = load_scenario("peg")
    a0 = initial_action(scenario)
    interp = ActionInterpolator(scenario.active_arms, 1.0 / 30.0, a0)
    action = interp.action_input.get_index()
    for port in [interp.action_output, *interp.ports.values()]:
        assert not interp.HasDirectFeedthrough(action, port.get_index()), port.get_name()
    simulator = Simulator(interp)
    ctx = simulator.get_mutable_context()
    interp.action_input.FixValue(ctx, a0)
    simulator.Initialize()
    target = a0.copy()
    target[0] += 0.03
    interp.action_input.FixValue(ctx, target)  # a new action arrives between samples
    assert interp.action_output.Eval(ctx)[0] == pytest.approx(a0[0], abs=1e-12)
    simulator.AdvanceTo(0.5 / 30.0)  # sampled as the simulator leaves t = 0; halfway through
    assert interp.action_output.Eval(ctx)[0] == pytest.approx(a0[0] + 0.015, abs=1e-9)


def test_interpolator_gripper_widths_are_the_interpolated_entries():
    """The gripper-width ports (read by the fingers at the plant step) come from a cache of the
    widths alone: bit-equal to the gripper entries of the full interpolation, at every time of
    a segment and after it."""
    from dipcom_drake.layout import GRIPPER, arm_slice
    from dipcom_drake.systems.action_interpolator import ActionInterpolator

    scenario = load_scenario("peg")
    a0 = initial_action(scenario)
    interp = ActionInterpolator(scenario.active_arms, 1.0 / 30.0, a0)
    simulator = Simulator(interp)
    ctx = simulator.get_mutable_context()
    interp.action_input.FixValue(ctx, a0)
    simulator.Initialize()
    target = a0.copy()
    for i in range(len(scenario.active_arms)):
        target[arm_slice(i).start + GRIPPER] -= 0.01 * (i + 1)
    interp.action_input.FixValue(ctx, target)
    widths = []
    for t in np.arange(1, 80) * 1e-3:
        simulator.AdvanceTo(t)
        full = interp.action_output.Eval(ctx)
        for i, arm in enumerate(scenario.active_arms):
            width = interp.ports[f"{arm}.gripper_width"].Eval(ctx)[0]
            assert width == full[arm_slice(i).start + GRIPPER], (t, arm)
            widths.append(width)
    assert len(set(widths)) > 20  # it did move


def test_progress_bars_redraw_rarely_into_log_files():
    """In a terminal a bar redraws in place; into a file or pipe every redraw is a line, so
    there it redraws at most every LOG_REDRAW_S."""
    import io

    from dipcom_drake.progress import LOG_REDRAW_S, redraw_interval

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    assert redraw_interval(io.StringIO()) == LOG_REDRAW_S >= 10
    assert redraw_interval(Terminal()) < 1
    assert redraw_interval(object()) == LOG_REDRAW_S


def _record_call_times(monkeypatch, cls, method: str) -> list:
    """Patches ``cls.method(self, context, value)`` (a calc declared after this) to append the
    context's time to the returned list on every call."""
    calls = []
    original = getattr(cls, method)

    def recording(self, context, value):
        calls.append(context.get_time())
        return original(self, context, value)

    monkeypatch.setattr(cls, method, recording)
    return calls


def test_safety_layer_runs_once_per_plant_step_in_the_cell(monkeypatch):
    """In a cell the layer updates at the controllers' update just before each plant step
    (every 2 ms, 1 ms in) and evaluates its law once there: the plant's step reads the stored
    gripper width, not a second evaluation. Its gripper output is the width of that update."""
    from dipcom_drake.layout import GRIPPER, arm_slice
    from dipcom_drake.systems.safety import SafetyLayer

    calls = _record_call_times(monkeypatch, SafetyLayer, "CalcSafe")
    scenario = load_scenario("peg")
    scenario.driver.kind = "scripted"
    scenario.safety.enabled = True
    cell = build_cell(scenario, cameras=False)
    layer = cell.systems["safety_layer"]
    assert layer.update_period == pytest.approx(scenario.plant.time_step)
    simulator = Simulator(cell.diagram)
    simulator.Initialize()
    calls.clear()
    simulator.AdvanceTo(0.1)
    # 50 plant steps, one evaluation at each update (1, 3, 5, ... ms); at 1 kHz with the
    # plant's re-read it was 150.
    assert 50 <= len(calls) <= 52, len(calls)
    updates = sorted({round(t * 1e3, 6) for t in calls})
    assert all(round(t) % 2 == 1 for t in updates[:20]), updates[:20]
    context = layer.GetMyContextFromRoot(simulator.get_context())
    stored = context.get_discrete_state_vector().value()
    for i, arm in enumerate(scenario.active_arms):
        width = layer.ports[f"{arm}.gripper_width"].Eval(context)[0]
        assert width == stored[arm_slice(i).start + GRIPPER]


def test_arm_sensors_read_the_plant_once_per_plant_step(monkeypatch):
    """Both arms' tcp poses and F/T readings come from one read of the plant's outputs per
    plant step (they change only there), however many systems read them how often."""
    from dipcom_drake.systems.sensors import ArmSensors

    calls = _record_call_times(monkeypatch, ArmSensors, "CalcPlantOutputs")
    scenario = load_scenario("peg")
    scenario.driver.kind = "scripted"
    scenario.safety.enabled = True
    cell = build_cell(scenario, cameras=False)
    simulator = Simulator(cell.diagram)
    simulator.Initialize()
    calls.clear()
    simulator.AdvanceTo(0.1)
    # Read by the safety layer at its update (1, 3, 5 ... ms) and by nobody else in between.
    assert 50 <= len(calls) <= 52, len(calls)
    assert len(set(calls)) == len(calls)
    # The exported ports are the readings' slices.
    context = cell.station.GetMyContextFromRoot(simulator.get_context())
    sensors = cell.station.GetSubsystemByName("arm_sensors")
    for arm in scenario.arms:
        np.testing.assert_array_equal(
            cell.station.GetOutputPort(f"{arm.name}.wrench_measured").Eval(context),
            sensors.wrench_outputs[arm.name].Eval(sensors.GetMyContextFromRoot(
                simulator.get_context())))


def test_cameras_render_from_a_perception_scene_graph(monkeypatch):
    """The perception geometry lives in a second SceneGraph that only the cameras query, so
    its render engine's poses update when a frame is rendered, not at every plant step."""
    from pydrake.geometry import Role

    from dipcom_drake.station import PerceptionPoseMirror

    calls = _record_call_times(monkeypatch, PerceptionPoseMirror, "CalcPoses")
    scenario = load_scenario("peg")
    scenario.driver.kind = "scripted"
    cell = build_cell(scenario, cameras=True, frame_hold=False)
    info = cell.info
    plant_graph, perception = info.scene_graph, info.perception_scene_graph
    assert perception is not None and info.visual_scene_graphs == [plant_graph, perception]
    assert plant_graph.model_inspector().GetAllGeometryIds(Role.kPerception) == []
    assert len(perception.model_inspector().GetAllGeometryIds(Role.kPerception)) > 40
    simulator = Simulator(cell.diagram)
    simulator.Initialize()
    simulator.AdvanceTo(0.1)  # 50 plant steps, no image read
    assert calls == []
    station_context = cell.station.GetMyContextFromRoot(simulator.get_context())
    image = cell.station.GetOutputPort("front.rgb_image").Eval(station_context)
    assert len(calls) == 1
    rgb = np.asarray(image.data)[:, :, :3].reshape(-1, 3)
    assert len(np.unique(rgb, axis=0)) > 50  # the scene, not an empty frame
    assert build_cell(scenario, cameras=False).info.perception_scene_graph is None

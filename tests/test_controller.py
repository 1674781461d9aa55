"""Physics checks of the Cartesian impedance controller in the full cell."""

import numpy as np
import pytest
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import ExternallyAppliedSpatialForce
from pydrake.systems.analysis import Simulator
from pydrake.systems.primitives import ConstantVectorSource

from dipcom_drake.cell import build_cell, initial_action
from dipcom_drake.kinematics import make_arm_control_model
from dipcom_drake.scenario_load import load_scenario
from dipcom_drake.systems.impedance_controller import EVENT_NAMES, CartesianImpedanceController

# The grinding scene with the pestle welded and the tcp in free air above the mortar.
TASK = "grinding"


def _cell_with_constant_action(scenario, action):
    holder = {}

    def source(builder, cell):
        holder["source"] = builder.AddNamedSystem("test_action", ConstantVectorSource(action))
        return holder["source"].get_output_port()

    cell = build_cell(scenario, cameras=False, action_source=source, task_systems=False)
    return cell, holder["source"]


def _tcp_position(cell, context):
    station_context = cell.station.GetMyContextFromRoot(context)
    return cell.station.GetOutputPort("r1.pose_measured").Eval(station_context)[:3].copy()


def _settle_position(stiffness, force_world, duration=2.0):
    scenario = load_scenario(TASK)
    action = initial_action(scenario)
    action[10:13] = stiffness
    action[13:16] = 150.0
    cell, _ = _cell_with_constant_action(scenario, action)
    simulator = Simulator(cell.diagram)
    context = simulator.get_mutable_context()
    plant = cell.info.plant
    gripper = plant.GetBodyByName("gripper_base", cell.info.gripper_instances["r1"])
    push = ExternallyAppliedSpatialForce()
    push.body_index = gripper.index()
    push.p_BoBq_B = [0.0, 0.0, 0.15]  # the tcp
    push.F_Bq_W = SpatialForce(np.zeros(3), np.asarray(force_world, dtype=float))
    cell.station.GetInputPort("applied_spatial_force").FixValue(
        cell.station.GetMyMutableContextFromRoot(context), [push])
    simulator.Initialize()
    simulator.AdvanceTo(duration)
    return _tcp_position(cell, context)


@pytest.mark.parametrize("stiffness", [300.0, 800.0, 1200.0])
def test_static_push_displaces_force_over_stiffness(stiffness):
    force = np.array([6.0, -4.0, 5.0])
    rest = _settle_position(stiffness, np.zeros(3))
    pushed = _settle_position(stiffness, force)
    displacement = pushed - rest
    expected = force / stiffness
    assert np.allclose(displacement, expected, rtol=0.05, atol=0.02 * np.abs(expected).max())


@pytest.mark.parametrize("k_pos,k_rot", [(300.0, 100.0), (800.0, 150.0), (1200.0, 300.0),
                                         (200.0, 100.0)])
def test_step_response_overshoot_below_10_percent(k_pos, k_rot):
    scenario = load_scenario(TASK)
    action = initial_action(scenario)
    action[10:13] = k_pos
    action[13:16] = k_rot
    cell, source = _cell_with_constant_action(scenario, action)
    simulator = Simulator(cell.diagram)
    context = simulator.get_mutable_context()
    simulator.Initialize()
    simulator.AdvanceTo(0.5)
    start = _tcp_position(cell, context)
    step = np.array([0.03, 0.0, -0.02])
    stepped = action.copy()
    stepped[:3] += step
    source.get_mutable_source_value(source.GetMyMutableContextFromRoot(context)).set_value(stepped)
    direction = step / np.linalg.norm(step)
    progress = []
    t = simulator.get_context().get_time()
    for _ in range(200):  # 2 s at 10 ms
        t += 0.01
        simulator.AdvanceTo(t)
        progress.append((_tcp_position(cell, context) - start) @ direction)
    progress = np.array(progress) / np.linalg.norm(step)
    assert progress[-1] == pytest.approx(1.0, abs=0.03)  # reaches the target
    assert progress.max() < 1.10, f"overshoot {100 * (progress.max() - 1):.1f} %"


def _controller_alone():
    scenario = load_scenario(TASK)
    model = make_arm_control_model(scenario.arms_by_name["r1"], scenario.plant.gravity,
                                   scenario.objects)
    action = initial_action(scenario)
    from dipcom_drake.station import make_station

    _, info = make_station(scenario, cameras=False)
    q0 = info.initial_q["r1"]
    controller = CartesianImpedanceController(model, scenario.controller, q0, action[:9],
                                              action[10:16])
    return controller, q0, action, scenario


_KEEP_ALIVE = []


def _step_once(controller, target, stiffness, q0):
    context = controller.CreateDefaultContext()
    controller.target_input.FixValue(context, target)
    controller.stiffness_input.FixValue(context, stiffness)
    controller.state_input.FixValue(context, np.concatenate([q0, np.zeros(6)]))
    # Initializing runs the controller's update once (its initialization event).
    simulator = Simulator(controller, context)
    simulator.Initialize()
    _KEEP_ALIVE.append(simulator)  # the returned context belongs to the simulator
    return simulator.get_context()


def test_non_finite_target_and_stiffness_are_rejected_and_counted():
    controller, q0, action, _ = _controller_alone()
    good = _step_once(controller, action[:9], action[10:16], q0)
    tau_good = controller.actuation_output.Eval(good)
    target = action[:9].copy()
    target[0] = np.nan
    stiffness = action[10:16].copy()
    stiffness[2] = np.inf
    bad = _step_once(controller, target, stiffness, q0)
    tau = controller.actuation_output.Eval(bad)
    events = dict(zip(EVENT_NAMES, controller.events_output.Eval(bad)))
    assert np.all(np.isfinite(tau))
    assert events["rejected_target"] == 1 and events["rejected_stiffness"] == 1
    # It kept its last valid target and stiffness: the same torque as the valid command.
    np.testing.assert_allclose(tau, tau_good, atol=1e-9)


def test_stiffness_is_clamped_and_torque_within_limits():
    controller, q0, action, scenario = _controller_alone()
    target = action[:9].copy()
    target[:3] += [0.5, 0.5, -0.5]  # far away: the wrench saturates
    context = _step_once(controller, target, np.full(6, 1e6), q0)
    events = dict(zip(EVENT_NAMES, controller.events_output.Eval(context)))
    assert events["stiffness_clamped"] == 1 and events["wrench_saturated"] == 1
    wrench = controller.wrench_output.Eval(context)
    assert np.linalg.norm(wrench[:3]) <= scenario.controller.max_force + 1e-9
    assert np.linalg.norm(wrench[3:]) <= scenario.controller.max_torque + 1e-9
    applied = controller.stiffness_output.Eval(context)
    assert np.all(applied[:3] <= scenario.controller.max_translational_stiffness)
    tau = controller.actuation_output.Eval(context)
    limits = np.array([150, 150, 150, 28, 28, 28.0])
    assert np.all(np.abs(tau) <= limits + 1e-9)


def _tracking_lag(damping_reference, speed=0.05, duration=1.2, stiffness=300.0):
    """How far the tcp trails a target moving at `speed` along world x [m], and the lag the
    "twist" law predicts, D v / K with D = 2 sqrt(K Lambda_xx)."""
    from pydrake.systems.primitives import TrajectorySource
    from pydrake.trajectories import PiecewisePolynomial

    scenario = load_scenario(TASK)
    scenario.controller.damping_reference = damping_reference
    action = initial_action(scenario)
    action[10:13] = stiffness
    action[13:16] = 150.0
    moved = action.copy()
    moved[0] += speed * duration
    ramp = PiecewisePolynomial.FirstOrderHold([0.2, 0.2 + duration],
                                              np.column_stack([action, moved]))

    def source(builder, cell):
        return builder.AddNamedSystem("test_ramp", TrajectorySource(ramp)).get_output_port()

    cell = build_cell(scenario, cameras=False, action_source=source, task_systems=False)
    simulator = Simulator(cell.diagram)
    context = simulator.get_mutable_context()
    simulator.Initialize()
    t_end = 0.2 + duration
    simulator.AdvanceTo(t_end)
    controller = cell.systems["r1.controller"]
    state = controller.GetMyContextFromRoot(context).get_discrete_state_vector().value()
    from dipcom_drake.systems.impedance_controller import _SLICES

    target_x = state[_SLICES["target"]][0]
    lambda_x = state[_SLICES["lambda"]][3]  # [angular; linear] order
    predicted = 2.0 * np.sqrt(stiffness * lambda_x) * speed / stiffness
    return target_x - _tcp_position(cell, context)[0], predicted


def test_error_damping_tracks_a_moving_target_twist_damping_trails_it():
    """At 300 N/m a target moving at 5 cm/s: damping the tcp's own twist leaves the tcp D v / K
    behind (the damping force needs a spring force to balance it); damping the twist error
    leaves it on the target, but for the UR5e model's joint damping (0.5-1 N m s/rad, not
    compensated: about 2 mm here against 22 mm)."""
    lag_twist, predicted = _tracking_lag("twist")
    lag_error, _ = _tracking_lag("error")
    assert lag_twist == pytest.approx(predicted, rel=0.2)
    assert predicted > 0.005
    assert abs(lag_error) < 0.15 * lag_twist


def test_target_twist_is_the_targets_motion_clipped():
    controller, q0, action, scenario = _controller_alone()
    previous = action[:9].copy()
    moved = previous.copy()
    moved[:3] += [1e-4, 0.0, -2e-4]  # 0.1 and -0.2 m/s over 1 ms
    twist = controller.target_twist(previous, moved)
    np.testing.assert_allclose(twist, [0, 0, 0, 0.1, 0.0, -0.2], atol=1e-9)
    moved[:3] = previous[:3] + [0.01, 0.0, 0.0]  # 10 m/s: clipped to max_target_speed
    twist = controller.target_twist(previous, moved)
    assert np.linalg.norm(twist[3:]) == pytest.approx(scenario.controller.max_target_speed)


@pytest.mark.parametrize("time_constant", [0.05, 0.0])
def test_error_damping_passes_a_steady_target_motion_but_not_action_jitter(time_constant):
    """Under "error" damping the target's twist V_d is low-passed, so a target
    that jumps back and forth from one 30 Hz action to the next (a learned policy's jitter)
    reaches the arm as a much smaller damping force than its raw finite difference, while a
    steady motion passes. V_d is read from the commanded wrench: with the arm at rest the
    "error" law commands K e + D V_d and the "twist" law K e. The time constant is the
    scenario's ``controller.target_twist_time_constant``: 0 passes the jitter at its raw speed."""
    from dipcom_drake.systems.impedance_controller import _SLICES

    _, q0, action, scenario = _controller_alone()
    scenario.controller.target_twist_time_constant = time_constant
    period = scenario.controller.period
    segment = 1.0 / scenario.controller.action_rate
    loops = {}
    for reference in ("error", "twist"):
        scenario.controller.damping_reference = reference
        model = make_arm_control_model(scenario.arms_by_name["r1"], scenario.plant.gravity,
                                       scenario.objects)
        controller = CartesianImpedanceController(model, scenario.controller, q0, action[:9],
                                                  action[10:16])
        context = controller.CreateDefaultContext()
        controller.stiffness_input.FixValue(context, action[10:16])
        controller.state_input.FixValue(context, np.concatenate([q0, np.zeros(6)]))
        target = controller.target_input.FixValue(context, action[:9])
        simulator = Simulator(controller, context)
        simulator.Initialize()
        loops[reference] = (controller, simulator, target)

    def run(offset_x, t_start, duration):
        """V_d along x at every control step while the target's x is action x + offset_x(t)."""
        vd = []
        for k in range(1, int(round(duration / period)) + 1):
            t = t_start + k * period
            moved = action[:9].copy()
            moved[0] += offset_x(t)
            force = {}
            for reference, (controller, simulator, target) in loops.items():
                target.GetMutableData().set_value(moved)
                simulator.AdvanceTo(t)
                force[reference] = controller.wrench_output.Eval(simulator.get_context())[0]
            x = loops["error"][1].get_context().get_discrete_state_vector().value()
            k_x, lambda_x = x[_SLICES["stiffness"]][0], x[_SLICES["lambda"]][3]
            damping = 2.0 * scenario.controller.damping_ratio * np.sqrt(k_x * lambda_x)
            vd.append((force["error"] - force["twist"]) / damping)
        return np.array(vd)

    # Jitter: +-1 mm, reversing at every action (a triangle wave, 0.06 m/s raw speed).
    amplitude = 0.001
    raw_speed = 2 * amplitude / segment

    def jitter(t):
        phase = (t / segment) % 2.0
        return amplitude * (2.0 * phase - 1.0 if phase < 1.0 else 3.0 - 2.0 * phase)

    vd = run(jitter, 0.0, 1.0)
    if time_constant > 0:
        assert np.abs(vd[500:]).max() < 0.4 * raw_speed
    else:
        assert np.abs(vd[500:]).max() == pytest.approx(raw_speed, rel=0.05)
    # A steady motion at 5 cm/s passes at its speed once the filter has settled.
    vd = run(lambda t: 0.05 * (t - 1.0), 1.0, 0.5)
    assert vd[-1] == pytest.approx(0.05, rel=0.02)

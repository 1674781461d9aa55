"""The whole run of a scenario as one diagram: ``build_cell(scenario)``.

What the scenario's ``driver``, ``faults`` and ``safety`` sections say is built here, around the
station of :mod:`dipcom_drake.station`:

```
 driver ───────────► ActionInterpolator ─► [SafetyLayer] ─► CartesianImpedanceController ─► station
  hold:     the start action  (30 Hz -> 1 kHz)   (safety on)      per active arm; a passive arm:
  scripted: ScriptedExpertSystem                                  JointHoldController
  policy:   [CameraFaults] ─► PolicySystem ─► [ChunkJitter] ─► TemporalEnsemble ─► (action)
            (drop, freeze)    (FaultyPolicy: nan,  (jitter)        │
                 ▲             garbage; delay) ◄── previous_action ┘
            <camera>.rgb_image
```

Sensor faults (wrench noise and bias) go into the station's wrench sensors; the policy faults
only into a learned driver. The action is the 16-D action of every active arm, laid out as
:mod:`dipcom_drake.layout` says. The task's own systems (task state, metrics, visuals) are
added by its :class:`dipcom_drake.tasks.Task`. ``cell.scenario`` is the resolved scenario: the
checkpoint's ensemble settings filled in where the scenario left them null, and whether the
safety layer ran.

An *action source*, a function ``(builder, cell) -> OutputPort``, drives the arms instead of the
scenario's driver where code gives one (teleoperation, replay, tests); the resolved scenario's
driver then says ``custom``.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from dipcom_drake.grasp import squeeze_width
from dipcom_drake.kinematics import make_arm_control_model, pose_to_vector9, rpy_deg_transform
from dipcom_drake.layout import arm_block, pack_action, pack_arm_action, unpack_arm_action
from dipcom_drake.faults import with_chunk_faults
from dipcom_drake.scenario import POLICY_SAMPLING_FIELDS, Scenario
from dipcom_drake.station import StationInfo, make_station
from dipcom_drake.systems.action_interpolator import ActionInterpolator
from dipcom_drake.systems.camera_faults import CameraFaults
from dipcom_drake.systems.chunk_jitter import ChunkJitter
from dipcom_drake.systems.expert_system import ScriptedExpertSystem
from dipcom_drake.systems.impedance_controller import CartesianImpedanceController
from dipcom_drake.systems.joint_hold import JointHoldController
from dipcom_drake.systems.policy_system import PolicySystem
from dipcom_drake.systems.safety import add_safety_layer, safety_config_for
from dipcom_drake.systems.temporal_ensemble import TemporalEnsemble
from dipcom_drake.tasks import TASKS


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
    # The action the driver, interpolator, safety layer and controllers start from
    # (initial_action(scenario); None in a camera rig).
    initial_action: np.ndarray | None = None


def initial_action(scenario: Scenario) -> np.ndarray:
    """The action that holds every active arm at its start pose, high stiffness, holding grip."""
    parts = []
    for arm in scenario.arms:
        if not arm.active:
            continue
        width = squeeze_width(arm, scenario.objects)
        pose = pose_to_vector9(rpy_deg_transform(arm.initial_tcp_rpy_deg,
                                                 arm.initial_tcp_position))
        parts.append(pack_arm_action(pose, width, arm.stiffness_high.diagonal()))
    return pack_action(parts)


def resolved_scenario(scenario: Scenario, policy=None, custom: bool = False) -> Scenario:
    """A copy of `scenario` that says exactly what runs: a learned driver's null ensemble,
    ensemble_k and replan_steps replaced by what `policy` (the loaded checkpoint) uses,
    ``safety.enabled`` true or false, and the driver ``custom`` when code gives the action
    source."""
    run = copy.deepcopy(scenario)
    driver = run.driver
    if custom:
        driver.kind = "custom"
    elif driver.kind == "policy" and policy is not None:
        config = getattr(policy, "config", None)
        if driver.ensemble is None:
            driver.ensemble = getattr(config, "temporal_ensemble", "step")
        if driver.ensemble_k is None:
            driver.ensemble_k = getattr(config, "ensemble_k", 0.01)
        if driver.replan_steps is None:
            driver.replan_steps = int(policy.horizons.Ta)
        for key in POLICY_SAMPLING_FIELDS:
            if getattr(driver, key) is None and hasattr(config, key):
                setattr(driver, key, getattr(config, key))
        # The F/T readings as the policy was trained on them (tared or not).
        run.wrench_sensor.tare = bool(getattr(config, "wrench_tare", run.wrench_sensor.tare))
    run.safety.enabled = scenario.safety_enabled if not custom else bool(scenario.safety.enabled)
    return run


def expert_action_source(scenario: Scenario, style: int, seed: int):
    """An action source running the task's scripted demonstrator in `style`, seeded by `seed`."""
    task = TASKS[scenario.task]
    if task.make_expert is None:
        raise ValueError(f"task {scenario.task!r} has no scripted demonstrator")

    def source(builder, cell: Cell):
        expert = task.make_expert(scenario, style, seed)
        system = builder.AddNamedSystem(
            "scripted_expert",
            ScriptedExpertSystem(expert, scenario.active_arms,
                                 1.0 / scenario.controller.action_rate,
                                 task.task_observation_size))
        for name, port in system.inputs.items():
            builder.Connect(cell.station.GetOutputPort(name), port)
        if system.task_observation_input is not None:
            builder.Connect(cell.task_ports["task_observation"], system.task_observation_input)
        cell.systems["driver"] = system
        cell.task_ports["expert_phase"] = system.phase_output
        return system.action_output

    return source


def add_policy_driver(builder, cell: Cell, policy):
    """PolicySystem -> [ChunkJitter] -> TemporalEnsemble, its camera inputs through
    CameraFaults where frames drop or freeze; returns the ensemble's action. `policy` is what
    the PolicySystem queries: with the scenario's chunk faults, a FaultyPolicy
    (``faults.with_chunk_faults``)."""
    scenario = cell.scenario
    driver, faults, seed = scenario.driver, scenario.faults, scenario.random_seed
    if driver.num_threads is not None:
        import torch

        torch.set_num_threads(driver.num_threads)
    period = 1.0 / scenario.controller.action_rate
    offset = scenario.plant.time_step
    action_dim = policy.spec.action_dim
    system = builder.AddNamedSystem(
        "policy", PolicySystem(policy, policy.spec.arms, policy.spec.cameras, period,
                               driver.replan_steps, policy.horizons.To,
                               delay=driver.delay + faults.delay, noise_seed=driver.noise_seed,
                               offset=offset, action_dim=action_dim))
    ensemble = builder.AddNamedSystem(
        "temporal_ensemble",
        TemporalEnsemble(action_dim, period, cell.initial_action, k=driver.ensemble_k,
                         mode=driver.ensemble))
    cameras = {c.name: c for c in scenario.cameras}
    for name, port in system.inputs.items():
        source = cell.station.GetOutputPort(name)
        camera = name[:-len(".rgb_image")] if name.endswith(".rgb_image") else None
        if faults.camera_faults and camera is not None:
            camera_faults = builder.AddNamedSystem(
                f"{camera}.camera_faults",
                CameraFaults(faults, cameras[camera].fps, seed=seed,
                             stream=list(cameras).index(camera), offset=offset))
            builder.Connect(source, camera_faults.image_input)
            source = camera_faults.image_output
            cell.systems[f"{camera}.camera_faults"] = camera_faults
        builder.Connect(source, port)
    chunks = system.chunk_output
    if faults.jitter > 0:
        jitter = builder.AddNamedSystem("chunk_jitter",
                                        ChunkJitter(faults.jitter, period, seed=seed))
        builder.Connect(chunks, jitter.chunk_input)
        chunks = jitter.chunk_output
        cell.systems["chunk_jitter"] = jitter
    builder.Connect(chunks, ensemble.chunk_input)
    # The policy reads what it commanded (no loop: both ports are state outputs).
    builder.Connect(ensemble.action_output, system.previous_action_input)
    cell.systems["driver"] = system
    cell.systems["temporal_ensemble"] = ensemble
    cell.task_ports["policy_latency"] = system.latency_output
    return ensemble.action_output


def _add_driver(builder, cell: Cell, policy, action_source):
    """The output port of the action that drives the active arms (cell.scenario's driver, or
    `action_source`)."""
    scenario = cell.scenario
    kind = scenario.driver.kind
    if action_source is not None:
        return action_source(builder, cell)
    if kind == "hold":
        return builder.AddNamedSystem(
            "hold_action", ConstantVectorSource(cell.initial_action)).get_output_port()
    if kind == "scripted":
        return expert_action_source(scenario, scenario.driver.style,
                                    scenario.random_seed)(builder, cell)
    if kind == "policy":
        return add_policy_driver(builder, cell, policy)
    raise ValueError(f"driver.kind {kind!r}: build_cell needs an action_source for it")


def load_driver_policy(scenario: Scenario):
    """The learned policy of a scenario whose driver is a checkpoint (else None), checked
    against the scenario's arms and cameras."""
    if scenario.driver.kind != "policy":
        return None
    from dipcom_drake.policy_runner import load_policy_for

    policy, _ = load_policy_for(scenario, scenario.driver.checkpoint,
                                device=scenario.driver.device)
    return policy


def _add_station_and_task(builder, scenario: Scenario, meshcat, cameras: bool, frame_hold: bool,
                          task_systems: bool) -> Cell:
    """The station (its sensors with the scenario's sensor faults) and the task's systems in
    `builder`: the part of a cell that the driver, interpolator and controllers are wired to."""
    station, info = make_station(scenario, meshcat=meshcat, cameras=cameras,
                                 frame_hold=frame_hold)
    builder.AddNamedSystem("station", station)
    cell = Cell(diagram=None, station=station, info=info, scenario=scenario)
    if task_systems:
        cell.task_ports = TASKS[scenario.task].add_systems(builder, cell)
    return cell


def build_camera_rig(scenario: Scenario) -> Cell:
    """The station with its cameras (rendering when read) and the task's systems, without a
    driver or controllers: what :class:`dipcom_drake.frame_renderer.FrameRenderer` renders a
    recording's frames from, in its own process. `scenario` is the recording cell's resolved
    scenario; the rig's geometry is registered in the order ``build_cell`` registers it, so its
    images are the cell's own."""
    builder = DiagramBuilder()
    cell = _add_station_and_task(builder, scenario, None, True, False, True)
    cell.diagram = builder.Build()
    return cell


def build_cell(scenario: Scenario, meshcat: Meshcat | None = None, cameras: bool = True,
               task_systems: bool = True, frame_hold: bool = True, policy=None,
               action_source=None) -> Cell:
    """The diagram of the run `scenario` describes (see the module docstring).

    `policy`: the loaded policy of a ``policy`` driver (None: loaded from driver.checkpoint),
    wrapped first in the scenario's chunk faults; `action_source`: drives the arms instead of
    the scenario's driver. ``frame_hold=False`` renders camera images only when read (see
    ``make_station``)."""
    if action_source is None and policy is None:
        policy = load_driver_policy(scenario)
    policy = with_chunk_faults(policy, scenario.faults, scenario.random_seed)
    scenario = resolved_scenario(scenario, policy, custom=action_source is not None)
    builder = DiagramBuilder()
    cell = _add_station_and_task(builder, scenario, meshcat, cameras, frame_hold, task_systems)
    station, info = cell.station, cell.info
    active = scenario.active_arms
    # Derived once for the wiring: each arm's control model (its held object as payload), which
    # its controller and the safety layer share, and the start action with each active arm's
    # part of it.
    models = {arm.name: make_arm_control_model(arm, scenario.plant.gravity, scenario.objects)
              for arm in scenario.arms}
    cell.initial_action = a0 = initial_action(scenario)
    starts = {n: unpack_arm_action(arm_block(a0, i)) for i, n in enumerate(active)}

    action_port = _add_driver(builder, cell, policy, action_source)
    interpolator = builder.AddNamedSystem(
        "action_interpolator",
        ActionInterpolator(active, 1.0 / scenario.controller.action_rate, a0))
    builder.Connect(action_port, interpolator.action_input)
    cell.systems["action_interpolator"] = interpolator
    targets = interpolator.ports
    if scenario.safety.enabled:
        layer = add_safety_layer(builder, station, interpolator.action_output, scenario,
                                 safety_config_for(scenario, TASKS[scenario.task].workspace),
                                 models, a0)
        cell.systems["safety_layer"] = layer
        targets = layer.ports
    for arm in scenario.arms:
        n = arm.name
        state = station.GetOutputPort(f"{n}.state_estimated")
        if n in active:
            pose0, _, stiffness0 = starts[n]
            controller = builder.AddNamedSystem(
                f"{n}.impedance_controller",
                CartesianImpedanceController(models[n], scenario.controller, info.initial_q[n],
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
                JointHoldController(models[n], info.initial_q[n], scenario.controller.hold_kp,
                                    scenario.controller.hold_kd))
            builder.Connect(state, hold.state_input)
            builder.Connect(hold.actuation_output, station.GetInputPort(f"{n}.actuation"))
            width = builder.AddNamedSystem(
                f"{n}.gripper_hold", ConstantVectorSource([squeeze_width(arm, scenario.objects)]))
            builder.Connect(width.get_output_port(),
                            station.GetInputPort(f"{n}.gripper_width_command"))
            cell.systems[f"{n}.controller"] = hold
    cell.diagram = builder.Build()
    cell.diagram.set_name(f"cell_{scenario.task}")
    return cell

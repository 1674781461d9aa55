"""The robot cell as one Drake Diagram with dotted port names (in the spirit of
``MakeHardwareStation`` of the MIT manipulation course).

``make_station(scenario, meshcat=None)`` builds the MultibodyPlant (two UR5e arms with wrist F/T
sensors and parallel grippers, the table and the task's parts, hydroelastic contact), its
SceneGraph, the cameras (they render from a second, perception-only SceneGraph with the VTK
engine, fed the plant's body poses; see ``_add_perception_scene_graph``), and optional Meshcat
visualization. Policies and controllers connect only to the exported ports, so a hardware
station can export the same ones:

```
                    ┌───────────────────────────────┐
     r1.actuation ─►│                               ├─► r1.state_estimated   (12: q, v)
r1.gripper_width_ ─►│                               ├─► r1.position_measured (6)
          command   │            station            ├─► r1.pose_measured     (9: p_WT, R_WT 6-D)
     r2.actuation ─►│  (MultibodyPlant + SceneGraph ├─► r1.wrench_measured   (6: f, tau in sensor)
r2.gripper_width_ ─►│   + cameras + F/T + Meshcat)  ├─► r1.gripper_width_measured (1)
          command   │                               ├─► r2.… (the same)
                    │                               ├─► <camera>.rgb_image   (ImageRgba8U)
 applied_spatial_ ─►│                               ├─► contact_results, body_poses,
   force (sim only) │                               │   body_spatial_velocities, query_object,
                    │                               │   plant_state (sim only)
                    └───────────────────────────────┘
```

The pose is that of the gripper's ``tcp`` frame (the centre between the finger pads) in the
world. The wrench is expressed in the sensor frame at the flange (z out of the flange).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np
from pydrake.geometry import (
    FramePoseVector, GeometryFrame, GeometryInstance, MakeRenderEngineVtk, Meshcat,
    MeshcatVisualizer, MeshcatVisualizerParams, PerceptionProperties, RenderEngineVtkParams, Role,
    SceneGraph,
)
from pydrake.math import RigidTransform
from pydrake.multibody.meshcat import ContactVisualizer, ContactVisualizerParams
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import (
    AddMultibodyPlant, MultibodyPlant, MultibodyPlantConfig,
)
from pydrake.multibody.tree import JointActuatorIndex, PdControllerGains
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import Demultiplexer, RandomSource, ZeroOrderHold
from pydrake.common.value import AbstractValue
from pydrake.systems.sensors import ImageRgba8U, RgbdSensor
from pydrake.common import RandomDistribution

from dipcom_drake.cameras import RENDERER_NAME, camera_pose, color_camera, depth_camera
from dipcom_drake.faults import wrench_sensor_with_faults
from dipcom_drake.kinematics import (
    GRIPPER_URDF, UR5E_URDF, base_transform, make_arm_control_model,
    rpy_deg_transform, solve_ik,
)
from dipcom_drake.grasp import initial_gripper_width, match_pads_to_held_object
from dipcom_drake.scenario import MODELS_DIR, Scenario
from dipcom_drake.systems.sensors import (
    ArmSensors, GripperCommand, GripperWidthSensor,
)

TABLE_SDF = MODELS_DIR / "scene" / "table.sdf"
# Cameras of at most this many pixels render faster with Mesa's llvmpipe rasterizing in the
# calling thread (LP_NUM_THREADS=0) than with its worker threads: 96 x 96 frames 2.3 against
# 2.7 ms (peg, 3 cameras), 2.8 against 3.6 ms (grinding); from 128 x 128 up the threads win
# (benchmarks/realtime/README.md, version 0.1.8). Images are bit-identical either way.
SINGLE_THREAD_RASTER_PIXELS = 100 * 100
FINGER_PD = PdControllerGains(p=1e4, d=40.0)


@dataclass
class StationInfo:
    """What the builder made, for the code that wires controllers, tasks and tests."""

    plant: MultibodyPlant
    scene_graph: object
    arm_instances: dict = field(default_factory=dict)
    gripper_instances: dict = field(default_factory=dict)
    object_instances: dict = field(default_factory=dict)
    # Joint configuration of each arm at t = 0 (inverse kinematics of the initial tcp pose).
    initial_q: dict = field(default_factory=dict)
    # Gripper opening of each arm at t = 0 [m] (dipcom_drake.grasp.initial_gripper_width).
    initial_gripper_width: dict = field(default_factory=dict)
    # The weld joint of each arm's F/T sensor.
    ft_joints: dict = field(default_factory=dict)
    camera_names: list = field(default_factory=list)
    meshcat: Meshcat | None = None
    # The SceneGraph the cameras render from (holds the perception geometry; None without
    # cameras). See make_station.
    perception_scene_graph: object = None

    @property
    def visual_scene_graphs(self) -> list:
        """The SceneGraphs that task visuals register in: the plant's (Meshcat) and, with
        cameras, the perception one."""
        return [g for g in (self.scene_graph, self.perception_scene_graph) if g is not None]


def add_plant_and_models(builder: DiagramBuilder, scenario: Scenario):
    """Adds the plant with every model, finalized, and returns (plant, scene_graph, info)."""
    config = MultibodyPlantConfig(
        time_step=scenario.plant.time_step,
        contact_model=scenario.plant.contact_model,
        discrete_contact_approximation=scenario.plant.discrete_contact_approximation,
    )
    plant, scene_graph = AddMultibodyPlant(config, builder)
    plant.mutable_gravity_field().set_gravity_vector(scenario.plant.gravity)
    info = StationInfo(plant=plant, scene_graph=scene_graph)

    (table,) = Parser(plant, model_name_prefix="scene").AddModels(str(TABLE_SDF))
    table_body = plant.get_body(plant.GetBodyIndices(table)[0])
    plant.WeldFrames(plant.world_frame(), table_body.body_frame(), RigidTransform())

    for arm in scenario.arms:
        (arm_instance,) = Parser(plant, model_name_prefix=arm.name).AddModels(str(UR5E_URDF))
        (gripper_instance,) = Parser(plant, model_name_prefix=f"{arm.name}_gripper").AddModels(
            str(GRIPPER_URDF))
        plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("base_link", arm_instance),
                         base_transform(arm))
        info.ft_joints[arm.name] = plant.WeldFrames(
            plant.GetFrameByName("tool0", arm_instance),
            plant.GetFrameByName("gripper_base", gripper_instance), RigidTransform())
        # (GetJointActuatorIndices is empty before Finalize: look actuators up by index.)
        for i in range(plant.num_actuators()):
            actuator = plant.get_mutable_joint_actuator(JointActuatorIndex(i))
            if actuator.model_instance() == gripper_instance:
                actuator.set_controller_gains(FINGER_PD)
        info.arm_instances[arm.name] = arm_instance
        info.gripper_instances[arm.name] = gripper_instance

    holders = {a.held_object: a.name for a in scenario.arms if a.held_object}
    initial_tcp = {a.name: rpy_deg_transform(a.initial_tcp_rpy_deg, a.initial_tcp_position)
                   for a in scenario.arms}
    free_poses = {}
    for name, obj in scenario.objects.items():
        (instance,) = Parser(plant, model_name_prefix=name).AddModels(str(MODELS_DIR / obj.model))
        info.object_instances[name] = instance
        body = plant.get_body(plant.GetBodyIndices(instance)[0])
        if obj.mounting == "fixed":
            plant.WeldFrames(plant.world_frame(), body.body_frame(),
                             rpy_deg_transform(obj.rpy_deg, obj.position))
            continue
        X_TO = rpy_deg_transform(obj.grasp_rpy_deg, obj.grasp_position)
        if name in holders:
            holder = holders[name]
            if obj.grasp == "weld":
                tcp = plant.GetFrameByName("tcp", info.gripper_instances[holder])
                plant.WeldFrames(tcp, body.body_frame(), X_TO)
                continue
            free_poses[body] = initial_tcp[holder] @ X_TO
        else:
            free_poses[body] = rpy_deg_transform(obj.rpy_deg, obj.position)
    for name, holder in holders.items():
        if scenario.objects[name].grasp == "friction":
            match_pads_to_held_object(plant, scene_graph, info.object_instances[name],
                                      info.gripper_instances[holder])
    plant.Finalize()
    for body, X_WO in free_poses.items():
        plant.SetDefaultFloatingBaseBodyPose(body, X_WO)

    for arm in scenario.arms:
        model = make_arm_control_model(arm, scenario.plant.gravity)
        q0 = solve_ik(model, initial_tcp[arm.name], arm.seed_q)
        info.initial_q[arm.name] = q0
        plant.SetDefaultPositions(info.arm_instances[arm.name], q0)
        width = initial_gripper_width(arm, scenario.objects)
        info.initial_gripper_width[arm.name] = width
        plant.SetDefaultPositions(info.gripper_instances[arm.name], [0.5 * width, 0.5 * width])
    return plant, scene_graph, info


class PerceptionPoseMirror(LeafSystem):
    """The plant's body poses as the pose input of the perception SceneGraph.

    ```
               ┌──────────────────────┐
    body_poses ┤ PerceptionPoseMirror ├─► poses (FramePoseVector of the mirrored frames)
               └──────────────────────┘
    ```

    Its output depends on its input only and is evaluated when a camera renders, so the
    perception SceneGraph's pose update (and its render engine's) runs once per rendered
    frame, not at every plant step (see ``_add_perception_scene_graph``)."""

    def __init__(self, plant, frames: dict):
        super().__init__()
        self._pairs = [(frame_id, index) for index, frame_id in frames.items()]
        self.body_poses_input = self.DeclareAbstractInputPort(
            "body_poses", plant.get_body_poses_output_port().Allocate())
        self.poses_output = self.DeclareAbstractOutputPort(
            "poses", lambda: AbstractValue.Make(FramePoseVector()), self.CalcPoses,
            prerequisites_of_calc={self.body_poses_input.ticket()})

    def CalcPoses(self, context, output):
        poses = self.body_poses_input.Eval(context)
        value = output.get_mutable_value()
        for frame_id, index in self._pairs:
            value.set_value(frame_id, poses[index])


def _add_perception_scene_graph(builder, plant, scene_graph, camera_bodies=()):
    """A second SceneGraph, with the render engine, that holds the perception geometry.

    The plant's SceneGraph updates the poses of every engine it holds whenever its poses are
    queried, and the contact query does that at every 2 ms plant step: with the VTK engine in
    it, that pose update cost about 75 ms per simulated second in the peg tasks (0.47 s of a
    6 s episode against 0.02 s without cameras), for frames needed at 30 Hz at most. Here each
    body with perception geometry gets a frame in the perception SceneGraph, its perception
    geometries are registered there (same shapes, poses and properties, in the same order) and
    lose that role in the plant's, and a PerceptionPoseMirror feeds the frames the body poses.
    The cameras render the same images except where two surfaces coincide (a pad flat on a
    box peg, the eraser on the paper): there the renderer's draw order, which follows the
    geometry ids, picks the winner (scripted episodes, seed 0: grinding 300 frames and peg
    270 bit-identical; cuboid peg 7 pixels in 1 of 270 frames, eraser 26 pixels in 5 of 840).
    ``camera_bodies`` (the bodies cameras are mounted on) get a frame even without geometry.
    Returns (perception SceneGraph, {body index: frame id})."""
    perception = builder.AddNamedSystem("perception_scene_graph", SceneGraph())
    source = perception.RegisterSource("plant_mirror")
    inspector = scene_graph.model_inspector()
    frames = {}

    def frame_of(body):
        index = int(body.index())
        if index not in frames:
            frames[index] = perception.RegisterFrame(
                source, GeometryFrame(f"{body.name()}_{index}"))
        return frames[index]

    for geometry_id in inspector.GetAllGeometryIds(Role.kPerception):
        body = plant.GetBodyFromFrameId(inspector.GetFrameId(geometry_id))
        instance = GeometryInstance(inspector.GetPoseInFrame(geometry_id),
                                    inspector.GetShape(geometry_id),
                                    inspector.GetName(geometry_id))
        instance.set_perception_properties(
            PerceptionProperties(inspector.GetPerceptionProperties(geometry_id)))
        if body.index() == plant.world_body().index():
            perception.RegisterAnchoredGeometry(source, instance)
        else:
            perception.RegisterGeometry(source, frame_of(body), instance)
        scene_graph.RemoveRole(plant.get_source_id(), geometry_id, Role.kPerception)
    for body in camera_bodies:
        frame_of(body)
    # (The engine after the geometry, as the plant's SceneGraph got it: it takes them in.)
    perception.AddRenderer(RENDERER_NAME, MakeRenderEngineVtk(RenderEngineVtkParams()))
    mirror = builder.AddNamedSystem("perception_pose_mirror", PerceptionPoseMirror(plant, frames))
    builder.Connect(plant.get_body_poses_output_port(), mirror.body_poses_input)
    builder.Connect(mirror.poses_output, perception.get_source_pose_port(source))
    return perception, frames


def make_station(scenario: Scenario, meshcat: Meshcat | None = None,
                 cameras: bool = True, frame_hold: bool = True) -> tuple[Diagram, StationInfo]:
    """Builds the station diagram for `scenario`; returns (diagram, info).

    `cameras=False` leaves the cameras out (faster runs that need no images); the image ports
    are then absent. With `frame_hold` (the default) every camera is sampled at its frame rate
    by a ZeroOrderHold, whoever reads it (what datasets record); `frame_hold=False` exports the
    sensor's image directly, rendered only when and at the time it is read: a policy that
    reads images at 2 of every 8 action steps then renders a quarter of the frames. The wrist
    F/T sensors read with the scenario's sensor faults (``faults.wrench_sensor_with_faults``).
    """
    builder = DiagramBuilder()
    plant, scene_graph, info = add_plant_and_models(builder, scenario)
    info.meshcat = meshcat
    # The F/T sensors read with the scenario's sensor faults (noise, bias, drift).
    wrench_sensor = scenario.wrench_sensor
    if scenario.faults.active:
        wrench_sensor = wrench_sensor_with_faults(wrench_sensor, scenario.faults)

    for arm in scenario.arms:
        n = arm.name
        arm_instance = info.arm_instances[n]
        gripper_instance = info.gripper_instances[n]
        builder.ExportInput(plant.get_actuation_input_port(arm_instance), f"{n}.actuation")
        builder.ExportOutput(plant.get_state_output_port(arm_instance), f"{n}.state_estimated")

        demux = builder.AddNamedSystem(f"{n}.state_demux", Demultiplexer([6, 6]))
        builder.Connect(plant.get_state_output_port(arm_instance), demux.get_input_port())
        builder.ExportOutput(demux.get_output_port(0), f"{n}.position_measured")
        builder.ExportOutput(demux.get_output_port(1), f"{n}.velocity_estimated")

        width = builder.AddNamedSystem(f"{n}.gripper_width_sensor", GripperWidthSensor())
        builder.Connect(plant.get_state_output_port(gripper_instance), width.state_input)
        builder.ExportOutput(width.width_output, f"{n}.gripper_width_measured")
        command = builder.AddNamedSystem(
            f"{n}.gripper_command",
            GripperCommand(fallback_width=info.initial_gripper_width[n]))
        builder.Connect(command.desired_state_output,
                        plant.get_desired_state_input_port(gripper_instance))
        builder.ExportInput(command.width_input, f"{n}.gripper_width_command")
        builder.ExportOutput(plant.get_state_output_port(gripper_instance),
                             f"{n}.gripper_state")

    # Every arm's tcp pose and wrist F/T reading, from one read of the plant's outputs.
    sensors = builder.AddNamedSystem("arm_sensors", ArmSensors(
        plant,
        [(arm.name, plant.GetFrameByName("tcp", info.gripper_instances[arm.name]),
          info.ft_joints[arm.name],
          [plant.get_body(i) for i in plant.GetBodyIndices(info.gripper_instances[arm.name])])
         for arm in scenario.arms],
        scenario.plant.gravity, wrench_sensor))
    builder.Connect(plant.get_reaction_forces_output_port(), sensors.reaction_forces_input)
    builder.Connect(plant.get_body_poses_output_port(), sensors.body_poses_input)
    for arm in scenario.arms:
        n = arm.name
        if sensors.noise_inputs:
            noise = builder.AddNamedSystem(
                f"{n}.wrench_noise",
                RandomSource(RandomDistribution.kGaussian, 6, wrench_sensor.noise_period))
            builder.Connect(noise.get_output_port(), sensors.noise_inputs[n])
        builder.ExportOutput(sensors.pose_outputs[n], f"{n}.pose_measured")
        builder.ExportOutput(sensors.wrench_outputs[n], f"{n}.wrench_measured")

    if cameras and scenario.cameras:
        if max(c.width * c.height for c in scenario.cameras) <= SINGLE_THREAD_RASTER_PIXELS:
            # (Read by Mesa when the first GL context is made, so it holds for the process;
            # a value the user set is kept.)
            os.environ.setdefault("LP_NUM_THREADS", "0")
        # The body each camera is mounted on (its arm's gripper base), None on the world.
        mounts = {c.name: None if c.parent == "world" else plant.GetBodyByName(
                      "gripper_base", info.gripper_instances[c.parent.split(".")[0]])
                  for c in scenario.cameras}
        perception, frames = _add_perception_scene_graph(
            builder, plant, scene_graph, [b for b in mounts.values() if b is not None])
        info.perception_scene_graph = perception
        for cam in scenario.cameras:
            mount = mounts[cam.name]
            parent_id = (perception.world_frame_id() if mount is None
                         else frames[int(mount.index())])
            sensor = builder.AddNamedSystem(
                f"{cam.name}.camera",
                RgbdSensor(parent_id, camera_pose(cam), color_camera(cam), depth_camera(cam)))
            builder.Connect(perception.get_query_output_port(), sensor.query_object_input_port())
            info.camera_names.append(cam.name)
            if not frame_hold:
                builder.ExportOutput(sensor.color_image_output_port(), f"{cam.name}.rgb_image")
                continue
            # Sample the camera at its frame rate (a camera renders only when its image is read;
            # the hold makes that once per frame, whatever reads it and how often).
            hold = builder.AddNamedSystem(
                f"{cam.name}.frame_hold",
                ZeroOrderHold(1.0 / cam.fps, AbstractValue.Make(ImageRgba8U(cam.width,
                                                                             cam.height))))
            builder.Connect(sensor.color_image_output_port(), hold.get_input_port())
            builder.ExportOutput(hold.get_output_port(), f"{cam.name}.rgb_image")

    # Simulation-only ports: disturbances and ground truth for task systems and tests.
    builder.ExportInput(plant.get_applied_spatial_force_input_port(), "applied_spatial_force")
    builder.ExportOutput(plant.get_contact_results_output_port(), "contact_results")
    builder.ExportOutput(plant.get_body_poses_output_port(), "body_poses")
    builder.ExportOutput(plant.get_body_spatial_velocities_output_port(),
                         "body_spatial_velocities")
    builder.ExportOutput(plant.get_state_output_port(), "plant_state")
    builder.ExportOutput(scene_graph.get_query_output_port(), "query_object")

    if meshcat is not None:
        MeshcatVisualizer.AddToBuilder(
            builder, scene_graph, meshcat,
            MeshcatVisualizerParams(publish_period=scenario.visualization.publish_period,
                                    role=Role.kIllustration))
        if scenario.visualization.show_contacts:
            ContactVisualizer.AddToBuilder(
                builder, plant, meshcat,
                ContactVisualizerParams(publish_period=scenario.visualization.publish_period,
                                        newtons_per_meter=200.0))
    diagram = builder.Build()
    diagram.set_name(f"station_{scenario.task}")
    return diagram, info

"""Typed scenarios: one YAML file per task under ``diagrams/``.

A :class:`Scenario` describes a whole run of the cell: the plant, the two UR5e arms (which one
the task uses, where they stand, their stiffness modes from the paper's Table I), what each
gripper holds, the fixed objects, the cameras, the wrench sensors, the controller limits, what
drives the arms (``driver``), the safety layer (``safety``), the injected faults (``faults``)
and the task's own parameters. ``dipcom_drake.cell.build_cell(scenario)`` builds exactly that
run; the command lines load a scenario and apply their flags to it, and the resolved scenario
saved with a run says what ran. Files are loaded strictly
(:mod:`dipcom_drake.scenario_load`, which also checks the task's own keys against the task
registry): an unknown or misspelled key, a value of the wrong type or an out-of-range value
raises :class:`ScenarioError` naming the file and the key.

    scenario = load_scenario("peg")                 # scenario_load: diagrams/peg.yaml
    text = scenario_to_yaml(scenario)               # the resolved scenario, saved with data

This module holds the dataclasses and the checks that need nothing but the scenario: the
structural pass over parsed YAML (:func:`check_structure`: messages with the file, the dotted
key path and a spelling suggestion) and the value checks (:func:`validate_values`); it imports
no task.
"""


import dataclasses
import difflib
import math
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import yaml

from dipcom_drake.faults import FaultConfig

PACKAGE_ROOT = Path(__file__).resolve().parent
REPO_ROOT = PACKAGE_ROOT.parent
DIAGRAMS_DIR = REPO_ROOT / "diagrams"


def project_path(path) -> str:
    """How files are named in saved records (scenarios, train_meta.json, reports): relative to
    the project where they are inside it (the same on every machine), else the absolute path."""
    path = Path(path).resolve()
    try:
        return str(path.relative_to(REPO_ROOT))
    except ValueError:
        return str(path)

MODELS_DIR = REPO_ROOT / "models"

# The named scenarios diagrams/<task>.yaml: the keys of dipcom_drake.tasks.TASKS, in its order
# (written out so that a command line can list them without importing the tasks; a test checks).
TASK_NAMES = ("grinding", "eraser", "peg", "peg_cuboid")
ARM_NAMES = ("r1", "r2")
# What can drive the active arms (DriverConfig.kind).
DRIVER_KINDS = ("hold", "scripted", "policy", "custom")
# Temporal ensembles of a learned policy (DriverConfig.ensemble).
ENSEMBLE_MODES = ("step", "chunk")
# Driver fields that set the policy config field of the same name (null: the checkpoint's).
POLICY_SAMPLING_FIELDS = ("init_noise_scale", "warm_start", "best_of", "latent_scale")


class ScenarioError(ValueError):
    """A scenario file that does not match the schema, with the file and key in the message."""


def _vec(*values: float):
    return field(default_factory=lambda: list(values))


@dataclass
class PlantConfig:
    # MultibodyPlant discrete time step [s]; 1 ms by default.
    time_step: float = 1e-3
    # "hydroelastic_with_fallback" (point contact only where hydroelastic is impossible),
    # "hydroelastic" or "point".
    contact_model: str = "hydroelastic_with_fallback"
    # SAP family approximation; "lagged" or "similar" keep a pressed, sliding tool in contact.
    discrete_contact_approximation: str = "lagged"
    # Gravity vector in the world frame [m/s^2].
    gravity: list[float] = _vec(0.0, 0.0, -9.81)


@dataclass
class StiffnessMode:
    # Translational stiffness of the mode, x y z [N/m].
    position: list[float] = _vec(800.0, 800.0, 800.0)
    # Rotational stiffness of the mode, about x y z [N m/rad].
    rotation: list[float] = _vec(150.0, 150.0, 150.0)

    def diagonal(self) -> list[float]:
        return list(self.position) + list(self.rotation)


@dataclass
class ArmConfig:
    # Arm name used in port names ("r1." / "r2."); R1 and R2 as in the paper's Table I.
    name: str = "r1"
    # True when the task's policy commands this arm; a passive arm is parked and held.
    active: bool = True
    # Position of the arm's base_link in the world [m].
    base_position: list[float] = _vec(0.0, 0.0, 0.0)
    # Orientation of base_link in the world, roll pitch yaw [deg].
    base_rpy_deg: list[float] = _vec(0.0, 0.0, 0.0)
    # Joint configuration used as the inverse-kinematics seed and null-space posture [rad].
    seed_q: list[float] = _vec(0.0, -1.57, 1.57, -1.57, -1.57, 0.0)
    # Initial tool-centre-point position in the world [m].
    initial_tcp_position: list[float] = _vec(0.45, 0.0, 0.3)
    # Initial tool-centre-point orientation in the world, roll pitch yaw [deg].
    initial_tcp_rpy_deg: list[float] = _vec(180.0, 0.0, 0.0)
    # Initial gripper opening [m] (0 to 0.085); a held object overrides it with its width.
    initial_gripper_width: float = 0.085
    # Name of the object held in the gripper at t = 0 (a key of `objects`), or "" for none.
    held_object: str = ""
    # Low stiffness mode (the paper's "low" column).
    stiffness_low: StiffnessMode = field(default_factory=StiffnessMode)
    # High stiffness mode (the paper's "high" column).
    stiffness_high: StiffnessMode = field(default_factory=StiffnessMode)


@dataclass
class ObjectConfig:
    # Model file relative to models/ (SDF or URDF).
    model: str = ""
    # "fixed": welded to the world at `position`/`rpy_deg`; "free": a floating body
    # (a held object's pose comes from its holder's grasp).
    mounting: str = "fixed"
    # Position of the model frame in the world [m] (fixed objects and free objects not held).
    position: list[float] = _vec(0.0, 0.0, 0.0)
    # Orientation of the model frame in the world, roll pitch yaw [deg].
    rpy_deg: list[float] = _vec(0.0, 0.0, 0.0)
    # When held: position of the object's model frame in the gripper's tcp frame [m].
    grasp_position: list[float] = _vec(0.0, 0.0, 0.0)
    # When held: orientation of the object frame in the tcp frame, roll pitch yaw [deg].
    grasp_rpy_deg: list[float] = _vec(0.0, 0.0, 0.0)
    # When held: width of the object between the finger pads [m].
    grasp_width: float = 0.02
    # When held: "friction" (held by the finger pads' contact friction) or "weld" (rigidly
    # attached to the gripper, a faster stand-in for a tool that is never released).
    grasp: str = "friction"


@dataclass
class CameraConfig:
    # Camera name; its image port is "<name>.rgb_image".
    name: str = "front"
    # Frame the camera is attached to: "world" or "<arm>.gripper" (the gripper base).
    parent: str = "world"
    # Camera position in the parent frame [m].
    position: list[float] = _vec(1.2, 0.0, 0.6)
    # Point the optical axis looks at, in the parent frame [m].
    target: list[float] = _vec(0.45, 0.0, 0.1)
    # Direction that appears "up" in the image, in the parent frame.
    up: list[float] = _vec(0.0, 0.0, 1.0)
    # Image width [px]; the policy resolution.
    width: int = 96
    # Image height [px].
    height: int = 96
    # Vertical field of view [deg] (RealSense-like).
    fov_y_deg: float = 58.0
    # Near and far clipping planes [m].
    clipping_near: float = 0.01
    clipping_far: float = 5.0
    # Frame rate [Hz]; images are rendered asynchronously at this rate, as on hardware.
    fps: float = 30.0


@dataclass
class WrenchSensorConfig:
    # Subtract the gravity wrench of the gripper (its known payload), as the UR5e's payload
    # setting does; the reading then shows the held tool and contact only.
    compensate_gripper_weight: bool = True
    # Standard deviation of white noise on the force [N] and torque [N m]; 0 turns noise off.
    force_noise_std: float = 0.0
    torque_noise_std: float = 0.0
    # Constant bias added to force [N] and torque [N m], in the sensor frame.
    force_bias: list[float] = _vec(0.0, 0.0, 0.0)
    torque_bias: list[float] = _vec(0.0, 0.0, 0.0)
    # How often the noise is resampled [s].
    noise_period: float = 1e-3
    # Tare the reading at the start of each episode with the arm in free space, as a hardware
    # driver zeroes its F/T sensor before a task (UR's zero_ftsensor): from then on the mean
    # reading of the first tare_duration seconds is subtracted (the held tool's weight, a
    # constant bias). A learned policy runs with the setting it was trained with.
    tare: bool = True
    # Length of the tare window [s] (sampled every 5 ms; before the first sample the reading
    # at t = 0 is subtracted).
    tare_duration: float = 0.1
    # Slow drift of the force along the sensor z axis, from t = 0 [N/s] (what a tare cannot
    # remove; the `drift` fault sets it).
    force_drift_rate: float = 0.0


@dataclass
class ControllerConfig:
    # Control period of the compliance controller [s] (1 kHz default).
    period: float = 1e-3
    # Rate at which actions (targets) arrive [Hz].
    action_rate: float = 30.0
    # Bounds on every stiffness diagonal entry: translational [N/m], rotational [N m/rad].
    min_translational_stiffness: float = 50.0
    max_translational_stiffness: float = 2000.0
    min_rotational_stiffness: float = 10.0
    max_rotational_stiffness: float = 400.0
    # Largest change of a stiffness entry per second (rate limit at a mode switch) [1/s, as a
    # fraction of max stiffness].
    stiffness_rate_limit: float = 8.0
    # Damping ratio used to derive damping from stiffness and task-space inertia.
    damping_ratio: float = 1.0
    # What the damping acts on: "twist" (-D V, the tcp's own twist: a moving target is
    # resisted too) or "error" (D (V_d - V), the twist error against the target's own motion:
    # the arm tracks a moving target and only deviations are damped, like the mass-spring-damper
    # on the pose error of the paper's compliance controller).
    damping_reference: str = "twist"
    # "error" only: the target twist is clipped to these speeds [m/s], [rad/s].
    max_target_speed: float = 0.5
    max_target_angular_speed: float = 2.0
    # "error" only: time constant of the first-order low-pass on the target twist V_d [s]
    # (0: the raw clipped finite difference), so action-to-action jitter is not passed on.
    target_twist_time_constant: float = 0.05
    # The task-space inertia (for damping) is refreshed every this many control steps.
    inertia_refresh_steps: int = 5
    # Saturation of the commanded wrench: force [N], torque [N m].
    max_force: float = 60.0
    max_torque: float = 10.0
    # Null-space posture stiffness [N m/rad] and damping [N m s/rad].
    nullspace_stiffness: float = 10.0
    nullspace_damping: float = 2.0
    # Joint hold gains used while an arm only holds its pose [N m/rad], [N m s/rad].
    hold_kp: float = 400.0
    hold_kd: float = 40.0
    # Gripper: commanded width is driven by the plant's PD with this force limit [N].
    gripper_force_limit: float = 40.0


@dataclass
class DriverConfig:
    # What drives the active arms: "hold" (their start pose, high stiffness), "scripted" (the
    # task's demonstrator), "policy" (a learned checkpoint) or "custom" (an action source given in
    # code: teleoperation, replay, tests; such a scenario is not built from the file alone).
    kind: str = "hold"
    # scripted: the demonstrator style, 0 to the task's num_styles - 1 (seeded by random_seed).
    style: int = 0
    # policy: a checkpoint directory, or a shipped name "dipcom" / "compact"
    # (models/policies/<task>_<name>).
    checkpoint: str = ""
    # policy: query it every this many action steps; null: the policy's own Ta.
    replan_steps: Optional[int] = None
    # policy: modelled inference delay [s], a chunk is released this long after its observation.
    delay: float = 0.0
    # policy: temporal ensemble "step" (ACT's) or "chunk" (the paper's); null: the checkpoint's.
    ensemble: Optional[str] = None
    # policy: ACT's temporal-ensemble weight exp(-k i); null: the checkpoint's ensemble_k.
    ensemble_k: Optional[float] = None
    # policy: seed of the diffusion noise; null: torch's global generator.
    noise_seed: Optional[int] = 0
    # policy (DIPCOM): standard deviation of the noise the sampler starts from; null: the
    # checkpoint's (1: sampled as trained). Lower values are a low-temperature deployment
    # mode (0: DDIM's deterministic path from the zero chunk); reports name it.
    init_noise_scale: Optional[float] = None
    # policy (DIPCOM): keep consecutive chunks on one plan, a named deployment mode (see
    # DipcomConfig): warm_start in [0, 1) starts each chunk's denoising from the previous
    # chunk's remaining actions, noised; best_of K keeps the one of K draws closest to them.
    # null: the checkpoint's (0 and 1: sampled as trained).
    warm_start: Optional[float] = None
    best_of: Optional[int] = None
    # policy (Comp-ACT): z ~ latent_scale * N(0, I) at inference; null: the checkpoint's (0:
    # ACT's z = 0). Above 0 a named deployment mode, Comp-ACT sampled like DIPCOM.
    latent_scale: Optional[float] = None
    # policy: torch threads for inference; null: torch's setting (1 avoids OpenMP spin-waits).
    num_threads: Optional[int] = 1
    # policy: torch device, e.g. "cuda"; null: cpu.
    device: Optional[str] = None


@dataclass
class SafetySettings:
    # The safety layer between the interpolator and the controllers (dipcom_drake.systems.safety):
    # true, false, or null: on exactly when a learned policy drives.
    enabled: Optional[bool] = None
    # Largest target tcp speed [m/s] (per control period: this times the period).
    max_target_speed: float = 4.0
    # Largest target angular speed [rad/s].
    max_target_angular_speed: float = 3.0
    # A joint closer than this to a limit [rad] is not moved further toward it.
    joint_limit_margin: float = 0.15
    # Measured wrist force norm [N] above which the layer backs off (.inf: never).
    max_contact_force: float = 100.0
    # A back-off lasts this long after the last reading over the limit [s].
    backoff_duration: float = 0.3
    # Largest downward target speed [m/s] while the measured wrist force norm is below
    # approach_contact_force (in free air: the tool lands at most this fast); .inf: no limit.
    max_approach_speed: float = math.inf
    # Force norm [N] at and above which the tool counts as touching (the approach limit is off).
    approach_contact_force: float = 3.0


@dataclass
class TaskConfig:
    # Episode length [s] (the paper's grinding demonstrations are about 80 s).
    episode_duration: float = 20.0
    # Task-specific numbers, documented in each task module (dipcom_drake/tasks/<task>.py).
    params: dict[str, float] = field(default_factory=dict)
    # Ranges of the scene variation each episode seed draws, by key (the fields of the task's
    # variation dataclass, documented in its module; missing keys keep the task's defaults;
    # all zero: the nominal scene of this file, every episode alike).
    variation: dict[str, float] = field(default_factory=dict)
    # Every variation range times this (the test_wide seeds multiply it by 1.5 more).
    variation_scale: float = 1.0
    # eraser: the word written in pencil on the notepad; empty: the paper's "OSX" (a seed's
    # variation may draw other letters, see dipcom_drake/tasks/eraser.py).
    text: str = ""


@dataclass
class VisualizationConfig:
    # Publish period of the Meshcat visualizer [s].
    publish_period: float = 1.0 / 32.0
    # Draw hydroelastic contact forces in Meshcat.
    show_contacts: bool = True


@dataclass
class Scenario:
    # Task name: one of grinding, eraser, peg, peg_cuboid.
    task: str = "peg"
    # Seed of all randomness of a run (sensor noise, demonstrator variations).
    random_seed: int = 0
    plant: PlantConfig = field(default_factory=PlantConfig)
    # The two UR5e arms, R1 then R2.
    arms: list[ArmConfig] = field(default_factory=list)
    # Objects by name: fixed parts (mortar, notepad) and free parts (tools, pegs).
    objects: dict[str, ObjectConfig] = field(default_factory=dict)
    cameras: list[CameraConfig] = field(default_factory=list)
    wrench_sensor: WrenchSensorConfig = field(default_factory=WrenchSensorConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    # What drives the active arms (hold, the scripted demonstrator, a learned policy).
    driver: DriverConfig = field(default_factory=DriverConfig)
    # The safety layer's settings (workspace boxes come from the task, stiffness bounds from the
    # controller).
    safety: SafetySettings = field(default_factory=SafetySettings)
    # Injected faults (dipcom_drake.faults); all zero: none.
    faults: FaultConfig = field(default_factory=FaultConfig)
    task_config: TaskConfig = field(default_factory=TaskConfig)
    visualization: VisualizationConfig = field(default_factory=VisualizationConfig)

    # -- derived views -------------------------------------------------------------------------
    @property
    def arms_by_name(self) -> dict[str, ArmConfig]:
        """The arms keyed by name, in the order of ``arms``."""
        return {a.name: a for a in self.arms}

    def arm(self, name: str) -> ArmConfig:
        arms = self.arms_by_name
        if name not in arms:
            raise KeyError(f"scenario has no arm {name!r}; arms are {list(arms)}")
        return arms[name]

    @property
    def active_arms(self) -> list[str]:
        return [a.name for a in self.arms if a.active]

    @property
    def camera_names(self) -> list[str]:
        return [c.name for c in self.cameras]

    @property
    def safety_enabled(self) -> bool:
        """Whether the safety layer runs: ``safety.enabled``, or for null whether a learned
        policy drives."""
        if self.safety.enabled is not None:
            return bool(self.safety.enabled)
        return self.driver.kind == "policy"


# ------------------------------------------------------------------------------------------------
# Strict checks (the loader, with the task keys: dipcom_drake.scenario_load).


def _type_name(tp) -> str:
    return getattr(tp, "__name__", str(tp))


def check_structure(value, tp, path: str, where: str) -> None:
    """Structural check of parsed YAML `value` against the annotation `tp`."""
    origin = typing.get_origin(tp)
    if origin is typing.Union:  # Optional[T]: null or a T
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None and len(args) < len(typing.get_args(tp)):
            return
        (tp,) = args
        origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ScenarioError(f"{where}: {path or '<top>'} must be a mapping, got {value!r}")
        hints = typing.get_type_hints(tp)
        names = [f.name for f in dataclasses.fields(tp)]
        for key, sub in value.items():
            sub_path = f"{path}.{key}" if path else str(key)
            if key not in names:
                close = difflib.get_close_matches(str(key), names, n=1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                raise ScenarioError(
                    f"{where}: unknown key {sub_path!r}{hint}; allowed keys: {', '.join(names)}"
                )
            check_structure(sub, hints[key], sub_path, where)
        return
    if origin is list:
        (item_tp,) = typing.get_args(tp)
        if not isinstance(value, list):
            raise ScenarioError(f"{where}: {path} must be a list, got {value!r}")
        for i, item in enumerate(value):
            check_structure(item, item_tp, f"{path}[{i}]", where)
        return
    if origin is dict:
        _, val_tp = typing.get_args(tp)
        if not isinstance(value, dict):
            raise ScenarioError(f"{where}: {path} must be a mapping, got {value!r}")
        for key, item in value.items():
            check_structure(item, val_tp, f"{path}.{key}", where)
        return
    ok = {
        float: isinstance(value, (int, float)) and not isinstance(value, bool),
        int: isinstance(value, int) and not isinstance(value, bool),
        bool: isinstance(value, bool),
        str: isinstance(value, str),
    }.get(tp, True)
    if not ok:
        raise ScenarioError(f"{where}: {path} must be {_type_name(tp)}, got {value!r}")


def require(cond: bool, where: str, message: str) -> None:
    if not cond:
        raise ScenarioError(f"{where}: {message}")


def validate_values(s: Scenario, where: str = "<scenario>") -> None:
    """Value checks that a type check cannot do, of every section but the task's own keys
    (those: ``scenario_load.validate_scenario``); raises ScenarioError naming the key."""
    require(s.task in TASK_NAMES, where, f"task {s.task!r} is not one of {TASK_NAMES}")
    require(s.plant.time_step > 0, where, "plant.time_step must be > 0")
    require(
        s.plant.contact_model in ("hydroelastic_with_fallback", "hydroelastic", "point"),
        where,
        f"plant.contact_model {s.plant.contact_model!r} is not supported",
    )
    require(
        s.plant.discrete_contact_approximation in ("lagged", "similar", "sap", "tamsi"),
        where,
        f"plant.discrete_contact_approximation {s.plant.discrete_contact_approximation!r} unknown",
    )
    names = [a.name for a in s.arms]
    require(names == list(ARM_NAMES), where, f"arms must be named {list(ARM_NAMES)}, got {names}")
    c = s.controller
    for i, arm in enumerate(s.arms):
        key = f"arms[{i}]"
        for vec_key, n in (("base_position", 3), ("base_rpy_deg", 3), ("seed_q", 6),
                           ("initial_tcp_position", 3), ("initial_tcp_rpy_deg", 3)):
            require(len(getattr(arm, vec_key)) == n, where, f"{key}.{vec_key} needs {n} values")
        require(0.0 <= arm.initial_gripper_width <= 0.085, where,
                 f"{key}.initial_gripper_width {arm.initial_gripper_width} outside [0, 0.085] m")
        require(arm.held_object == "" or arm.held_object in s.objects, where,
                 f"{key}.held_object {arm.held_object!r} is not a key of objects")
        for mode_key in ("stiffness_low", "stiffness_high"):
            mode: StiffnessMode = getattr(arm, mode_key)
            require(len(mode.position) == 3 and len(mode.rotation) == 3, where,
                     f"{key}.{mode_key} needs 3 position and 3 rotation values")
            for v in mode.position:
                require(c.min_translational_stiffness <= v <= c.max_translational_stiffness,
                         where, f"{key}.{mode_key}.position value {v} outside controller bounds "
                         f"[{c.min_translational_stiffness}, {c.max_translational_stiffness}] N/m")
            for v in mode.rotation:
                require(c.min_rotational_stiffness <= v <= c.max_rotational_stiffness,
                         where, f"{key}.{mode_key}.rotation value {v} outside controller bounds "
                         f"[{c.min_rotational_stiffness}, {c.max_rotational_stiffness}] N m/rad")
    require(any(a.active for a in s.arms), where, "at least one arm must be active")
    for name, obj in s.objects.items():
        key = f"objects.{name}"
        require(obj.model != "", where, f"{key}.model is empty")
        require((MODELS_DIR / obj.model).is_file(), where,
                 f"{key}.model {obj.model!r} not found under {MODELS_DIR}")
        require(obj.mounting in ("fixed", "free"), where,
                 f"{key}.mounting must be 'fixed' or 'free', got {obj.mounting!r}")
        require(obj.grasp in ("friction", "weld"), where,
                 f"{key}.grasp must be 'friction' or 'weld', got {obj.grasp!r}")
        require(0.0 < obj.grasp_width <= 0.085, where, f"{key}.grasp_width outside (0, 0.085]")
    held = [a.held_object for a in s.arms if a.held_object]
    require(len(held) == len(set(held)), where, "two arms hold the same object")
    for name in held:
        require(s.objects[name].mounting == "free", where,
                 f"objects.{name} is held, so its mounting must be 'free'")
    cam_names = [cam.name for cam in s.cameras]
    require(len(cam_names) == len(set(cam_names)), where, f"duplicate camera names {cam_names}")
    for i, cam in enumerate(s.cameras):
        key = f"cameras[{i}]"
        require(cam.parent == "world" or cam.parent in [f"{n}.gripper" for n in ARM_NAMES],
                 where, f"{key}.parent {cam.parent!r} must be 'world' or '<arm>.gripper'")
        require(8 <= cam.width <= 1920 and 8 <= cam.height <= 1080, where,
                 f"{key} image size {cam.width}x{cam.height} out of range")
        require(0 < cam.fov_y_deg < 170, where, f"{key}.fov_y_deg out of range")
        require(cam.fps > 0, where, f"{key}.fps must be > 0")
    require(c.period > 0 and c.action_rate > 0, where, "controller period and rate must be > 0")
    require(c.max_force > 0 and c.max_torque > 0, where, "controller saturation must be > 0")
    require(c.damping_reference in ("twist", "error"), where,
             f"controller.damping_reference must be 'twist' or 'error', got {c.damping_reference!r}")
    require(c.max_target_speed > 0 and c.max_target_angular_speed > 0, where,
             "controller.max_target_speed and max_target_angular_speed must be > 0")
    require(math.isfinite(c.target_twist_time_constant) and 0 <= c.target_twist_time_constant <= 1,
             where, "controller.target_twist_time_constant must be in [0, 1] s, got "
             f"{c.target_twist_time_constant!r}")
    _validate_run(s, where)
    require(s.task_config.episode_duration > 0, where, "task_config.episode_duration must be > 0")
    ws = s.wrench_sensor
    require(ws.force_noise_std >= 0 and ws.torque_noise_std >= 0, where,
             "wrench_sensor noise std must be >= 0")
    for v in list(ws.force_bias) + list(ws.torque_bias) + [ws.force_noise_std]:
        require(math.isfinite(v), where, "wrench_sensor values must be finite")
    require(math.isfinite(ws.force_drift_rate), where,
             f"wrench_sensor.force_drift_rate must be finite, got {ws.force_drift_rate!r}")
    require(math.isfinite(ws.tare_duration) and 0 < ws.tare_duration <= 5.0, where,
             f"wrench_sensor.tare_duration must be in (0, 5] s, got {ws.tare_duration!r}")


def _validate_run(s: Scenario, where: str) -> None:
    """Checks of the driver, safety and faults sections."""
    d = s.driver
    require(d.kind in DRIVER_KINDS, where,
             f"driver.kind {d.kind!r} is not one of {', '.join(DRIVER_KINDS)}")
    require(d.style >= 0, where, f"driver.style must be >= 0, got {d.style}")
    require(d.kind != "policy" or d.checkpoint != "", where,
             "driver.checkpoint is empty (driver.kind 'policy' needs one)")
    require(d.replan_steps is None or d.replan_steps >= 1, where,
             f"driver.replan_steps must be >= 1 or null, got {d.replan_steps}")
    require(math.isfinite(d.delay) and d.delay >= 0, where,
             f"driver.delay must be finite and >= 0, got {d.delay}")
    require(d.ensemble is None or d.ensemble in ENSEMBLE_MODES, where,
             f"driver.ensemble {d.ensemble!r} is not one of {', '.join(ENSEMBLE_MODES)} or null")
    require(d.ensemble_k is None or (math.isfinite(d.ensemble_k) and d.ensemble_k >= 0), where,
             f"driver.ensemble_k must be finite and >= 0 or null, got {d.ensemble_k}")
    require(d.init_noise_scale is None or (math.isfinite(d.init_noise_scale)
                                             and 0 <= d.init_noise_scale <= 1), where,
             f"driver.init_noise_scale must be in [0, 1] or null, got {d.init_noise_scale}")
    require(d.warm_start is None or (math.isfinite(d.warm_start) and 0 <= d.warm_start < 1),
             where, f"driver.warm_start must be in [0, 1) or null, got {d.warm_start}")
    require(d.best_of is None or d.best_of >= 1, where,
             f"driver.best_of must be >= 1 or null, got {d.best_of}")
    require(d.latent_scale is None or (math.isfinite(d.latent_scale) and 0 <= d.latent_scale <= 1),
             where, f"driver.latent_scale must be in [0, 1] or null, got {d.latent_scale}")
    require(d.num_threads is None or d.num_threads >= 1, where,
             f"driver.num_threads must be >= 1 or null, got {d.num_threads}")
    safety = s.safety
    for name in ("max_target_speed", "max_target_angular_speed"):
        value = getattr(safety, name)
        require(math.isfinite(value) and value > 0, where,
                 f"safety.{name} must be finite and > 0, got {value}")
    require(safety.max_contact_force > 0, where,
             f"safety.max_contact_force must be > 0, got {safety.max_contact_force}")
    require(0 <= safety.joint_limit_margin < math.pi, where,
             f"safety.joint_limit_margin must be in [0, pi), got {safety.joint_limit_margin}")
    require(0 <= safety.backoff_duration < math.inf, where,
             f"safety.backoff_duration must be finite and >= 0, got {safety.backoff_duration}")
    require(safety.max_approach_speed > 0, where,
             f"safety.max_approach_speed must be > 0 (.inf: no limit), got {safety.max_approach_speed}")
    require(math.isfinite(safety.approach_contact_force) and safety.approach_contact_force > 0, where,
             f"safety.approach_contact_force must be finite and > 0, got {safety.approach_contact_force}")
    try:
        FaultConfig(**dataclasses.asdict(s.faults))
    except ValueError as e:
        raise ScenarioError(f"{where}: faults: {e}") from None


def scenario_to_yaml(scenario: Scenario) -> str:
    """The resolved scenario as YAML; loads back to an equal Scenario."""
    return yaml.safe_dump(dataclasses.asdict(scenario), sort_keys=False)

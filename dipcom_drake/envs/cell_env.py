"""A task of the two-arm cell as a Gymnasium environment: one ``step`` is one action at the
action rate, through the cell ``build_cell`` makes for every run.

```
 step(action) ─► env_action (ConstantVectorSource, its value in the Context)
                  └─► ActionInterpolator ─► SafetyLayer ─► impedance controllers ─► station
 observation ◄── station: <arm>.pose_measured, .wrench_measured, .gripper_width_measured,
                          <camera>.rgb_image          (task systems: reward, metrics, success)
```

The timeline is the one a learned driver sees in ``evaluate`` (T the action period, dt the
plant step; :class:`dipcom_drake.systems.policy_system.PolicySystem` queries at k T + dt):

```
 t:      dt        T   T+dt       2T  2T+dt     ...  (N-1)T
 reset ──o0                                          o_k: the observation at k T + dt
 step(a0) ─────────a0──o1                            a_k: sampled by the interpolator at (k+1) T
 step(a1) ──────────────────────a1──o2
 rows:   0         1              2      ...  N-1    recorded as evaluate records them
```

An episode of duration D records N = round(D / T) rows at the times evaluate records them, so
``info["metrics"]`` after the last step are the metrics ``evaluate`` reports for the same
actions; it takes N - 1 steps (the action of row N - 1 would act after the episode's end).

Observation: ``<camera>.rgb`` (H, W, 3) uint8 for each camera, ``<arm>.pose`` (9),
``<arm>.wrench`` (6) and ``<arm>.gripper_width`` (1) for each active arm, float64, as the
station measures them (:mod:`dipcom_drake.layout`; the wrench is the only unbounded entry). Action: the active arms' blocks of
(pose 9 | gripper width 1 | stiffness 6), bounded by the scenario's stiffness bounds; the safety
layer and the controllers check it as they check a policy's. Reward: the task's progress over
the step (:mod:`dipcom_drake.envs.progress`). ``terminated``: the task's success
(``Task.success`` of the metrics so far); ``truncated``: the episode's duration reached.
``info``: ``metrics``, ``success``, ``controller_events`` (counts since the episode's start),
``time`` and ``seed``.

``reset(seed=S)`` runs the start, scene variation and diagram randomness of ``evaluate``'s
rollout with seed S (``recording.episode_scenario`` draws them with the task's
``randomize``); without a seed the episode seed comes from the environment's generator.
"""

from __future__ import annotations

import copy
from pathlib import Path

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from dipcom_drake.layout import (
    GRIPPER_DIM, POSITION_DIM, ROT6D_DIM, STIFFNESS_DIM, WRENCH_DIM,
)
from dipcom_drake.scenario import Scenario, scenario_to_yaml
from dipcom_drake.scenario_load import load_scenario
from dipcom_drake.task_lookup import registered_task

# Bounds of a target tcp position in the action space [m] (each axis, world frame); the safety
# layer's workspace boxes are the binding limits.
POSITION_BOUND = 2.0
# Largest gripper opening [m] (the gripper's stroke).
GRIPPER_MAX_WIDTH = 0.085
# Slack of the measured bounds: a unit vector's entries rounded past 1, the finger pads'
# compliance [m].
ROUNDING = 1e-6
GRIPPER_MARGIN = 0.005
# Largest episode seed drawn when reset() is called without one.
MAX_SEED = 2 ** 31 - 1


def env_scenario(base: Scenario, seed: int, cameras=None, image_size=None,
                 duration: float | None = None, safety: bool | None = None) -> Scenario:
    """The scenario of the episode with this seed: evaluate's randomized start and seed
    (``recording.episode_scenario``), then only `cameras` (None: all) at `image_size`, the
    episode `duration` and the safety layer (None: on, as for a learned policy)."""
    from dipcom_drake.recording import episode_scenario

    scenario = episode_scenario(base.task, seed, image_size=None, base=base)
    if cameras is not None:
        keep = set(cameras)
        scenario.cameras = [c for c in scenario.cameras if c.name in keep]
    if image_size is not None:
        for camera in scenario.cameras:
            camera.height, camera.width = (int(v) for v in image_size)
    if duration is not None:
        scenario.task_config.episode_duration = float(duration)
    if scenario.safety.enabled is None:
        scenario.safety.enabled = True if safety is None else bool(safety)
    elif safety is not None:
        scenario.safety.enabled = bool(safety)
    return scenario


def observation_space(scenario: Scenario) -> spaces.Dict:
    """The Dict space of a scenario's observations (see the module docstring)."""
    parts = {}
    for camera in scenario.cameras:
        parts[f"{camera.name}.rgb"] = spaces.Box(0, 255, (camera.height, camera.width, 3),
                                                 np.uint8)
    pose_bound = np.concatenate([np.full(POSITION_DIM, POSITION_BOUND),
                                 np.full(ROT6D_DIM, 1.0 + ROUNDING)])
    for arm in scenario.active_arms:
        parts[f"{arm}.pose"] = spaces.Box(-pose_bound, pose_bound, dtype=np.float64)
        # The F/T reading has no range of its own (a collision reads what it reads).
        parts[f"{arm}.wrench"] = spaces.Box(-np.inf, np.inf, (WRENCH_DIM,), np.float64)
        parts[f"{arm}.gripper_width"] = spaces.Box(-GRIPPER_MARGIN,
                                                   GRIPPER_MAX_WIDTH + GRIPPER_MARGIN,
                                                   (GRIPPER_DIM,), np.float64)
    return spaces.Dict(parts)


def action_space(scenario: Scenario) -> spaces.Box:
    """The Box of the active arms' actions: positions within POSITION_BOUND, 6-D rotation
    entries in [-1, 1], the gripper's stroke, the controller's stiffness bounds."""
    c = scenario.controller
    low_arm = np.concatenate([np.full(POSITION_DIM, -POSITION_BOUND), -np.ones(ROT6D_DIM),
                              [0.0], [c.min_translational_stiffness] * 3,
                              [c.min_rotational_stiffness] * 3])
    high_arm = np.concatenate([np.full(POSITION_DIM, POSITION_BOUND), np.ones(ROT6D_DIM),
                               [GRIPPER_MAX_WIDTH], [c.max_translational_stiffness] * 3,
                               [c.max_rotational_stiffness] * 3])
    assert len(low_arm) == POSITION_DIM + ROT6D_DIM + GRIPPER_DIM + STIFFNESS_DIM
    n = len(scenario.active_arms)
    return spaces.Box(np.tile(low_arm, n), np.tile(high_arm, n), dtype=np.float64)


class DipcomCellEnv(gym.Env):
    """One task of the cell (see the module docstring).

    `task`: a task name (its ``diagrams/<task>.yaml``); `scenario`: a scenario file or a
    Scenario instead (its task is the env's). `cameras`: the cameras observed (None: the
    scenario's), `image_size` (H, W) they render at, `duration` the episode [s] (None: the
    scenario's), `safety` the safety layer (None: on, as for a learned policy in evaluate),
    `render_camera` the camera ``render()`` shows (None: "front" where there is one);
    ``terminate_on_success=False`` runs every episode to its duration, as evaluate does."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(self, task: str | None = None, scenario: str | Path | Scenario | None = None,
                 cameras=None, image_size=None, duration: float | None = None,
                 safety: bool | None = None, render_mode: str | None = None,
                 render_camera: str | None = None, terminate_on_success: bool = True):
        if scenario is None:
            if task is None:
                raise ValueError("DipcomCellEnv needs a task or a scenario")
            scenario = load_scenario(task)
        elif not isinstance(scenario, Scenario):
            scenario = load_scenario(scenario)
        if task is not None and task != scenario.task:
            raise ValueError(f"task {task!r} but the scenario is of task {scenario.task!r}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode {render_mode!r}: only 'rgb_array'")
        self._base = copy.deepcopy(scenario)
        self._options = dict(cameras=None if cameras is None else tuple(cameras),
                             image_size=image_size, duration=duration, safety=safety)
        shape_scenario = env_scenario(self._base, 0, **self._options)
        self.task = scenario.task
        self.observation_space = observation_space(shape_scenario)
        self.action_space = action_space(shape_scenario)
        self.render_mode = render_mode
        names = shape_scenario.camera_names
        if render_camera is None:
            render_camera = "front" if "front" in names else (names[0] if names else None)
        if render_mode is not None and render_camera not in names:
            raise ValueError(f"render_camera {render_camera!r}: the env observes cameras "
                             f"{names}")
        self._render_camera = render_camera
        self._terminate_on_success = bool(terminate_on_success)
        self.metadata = dict(self.metadata,
                             render_fps=float(shape_scenario.controller.action_rate))
        self._cell = None
        self._cell_key = None
        self._cell_systems = {}
        self._episode = None

    # -- the cell of an episode ----------------------------------------------------------------
    @property
    def scenario(self) -> Scenario:
        """The resolved scenario of the current episode (after reset)."""
        if self._episode is None:
            raise RuntimeError("call reset() first")
        return self._episode.cell.scenario

    @property
    def episode_seed(self) -> int:
        """The seed of the current episode (evaluate's rollout seed)."""
        if self._episode is None:
            raise RuntimeError("call reset() first")
        return self._episode.seed

    def episode_log(self):
        """The current episode so far as an :class:`dipcom_drake.episode_log.EpisodeLog` (the rows
        evaluate records: observations without images, actions, task signals, metrics);
        ``recording.episode_from_log`` turns it into a dataset episode."""
        if self._episode is None:
            raise RuntimeError("call reset() first")
        return self._episode.log()

    def start_action(self) -> np.ndarray:
        """The action that holds every active arm at its start pose (high stiffness, holding
        grip): what the arms are given before the first step."""
        from dipcom_drake.cell import initial_action

        return initial_action(self.scenario)

    def _action_source(self, builder, cell):
        from pydrake.systems.primitives import ConstantVectorSource

        from dipcom_drake.cell import initial_action

        source = builder.AddNamedSystem("env_action",
                                        ConstantVectorSource(initial_action(cell.scenario)))
        cell.systems["driver"] = source
        return source.get_output_port()

    def _cell_for(self, scenario: Scenario):
        """The cell of `scenario`, built once per distinct scenario (a reset with the same seed
        reuses it with a fresh context)."""
        from dipcom_drake.cell import build_cell

        key = scenario_to_yaml(scenario)
        if key != self._cell_key:
            self._cell = build_cell(scenario, cameras=bool(scenario.cameras),
                                    frame_hold=False, action_source=self._action_source)
            self._cell_systems = dict(self._cell.systems)
            self._cell_key = key
        # Simulation-loop state kept with the cell (the visual redraw clocks) starts afresh.
        self._cell.systems = dict(self._cell_systems)
        return self._cell

    # -- Gymnasium API -------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is None:
            seed = int(self.np_random.integers(MAX_SEED))
        scenario = env_scenario(self._base, int(seed), **self._options)
        self._episode = _Episode(self._cell_for(scenario), int(seed),
                                 self._terminate_on_success)
        obs = self._episode.observation()
        self._last_obs = obs
        return obs, self._episode.info()

    def step(self, action):
        if self._episode is None:
            raise RuntimeError("call reset() before step()")
        action = np.asarray(action, dtype=float)
        if action.shape != self.action_space.shape:
            raise ValueError(f"action of shape {action.shape}; the env takes "
                             f"{self.action_space.shape}")
        reward, terminated, truncated = self._episode.step(action)
        obs = self._episode.observation()
        self._last_obs = obs
        return obs, reward, terminated, truncated, self._episode.info()

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() without a render_mode (make the env with "
                            "render_mode='rgb_array')")
            return None
        if self._episode is None:
            raise RuntimeError("call reset() before render()")
        return self._last_obs[f"{self._render_camera}.rgb"].copy()

    def close(self):
        self._episode = None
        self._cell = None
        self._cell_key = None


class _Episode:
    """The simulator of one episode in a cell and its StepRecorder (what evaluate records)."""

    def __init__(self, cell, seed: int, terminate_on_success: bool = True):
        from pydrake.common import RandomGenerator
        from pydrake.systems.analysis import Simulator

        from dipcom_drake.episode_log import StepRecorder

        scenario = cell.scenario
        self.cell, self.seed = cell, seed
        self.terminate_on_success = terminate_on_success
        self.task = registered_task(scenario.task)
        self.period = 1.0 / scenario.controller.action_rate
        self.dt = scenario.plant.time_step
        self.rows = int(round(scenario.task_config.episode_duration / self.period))
        if self.rows < 2:
            raise ValueError(f"episode of {scenario.task_config.episode_duration} s: less than "
                             f"two action periods")
        self.simulator = Simulator(cell.diagram)
        context = self.simulator.get_mutable_context()
        cell.diagram.SetRandomContext(context, RandomGenerator(seed))
        self.simulator.Initialize()
        self.recorder = StepRecorder(cell, record_images=False)
        self.recorder.start(self.simulator)
        source = cell.systems["driver"]
        self._source = source
        self._station = cell.station
        self._obs_ports = {}
        for cam in scenario.camera_names:
            self._obs_ports[f"{cam}.rgb"] = cell.station.GetOutputPort(f"{cam}.rgb_image")
        for arm in scenario.active_arms:
            for key, port in (("pose", "pose_measured"), ("wrench", "wrench_measured"),
                              ("gripper_width", "gripper_width_measured")):
                self._obs_ports[f"{arm}.{key}"] = cell.station.GetOutputPort(f"{arm}.{port}")
        from dipcom_drake.envs.progress import PROGRESS

        self._progress = PROGRESS[scenario.task]
        # Row 0 (at one plant step: the first F/T reading), then the first observation.
        self._advance_to(self.dt)
        self._obs = self._read_observation()
        self._record_row()
        self._update_metrics()
        self.done = False

    def _advance_to(self, t: float) -> None:
        if t > self.simulator.get_context().get_time():
            self.simulator.AdvanceTo(t)

    def _read_observation(self) -> dict:
        context = self._station.GetMyContextFromRoot(self.simulator.get_context())
        obs = {}
        for key, port in self._obs_ports.items():
            value = port.Eval(context)
            if key.endswith(".rgb"):
                obs[key] = np.array(value.data[:, :, :3], dtype=np.uint8)
            else:
                obs[key] = np.array(value, dtype=np.float64)
        return obs

    def _record_row(self) -> None:
        """Row k at time k T (row 0 at dt), as episode_log.record_steps records it."""
        context = self.simulator.get_mutable_context()
        k = len(self.recorder)
        if self.task.between_steps is not None:
            self.task.between_steps(self.cell, context)
        self.recorder.record(self.simulator, k * self.period)

    def log(self):
        return self.recorder.log(self.simulator.get_context(), style=0, seed=self.seed,
                                 policy_name="gymnasium")

    def _update_metrics(self) -> None:
        """The task's metrics and the controller events of the rows recorded so far."""
        log = self.log()
        # As evaluate reports them: a metric that was never measured (NaN) is None.
        self.metrics = {k: float(v) if np.isfinite(v) else None for k, v in log.metrics.items()}
        self.success = bool(self.task.success(log.metrics))
        self.events = dict(log.events)

    def _progress_of_row(self, i: int) -> float:
        return self._progress({k: v[i] for k, v in self.recorder.signals.items()})

    def observation(self) -> dict:
        return {k: v.copy() for k, v in self._obs.items()}

    def step(self, action: np.ndarray) -> tuple[float, bool, bool]:
        if self.done:
            raise RuntimeError("the episode is over: call reset()")
        context = self.simulator.get_mutable_context()
        source_context = self._source.GetMyMutableContextFromRoot(context)
        self._source.get_mutable_source_value(source_context).set_value(action)
        k = len(self.recorder)
        self._advance_to(k * self.period)
        self._record_row()
        self._update_metrics()
        reward = self._progress_of_row(k) - self._progress_of_row(k - 1)
        terminated = self.success and self.terminate_on_success
        truncated = len(self.recorder) >= self.rows
        self.done = terminated or truncated
        if not self.done:
            self._advance_to(k * self.period + self.dt)
        self._obs = self._read_observation()
        return float(reward), terminated, truncated

    def info(self) -> dict:
        return {"metrics": dict(self.metrics), "success": self.success,
                "controller_events": dict(self.events),
                "time": float(self.simulator.get_context().get_time()), "seed": self.seed}

"""Teleoperate the active arm(s) from the Meshcat page and record demonstrations.

    python -m dipcom_drake.teleop --task peg --out outputs/peg_human.h5
    python -m dipcom_drake.teleop --task grinding --out outputs/grinding_human.h5 \\
        --duration-limit 80

Like the paper's VR teleoperation: the operator gives each active arm's tool-centre-point pose and
gripper width (Meshcat sliders: x y z in the world, roll pitch yaw about the world axes around the
start orientation), and switches the arm between its two stiffness modes (the scenario's
stiffness_low / stiffness_high) with a button or its key (1 for r1, 2 for r2). Buttons Start /
Stop / Save / Discard record an episode: while started, observations and actions are logged at
the action rate, as :func:`dipcom_drake.rollout.run_episode` logs them; Save appends the
episode to the dataset (style -1 = human, the task's metrics and success) and resets the scene;
Discard drops it and resets the scene.

The pieces, testable without a browser:

```
  GUI loop (MeshcatTeleop.poll)     ┌───────────────────┐   action (16 n)
  or code ──► TeleopSession ──────► │ TeleopCommand     │ ◄── read every action period by
              set_pose / step / …   │ (plain object)    │     TeleopActionSystem (state in
                                    └───────────────────┘     its Context) ──► cell
```
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
from pydrake.common import RandomGenerator
from pydrake.math import RollPitchYaw, RotationMatrix
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import LeafSystem

from dipcom_drake import cli_checks
from dipcom_drake.cell import build_cell
from dipcom_drake.recording import HUMAN_STYLE, dataset_spec, episode_attrs, episode_from_log
from dipcom_drake.data import DatasetWriter
from dipcom_drake.episode_log import StepRecorder
from dipcom_drake.grasp import squeeze_width
from dipcom_drake.kinematics import pose_to_vector9, rpy_deg_transform
from dipcom_drake.scenario import TASK_NAMES, Scenario
from dipcom_drake.tasks import TASKS

class TeleopCommand:
    """What the operator commands now, per active arm: tcp pose, gripper width, stiffness mode.

    A plain object outside the diagram (the teleoperation device): the GUI loop or code writes
    it, :class:`TeleopActionSystem` reads it once per action period.
    """

    def __init__(self, scenario: Scenario):
        self._arms = {arm.name: arm for arm in scenario.arms if arm.active}
        self._objects = scenario.objects
        self.arms = list(self._arms)
        self.reset()

    def reset(self) -> None:
        """Back to every arm's start pose, holding grip and high stiffness (the cell's start)."""
        self.position, self.rpy_deg, self.gripper_width, self.mode = {}, {}, {}, {}
        for name, arm in self._arms.items():
            self.position[name] = np.array(arm.initial_tcp_position, dtype=float)
            self.rpy_deg[name] = np.array(arm.initial_tcp_rpy_deg, dtype=float)
            self.gripper_width[name] = float(squeeze_width(arm, self._objects))
            self.mode[name] = "high"

    def stiffness(self, arm: str) -> np.ndarray:
        config = self._arms[arm]
        mode = config.stiffness_low if self.mode[arm] == "low" else config.stiffness_high
        return np.asarray(mode.diagonal(), dtype=float)

    def action(self) -> np.ndarray:
        """The 16-D action per active arm: [pose 9 | gripper width 1 | stiffness diagonal 6]."""
        parts = []
        for arm in self.arms:
            X = rpy_deg_transform(self.rpy_deg[arm], self.position[arm])
            parts.append(np.concatenate([pose_to_vector9(X), [self.gripper_width[arm]],
                                         self.stiffness(arm)]))
        return np.concatenate(parts)


class TeleopActionSystem(LeafSystem):
    """The operator's command as the cell's action source.

    ```
                 ┌────────────────────┐
    (reads the   │ TeleopActionSystem ├─► action (16 per active arm)
     command)    └────────────────────┘
    ```

    Every action period (and at initialization) an unrestricted update copies the command's
    current action into discrete state; the output is that state. So the diagram sees the
    operator only at the action rate, and a Context holds all that the system changes.
    """

    def __init__(self, command: TeleopCommand, period: float):
        super().__init__()
        self._command = command
        initial = command.action()
        self._action_index = self.DeclareDiscreteState(initial)
        self.DeclarePeriodicUnrestrictedUpdateEvent(float(period), 0.0, self.Update)
        self.DeclareInitializationUnrestrictedUpdateEvent(self.Update)
        self.action_output = self.DeclareStateOutputPort("action", self._action_index)

    def Update(self, context, state):
        action = np.asarray(self._command.action(), dtype=float)
        if not np.all(np.isfinite(action)):  # keep the last finite command
            return
        state.get_mutable_discrete_state(self._action_index).set_value(action)


def teleop_action_source(command: TeleopCommand, period: float):
    """An action source (see dipcom_drake.cell) driven by `command`."""

    def source(builder, cell):
        system = builder.AddNamedSystem("teleop", TeleopActionSystem(command, period))
        cell.systems["driver"] = system
        return system.action_output

    return source


class TeleopSession:
    """A teleoperated cell: set the command, advance the simulation, record and save episodes.

        session = TeleopSession(scenario, out="outputs/peg_human.h5")
        session.start()
        session.set_pose("r1", xyz, rpy_deg); session.step(2.0)
        session.toggle_stiffness("r1"); session.step(1.0)
        session.stop(); session.save()          # or discard()
        session.close()

    Time advances in whole action periods. ``start()`` takes the first sample at the current
    time and every later period boundary adds one; ``duration_limit`` [s] stops a recording by
    itself. ``save()`` and ``discard()`` reset the scene (and the command) to the start, with the
    next seed (base seed + episodes begun) for the sensor noise.
    """

    def __init__(self, scenario: Scenario, out: str | None = None, meshcat=None,
                 cameras: bool = True, record_images: bool = True, seed: int | None = None,
                 duration_limit: float | None = None):
        self.scenario = scenario
        self.task = TASKS[scenario.task]
        self.period = 1.0 / scenario.controller.action_rate
        self.base_seed = scenario.random_seed if seed is None else int(seed)
        self.duration_limit = duration_limit
        record_images = cameras and record_images
        self.spec = dataset_spec(scenario, images=record_images)
        # The dataset is opened first: a bad path fails before anything is built.
        self._writer = DatasetWriter(out, self.spec, mode="a") if out is not None else None
        self.command = TeleopCommand(scenario)
        self.cell = build_cell(scenario, meshcat=meshcat, cameras=cameras,
                               action_source=teleop_action_source(self.command, self.period))
        self.simulator = Simulator(self.cell.diagram)
        self.recorder = StepRecorder(self.cell, record_images)
        self.recording = False
        self.stopped_by_limit = False  # the last recording ended at duration_limit
        self.last_log = None  # EpisodeLog of the last saved episode
        self.episodes_begun = 0
        self.saved = []  # indices of the episodes this session saved
        self._start_time = 0.0
        self._wall_start = 0.0
        self._reset_scene()

    # The command --------------------------------------------------------------------------
    def _check_arm(self, arm: str) -> None:
        if arm not in self.command.arms:
            raise KeyError(f"arm {arm!r} is not active in {self.scenario.task}; active arms: "
                           f"{self.command.arms}")

    def start_pose(self, arm: str) -> tuple[np.ndarray, np.ndarray]:
        """(xyz [m], rpy [deg]) of the arm's tcp at the start."""
        self._check_arm(arm)
        config = self.scenario.arm(arm)
        return (np.array(config.initial_tcp_position, float),
                np.array(config.initial_tcp_rpy_deg, float))

    def set_pose(self, arm: str, xyz, rpy) -> None:
        """Target tcp position [m] and roll-pitch-yaw [deg] in the world."""
        self._check_arm(arm)
        xyz, rpy = np.asarray(xyz, dtype=float), np.asarray(rpy, dtype=float)
        if xyz.shape != (3,) or rpy.shape != (3,) or not np.all(np.isfinite([*xyz, *rpy])):
            raise ValueError(f"set_pose needs 3 finite xyz and 3 finite rpy values, got "
                             f"{xyz} {rpy}")
        self.command.position[arm], self.command.rpy_deg[arm] = xyz, rpy

    def set_gripper(self, arm: str, width: float) -> None:
        """Gripper opening command [m], clamped to [0, 0.085]."""
        self._check_arm(arm)
        self.command.gripper_width[arm] = float(np.clip(width, 0.0, 0.085))

    def toggle_stiffness(self, arm: str) -> str:
        """Switch the arm between its low and high stiffness modes; returns the new mode."""
        self._check_arm(arm)
        self.command.mode[arm] = "low" if self.command.mode[arm] == "high" else "high"
        return self.command.mode[arm]

    def measured_pose(self, arm: str) -> np.ndarray:
        """The arm's measured tcp pose now, [position 3 | rotation 6-D 6]."""
        station_context = self.cell.station.GetMyContextFromRoot(self.context)
        return np.array(self.cell.station.GetOutputPort(f"{arm}.pose_measured")
                        .Eval(station_context))

    # Time ---------------------------------------------------------------------------------
    @property
    def context(self):
        return self.simulator.get_context()

    @property
    def time(self) -> float:
        return self.context.get_time()

    @property
    def recorded_steps(self) -> int:
        return len(self.recorder)

    def step(self, seconds: float) -> None:
        """Advance by `seconds`, rounded to whole action periods (at least one)."""
        for _ in range(max(1, int(round(seconds / self.period)))):
            self._advance_one_period()
            if self.recording:
                self._record()
                if (self.duration_limit is not None
                        and self.recorded_steps * self.period >= self.duration_limit):
                    self.stop()
                    self.stopped_by_limit = True

    def _advance_one_period(self) -> None:
        boundary = (round(self.time / self.period) + 1) * self.period
        self.simulator.AdvanceTo(boundary)
        if self.task.between_steps is not None:
            self.task.between_steps(self.cell, self.simulator.get_mutable_context())

    def _record(self) -> None:
        self.recorder.record(self.simulator, self.time - self._start_time)

    # Episodes -----------------------------------------------------------------------------
    def start(self) -> None:
        """Start recording an episode here (its first sample is the current state)."""
        if self.recording:
            return
        if len(self.recorder):
            raise RuntimeError("an episode is recorded but neither saved nor discarded")
        self.recording = True
        self.stopped_by_limit = False
        self._start_time = self.time
        self._wall_start = time.perf_counter()
        self._record()

    def stop(self) -> None:
        """Stop recording (the episode waits for save() or discard())."""
        self.recording = False

    def save(self) -> int:
        """Write the recorded episode to the dataset; reset the scene. Returns its index."""
        self.stop()
        if self._writer is None:
            raise RuntimeError("this session has no output dataset (out=None)")
        if len(self.recorder) < 2:
            raise RuntimeError("nothing recorded to save (start(), step(), stop() first)")
        log = self.recorder.log(self.context, HUMAN_STYLE, self.seed,
                                wall_time=time.perf_counter() - self._wall_start)
        index = self._writer.write_episode(episode_from_log(log, self.spec),
                                           episode_attrs(log, HUMAN_STYLE, self.seed))
        self.saved.append(index)
        self.last_log = log
        self._reset_scene()
        return index

    def discard(self) -> None:
        """Drop the recorded episode (nothing is written); reset the scene."""
        self.stop()
        self._reset_scene()

    def _reset_scene(self) -> None:
        self.recorder.clear()
        self.command.reset()
        self.seed = self.base_seed + self.episodes_begun
        self.episodes_begun += 1
        context = self.cell.diagram.CreateDefaultContext()
        self.cell.diagram.SetRandomContext(context, RandomGenerator(self.seed))
        self.simulator.reset_context(context)
        self.simulator.Initialize()
        # One action period in: the wrist F/T reading is computed from the first plant step on.
        self._advance_one_period()

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    def __enter__(self) -> "TeleopSession":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# The Meshcat GUI -------------------------------------------------------------------------------

POSITION_RANGE = 0.25  # slider range around the start position [m]
ROTATION_RANGE = 90.0  # slider range of the rotation about the start orientation [deg]
STIFFNESS_KEYS = {"r1": "Digit1", "r2": "Digit2"}
BUTTONS = ("Start", "Stop", "Save", "Discard", "Quit")
AXES = ("x", "y", "z")
ANGLES = ("roll", "pitch", "yaw")


class MeshcatTeleop:
    """Maps Meshcat sliders and buttons onto a TeleopSession.

    Per active arm: sliders "<arm> x/y/z [m]" (world position), "<arm> roll/pitch/yaw [deg]"
    (rotation about the world x, y, z axes applied to the start orientation, so the start has
    no gimbal lock), "<arm> gripper [m]", and a button "<arm> stiffness low/high" (key 1 / 2).
    Buttons Start, Stop, Save, Discard and Quit.
    """

    def __init__(self, meshcat, session: TeleopSession):
        self.meshcat, self.session = meshcat, session
        self._clicks = {}
        for arm in session.command.arms:
            xyz, _ = session.start_pose(arm)
            for axis, value in zip(AXES, xyz):
                meshcat.AddSlider(self._slider(arm, axis), value - POSITION_RANGE,
                                  value + POSITION_RANGE, 0.001, value)
            for angle in ANGLES:
                meshcat.AddSlider(self._slider(arm, angle), -ROTATION_RANGE, ROTATION_RANGE,
                                  1.0, 0.0)
            meshcat.AddSlider(self._slider(arm, "gripper"), 0.0, 0.085, 0.001,
                              session.command.gripper_width[arm])
            self._add_button(self._stiffness_button(arm), STIFFNESS_KEYS.get(arm, ""))
        for name in BUTTONS:
            self._add_button(name)
        self._last = self._slider_values()

    @staticmethod
    def _slider(arm: str, what: str) -> str:
        unit = "[m]" if what in AXES or what == "gripper" else "[deg]"
        return f"{arm} {what} {unit}"

    @staticmethod
    def _stiffness_button(arm: str) -> str:
        return f"{arm} stiffness low/high"

    def _add_button(self, name: str, keycode: str = "") -> None:
        self.meshcat.AddButton(name, keycode)
        self._clicks[name] = 0

    def _slider_values(self) -> dict:
        return {arm: np.array([self.meshcat.GetSliderValue(self._slider(arm, w))
                               for w in (*AXES, *ANGLES, "gripper")])
                for arm in self.session.command.arms}

    def _clicked(self, name: str) -> bool:
        count = self.meshcat.GetButtonClicks(name)
        clicked = count > self._clicks[name]
        self._clicks[name] = count
        return clicked

    def reset_sliders(self) -> None:
        """Put the sliders back on the command (after a save or discard reset it)."""
        for arm in self.session.command.arms:
            xyz, _ = self.session.start_pose(arm)
            for axis, value in zip(AXES, xyz):
                self.meshcat.SetSliderValue(self._slider(arm, axis), value)
            for angle in ANGLES:
                self.meshcat.SetSliderValue(self._slider(arm, angle), 0.0)
            self.meshcat.SetSliderValue(self._slider(arm, "gripper"),
                                        self.session.command.gripper_width[arm])
        self._last = self._slider_values()

    def apply_sliders(self) -> None:
        values = self._slider_values()
        for arm, v in values.items():
            if np.array_equal(v, self._last.get(arm)):
                continue
            _, rpy0 = self.session.start_pose(arm)
            R = RotationMatrix(RollPitchYaw(np.radians(v[3:6]))) @ \
                RotationMatrix(RollPitchYaw(np.radians(rpy0)))
            self.session.set_pose(arm, v[:3], np.degrees(RollPitchYaw(R).vector()))
            self.session.set_gripper(arm, v[6])
        self._last = values

    def poll(self, say=print) -> bool:
        """Apply the widgets to the session; False once Quit was clicked."""
        self.apply_sliders()
        s = self.session
        for arm in s.command.arms:
            if self._clicked(self._stiffness_button(arm)):
                say(f"{arm} stiffness {s.toggle_stiffness(arm)}")
        if self._clicked("Start"):
            try:
                s.start()
                say(f"recording (t = {s.time:.2f} s)")
            except RuntimeError as e:
                say(f"not started: {e}")
        if self._clicked("Stop"):
            s.stop()
            say(f"stopped: {s.recorded_steps} steps; Save or Discard")
        if self._clicked("Save"):
            try:
                index = s.save()
                metrics = s.last_log.metrics
                say(f"saved episode {index} ({s.last_log.times[-1] + s.period:.1f} s, "
                    f"metrics {metrics})")
            except RuntimeError as e:
                say(f"not saved: {e}")
            self.reset_sliders()
        if self._clicked("Discard"):
            s.discard()
            say("discarded; scene reset")
            self.reset_sliders()
        return not self._clicked("Quit")


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m dipcom_drake.teleop", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", required=True, choices=TASK_NAMES, help="task to demonstrate")
    p.add_argument("--out", required=True, help="dataset file the saved episodes go to (.h5; "
                   "appended to when it exists)")
    p.add_argument("--duration-limit", type=float, default=None,
                   help="stop a recording by itself after this many simulated seconds")
    p.add_argument("--seed", type=int, default=None,
                   help="base seed of the sensor noise (default: the scenario's)")
    p.add_argument("--no-cameras", action="store_true",
                   help="leave the cameras out (faster; episodes without images)")
    args = p.parse_args(argv)
    try:  # before Meshcat starts
        cli_checks.number("--duration-limit", args.duration_limit, 0.0, cli_checks.MAX_DURATION_S,
                          low_open=True, unit="s")
        cli_checks.seed("--seed", args.seed)
        cli_checks.output_file("--out", args.out)
    except cli_checks.UsageError as e:
        p.error(cli_checks.one_line(e))
    return args


def main(argv=None) -> int:
    from pydrake.geometry import StartMeshcat

    from dipcom_drake.data import DatasetError
    from dipcom_drake.scenario_load import load_scenario

    args = parse_args(argv)
    scenario = load_scenario(args.task)
    meshcat = StartMeshcat()
    try:
        session = TeleopSession(scenario, out=args.out, meshcat=meshcat,
                                cameras=not args.no_cameras, seed=args.seed,
                                duration_limit=args.duration_limit)
    except DatasetError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    gui = MeshcatTeleop(meshcat, session)
    print(f"Meshcat: {meshcat.web_url()}  (arms {', '.join(session.command.arms)}; keys "
          + ", ".join(f"{STIFFNESS_KEYS[a][-1]} = {a} stiffness" for a in session.command.arms)
          + ")", flush=True)
    try:
        with session:
            wall0, sim0 = time.perf_counter(), session.time
            while gui.poll():
                was_recording = session.recording
                session.step(session.period)
                if was_recording and session.stopped_by_limit:
                    print(f"stopped at the duration limit: {session.recorded_steps} steps; "
                          f"Save or Discard", flush=True)
                # Real time at most: wait when the simulation runs ahead of the clock.
                if session.time < sim0:  # the scene was reset
                    wall0, sim0 = time.perf_counter(), session.time
                ahead = (session.time - sim0) - (time.perf_counter() - wall0)
                if ahead > 0:
                    time.sleep(ahead)
    except KeyboardInterrupt:
        pass
    print(f"saved {len(session.saved)} episode(s) to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

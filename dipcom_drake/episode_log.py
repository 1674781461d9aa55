"""An episode's log and its recording at the action rate.

:class:`StepRecorder` logs what a dataset needs once per action step (per-arm pose, wrench and
gripper width, camera images, the action), the task's signals (metrics, contact force) and the
controllers' safety events; ``log()`` gives the :class:`EpisodeLog` with the task's metrics.
:func:`record_steps` is the loop of every episode. ``rollout.run_episode`` runs an episode
through them; teleoperation, the Gymnasium env and the benchmarks record with them directly.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pydrake.systems.analysis import Simulator

from dipcom_drake.cell import Cell
from dipcom_drake.layout import ACTION_DIM_PER_ARM
from dipcom_drake.scenario import Scenario
from dipcom_drake.systems.impedance_controller import EVENT_NAMES
from dipcom_drake.systems.safety import safety_event_counts
from dipcom_drake.tasks import TASKS


# Task output ports larger than this are not logged per step.
MAX_SIGNAL_SIZE = 32
# Counters of rejected actions before the safety layer and the controllers, reported with the
# controller events: (event name, system name in the cell, its output port of size 1).
REJECTION_PORTS = (("interpolator.rejected_action", "action_interpolator", "rejected"),
                   ("ensemble.rejected_chunks", "temporal_ensemble", "rejected_chunks"))


# The event that says a learned policy (or code's own action source) drove the arms without the
# safety layer: 1 per episode, so an evaluation's sum counts those rollouts.
SAFETY_OFF_EVENT = "safety_layer_off"


def safety_layer_off(scenario: Scenario) -> bool:
    """Whether a learned policy or a custom action source drives the resolved `scenario`
    without the safety layer (the scripted demonstrator and hold do not need it)."""
    return scenario.driver.kind in ("policy", "custom") and not scenario.safety.enabled


@dataclass
class EpisodeLog:
    scenario: Scenario
    times: np.ndarray
    # "<arm>.pose" (T, 9), "<arm>.wrench" (T, 6), "<arm>.gripper_width" (T, 1),
    # "<camera>.rgb" (T, H, W, 3) uint8.
    obs: dict
    actions: np.ndarray  # (T, 16 * active arms): see dipcom_drake.layout
    # Task signals by port name, each (T, n): metrics, contact forces, phases.
    signals: dict
    events: dict  # controller event counts at the end, summed over arms
    wall_time: float = 0.0
    metrics: dict = field(default_factory=dict)
    style: int = 0
    seed: int = 0
    policy: str = "scripted"

    @property
    def duration(self) -> float:
        return float(self.times[-1]) if len(self.times) else 0.0

    @property
    def sim_time(self) -> float:
        """Simulated time [s]: the logged steps and the action period after the last."""
        return self.duration + 1.0 / self.scenario.controller.action_rate

    def summary(self) -> dict:
        """What every report of the episode says, as JSON-ready values: who ran (policy,
        style, seed), the simulated and wall time, the task's metrics, the contact force and the
        controller events. simulate's record (:func:`dipcom_drake.simulate.summary`), evaluate's
        rollout records and collect's episode lines extend it."""
        return {
            "policy": self.policy,
            "style": self.style,
            "seed": self.seed,
            "sim_time_s": self.sim_time,
            "wall_time_s": self.wall_time,
            "metrics": self.metrics,
            "force": self.contact_force_summary(),
            "controller_events": dict(self.events),
        }

    def contact_force_summary(self, threshold: float = 0.5) -> dict:
        """Mean and max normal contact force while in contact, per arm that has the signal."""
        out = {}
        for key, values in self.signals.items():
            if not key.endswith("contact_normal_force"):
                continue
            f = values[:, 0]
            contact = f > threshold
            out[key] = {
                "mean_in_contact_N": float(f[contact].mean()) if contact.any() else 0.0,
                "max_N": float(f.max()) if len(f) else 0.0,
                "fraction_in_contact": float(contact.mean()) if len(f) else 0.0,
            }
        return out


class StepRecorder:
    """Logs what a dataset needs, once per action step, for episodes that start and stop at any
    time (run_episode, teleop): per active arm pose, wrench and gripper width, camera images,
    the action, the task's signals; ``log()`` gives an EpisodeLog with the task's metrics.

    ``record(simulator, t)`` reads the observations at the current time, then lets the events
    pending at that time run (``AdvancePendingEvents``: the driver computes this step's action
    from exactly these observations), then reads that action and the camera images (a frame
    hold samples in those events). So row k pairs observation k, the frames of time t_k, and
    the action decided from the observation, as the dataset schema says.
    """

    def __init__(self, cell: Cell, record_images: bool, renderer=None):
        scenario = cell.scenario
        self._cell = cell
        self._station = cell.station
        self._interpolator = cell.systems["action_interpolator"]
        self._obs_ports = {}
        for arm in scenario.active_arms:
            for key, port in (("pose", "pose_measured"), ("wrench", "wrench_measured"),
                              ("gripper_width", "gripper_width_measured")):
                self._obs_ports[f"{arm}.{key}"] = cell.station.GetOutputPort(f"{arm}.{port}")
        self._image_ports = {}
        # With a FrameRenderer the frames are rendered in its worker (the cell has no cameras).
        self._renderer = renderer if record_images else None
        if record_images and renderer is None:
            for cam in scenario.camera_names:
                self._image_ports[f"{cam}.rgb"] = cell.station.GetOutputPort(f"{cam}.rgb_image")
        # Per-step task signals (large per-cell vectors are read from the final state instead).
        self._signal_ports = {name: port for name, port in cell.task_ports.items()
                              if name != "task_observation" and port.size() <= MAX_SIGNAL_SIZE}
        self.clear()

    def clear(self) -> None:
        self.times, self.actions = [], []
        self.obs = {k: [] for k in list(self._obs_ports) + list(self._image_ports)}
        self.signals = {k: [] for k in self._signal_ports}
        self._events_at_start = None
        self._started = False

    def start(self, simulator: Simulator) -> None:
        """Called at the episode's start, before the first ``AdvanceTo``: a FrameRenderer takes
        the first row's frame here (inline, the frame holds sample at t = 0 in that step)."""
        if self._renderer is not None:
            self._renderer.begin(simulator.get_context())
        self._started = True

    def __len__(self) -> int:
        return len(self.times)

    def events(self, context) -> dict:
        """Controller event counts so far, summed over the active arms."""
        counts = {name: 0 for name in EVENT_NAMES}
        for arm in self._cell.scenario.active_arms:
            controller = self._cell.systems[f"{arm}.controller"]
            values = controller.events_output.Eval(controller.GetMyContextFromRoot(context))
            for name, c in zip(EVENT_NAMES, values):
                counts[name] += int(c)
        layer = self._cell.systems.get("safety_layer")
        if layer is not None:
            for name, c in safety_event_counts(layer, context).items():
                counts[f"safety.{name}"] = c
        # Rejections upstream of the controllers: non-finite actions the interpolator ignored,
        # and non-finite chunks the temporal ensemble dropped (where it counts them).
        for key, system_name, port_name in REJECTION_PORTS:
            system = self._cell.systems.get(system_name)
            if system is not None and system.HasOutputPort(port_name):
                port = system.GetOutputPort(port_name)
                counts[key] = int(port.Eval(system.GetMyContextFromRoot(context))[0])
        # Camera frames the faults dropped or froze (the previous frame delivered again).
        cameras = [s for name, s in self._cell.systems.items() if name.endswith(".camera_faults")]
        if cameras:
            counts["faults.frames_dropped"] = sum(
                int(s.faulty_output.Eval(s.GetMyContextFromRoot(context))[0]) for s in cameras)
        return counts

    def record(self, simulator: Simulator, episode_time: float) -> None:
        context = simulator.get_context()
        if self._events_at_start is None:
            self._events_at_start = self.events(context)
        station_context = self._station.GetMyContextFromRoot(context)
        if self._renderer is not None:
            if not self._started:
                raise RuntimeError("StepRecorder with a FrameRenderer: call start(simulator) "
                                   "before the episode's first AdvanceTo")
            if self.times:
                # The frame of this time, from the state the frame holds would sample (before
                # this time's events); the first row's is the episode start's.
                self._renderer.frame(context)
        self.times.append(float(episode_time))
        for key, port in self._obs_ports.items():
            self.obs[key].append(np.array(port.Eval(station_context)))
        for key, port in self._signal_ports.items():
            system_context = port.get_system().GetMyContextFromRoot(context)
            self.signals[key].append(np.atleast_1d(np.array(port.Eval(system_context),
                                                            dtype=float)))
        simulator.AdvancePendingEvents()
        context = simulator.get_context()
        # Images after the events: a camera's frame hold samples at time t in those events, so
        # read before them it would still hold the frame of t - 1/fps (one camera period older
        # than the pose and wrench of this row). The scripted driver does not read images.
        for key, port in self._image_ports.items():
            image = port.Eval(station_context)
            self.obs[key].append(np.array(image.data[:, :, :3], dtype=np.uint8))
        interp_context = self._interpolator.GetMyContextFromRoot(context)
        self.actions.append(np.array(self._interpolator.action_input.Eval(interp_context)))

    def log(self, context, style: int, seed: int, wall_time: float = 0.0,
            policy_name: str = "scripted") -> EpisodeLog:
        scenario = self._cell.scenario
        end = self.events(context)
        start = self._events_at_start or {}
        n_act = ACTION_DIM_PER_ARM * len(scenario.active_arms)
        obs = {k: np.stack(v) if v else np.zeros((0,)) for k, v in self.obs.items()}
        if self._renderer is not None:
            for name, frames in self._renderer.frames().items():
                if len(frames) != len(self.times):
                    raise RuntimeError(f"frame renderer: {len(frames)} frames of camera "
                                       f"{name!r} for {len(self.times)} recorded steps")
                obs[f"{name}.rgb"] = frames
        log = EpisodeLog(
            scenario=scenario, times=np.asarray(self.times, dtype=float), obs=obs,
            actions=np.stack(self.actions) if self.actions else np.zeros((0, n_act)),
            signals={k: np.stack(v) for k, v in self.signals.items() if v},
            events={name: end[name] - start.get(name, 0) for name in end}
            | ({SAFETY_OFF_EVENT: 1} if safety_layer_off(scenario) else {}),
            wall_time=wall_time, style=style, seed=seed, policy=policy_name)
        # Kept for metrics and callers that read the final state (tests, visuals).
        log.cell = self._cell
        log.context = context
        log.metrics = TASKS[scenario.task].metrics(log)
        return log


def record_steps(simulator: Simulator, cell: Cell, recorder: StepRecorder, steps: int,
                 progress=None) -> None:
    """Advances `steps` action periods from t = 0, recording each (the loop of every episode)."""
    scenario = cell.scenario
    task = TASKS[scenario.task]
    context = simulator.get_mutable_context()
    period = 1.0 / scenario.controller.action_rate
    if not len(recorder):
        recorder.start(simulator)
    for k in range(steps):
        # The first sample is taken one plant step in: at t = 0 the plant's sampled reaction
        # forces (hence the F/T reading) are not computed yet.
        t = max(k * period, scenario.plant.time_step)
        if t > context.get_time():
            simulator.AdvanceTo(t)
        if task.between_steps is not None:
            task.between_steps(cell, context)
        recorder.record(simulator, k * period)
        if progress is not None:
            progress(k, steps)


def chunk_latencies(latency: np.ndarray) -> np.ndarray:
    """The latency of every chunk [s] from the per-step "last chunk latency" signal (each new
    chunk changes it)."""
    latency = np.asarray(latency, float).ravel()
    if latency.size == 0:
        return latency
    changed = np.concatenate([[latency[0] > 0], np.diff(latency) != 0])
    return latency[changed & (latency > 0)]


def latency_summary(log: EpisodeLog) -> dict | None:
    """Median / p95 / max policy chunk latency [ms] of a learned-policy episode."""
    if "policy_latency" not in log.signals:
        return None
    ms = 1000.0 * chunk_latencies(log.signals["policy_latency"])
    if not len(ms):
        return None
    return {"median_ms": float(np.median(ms)), "p95_ms": float(np.percentile(ms, 95)),
            "max_ms": float(ms.max()), "chunks": int(len(ms))}

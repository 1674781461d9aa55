"""The sections that time episodes in this process: sim (scripted demonstrators, with and
without cameras, and their per-system profiles), the shipped checkpoints' profile, and
closed-loop (a freshly initialized DIPCOM through the policy system)."""

from __future__ import annotations

import os
import tempfile
import time

import numpy as np

from dipcom_drake.benchmark.sizes import Sizes, progress_bar, summary_stats
from dipcom_drake.progress import real_time_factor
from dipcom_drake.scenario import REPO_ROOT
from dipcom_drake.task_lookup import registered_task


def _scripted_cell(scenario, cameras: bool, seed: int, render: str = "auto"):
    """(cell, FrameRenderer or None) of the task's scripted demonstrator (style 0, `seed`) as
    ``run_episode`` builds it for a recording (``rollout.build_recording_cell``): with cameras,
    their frames render where ``rollout.frame_render_mode(render)`` says (a worker: the cell
    has no cameras)."""
    from dipcom_drake.cell import expert_action_source
    from dipcom_drake.rollout import build_recording_cell

    return build_recording_cell(scenario, cameras, cameras, render,
                                expert_action_source(scenario, 0, seed))


def _timed_rollout(cell, duration: float, seed: int, cameras_read: bool, on_start=None,
                   renderer=None):
    """(wall-clock seconds, EpisodeLog) of `duration` simulated seconds of `cell`, stepped at the
    action rate as rollout.run_episode does (observations read, task visuals updated, images
    read when `cameras_read`), timed after Initialize and one read of every camera (the first
    render sets up the renderer, about 1 s). With a `renderer` (a FrameRenderer) the images
    come from it: timed after its worker is ready, until it has sent the last frame."""
    from pydrake.common import RandomGenerator
    from pydrake.systems.analysis import Simulator

    from dipcom_drake.episode_log import StepRecorder, record_steps

    scenario = cell.scenario
    simulator = Simulator(cell.diagram)
    context = simulator.get_mutable_context()
    cell.diagram.SetRandomContext(context, RandomGenerator(seed))
    simulator.Initialize()
    station_context = cell.station.GetMyContextFromRoot(context)
    for name in cell.info.camera_names:
        cell.station.GetOutputPort(f"{name}.rgb_image").Eval(station_context)
    if renderer is not None:
        renderer.wait_ready()
    recorder = StepRecorder(cell, record_images=cameras_read, renderer=renderer)
    period = 1.0 / scenario.controller.action_rate
    steps = max(1, int(round(duration / period)))
    if on_start is not None:
        on_start()
    start = time.perf_counter()
    record_steps(simulator, cell, recorder, steps)
    simulator.AdvanceTo(steps * period)
    if renderer is not None and cameras_read:
        renderer.wait()
    wall = time.perf_counter() - start
    return wall, recorder.log(simulator.get_context(), style=0, seed=seed, wall_time=wall)


class SystemTimers:
    """Wall time spent in each Python system's callbacks (outputs, cache entries, events),
    exclusive of the nested callbacks of other systems, for a per-system cost table.

    Use as a context manager around building the diagram: while active, every callback that a
    ``LeafSystem`` declares is wrapped by a timer keyed by the system's name (looked up when it
    runs). What the timers do not see is Drake's own C++ work: the plant's step (contact
    geometry, the SAP solve), rendering, the diagram's event dispatch."""

    _DECLARATIONS = ("DeclareVectorOutputPort", "DeclareAbstractOutputPort",
                     "DeclarePeriodicDiscreteUpdateEvent", "DeclarePeriodicUnrestrictedUpdateEvent",
                     "DeclareInitializationDiscreteUpdateEvent",
                     "DeclareInitializationUnrestrictedUpdateEvent",
                     "DeclarePeriodicPublishEvent", "DeclareForcedPublishEvent",
                     "DeclareForcedDiscreteUpdateEvent", "DeclareForcedUnrestrictedUpdateEvent",
                     "DeclareCacheEntry")

    def __init__(self):
        self.seconds = {}
        self.calls = {}
        self._stack = []  # [name, start, child seconds]
        self._saved = {}

    def _wrap(self, system, fn):
        timers = self

        def timed(*args):
            name = system.get_name() or type(system).__name__
            start = time.perf_counter()
            timers._stack.append([name, start, 0.0])
            try:
                return fn(*args)
            finally:
                _, _, child = timers._stack.pop()
                elapsed = time.perf_counter() - start
                timers.seconds[name] = timers.seconds.get(name, 0.0) + elapsed - child
                timers.calls[name] = timers.calls.get(name, 0) + 1
                if timers._stack:
                    timers._stack[-1][2] += elapsed
        return timed

    def __enter__(self):
        from pydrake.systems.framework import LeafSystem, ValueProducer

        # What a build imports is loaded before the patch: a pydrake module loaded under it
        # cannot bind its own overloads of the patched methods (pydrake.systems.primitives).
        import dipcom_drake.rollout  # noqa: F401

        timers = self

        def patch(method_name):
            original = getattr(LeafSystem, method_name)
            self._saved[method_name] = original

            def declare(system, *args, **kwargs):
                args = list(args)
                for i, a in enumerate(args):
                    if isinstance(a, ValueProducer):
                        continue
                    if callable(a) and not isinstance(a, type):
                        args[i] = timers._wrap(system, a)
                for key in ("calc", "update", "publish"):
                    if key in kwargs and callable(kwargs[key]):
                        kwargs[key] = timers._wrap(system, kwargs[key])
                return original(system, *args, **kwargs)
            setattr(LeafSystem, method_name, declare)

        for method_name in self._DECLARATIONS:
            patch(method_name)
        self._saved["ValueProducer"] = ValueProducer.__init__
        original_vp = ValueProducer.__init__

        def value_producer(vp, *args, **kwargs):
            # A cache entry's calc: timed under the system it is a bound method of.
            calc = kwargs.get("calc")
            owner = getattr(calc, "__self__", None)
            if calc is not None and owner is not None and hasattr(owner, "get_name"):
                kwargs["calc"] = timers._wrap(owner, calc)
            return original_vp(vp, *args, **kwargs)
        ValueProducer.__init__ = value_producer
        return self

    def __exit__(self, *exc):
        from pydrake.systems.framework import LeafSystem, ValueProducer

        ValueProducer.__init__ = self._saved.pop("ValueProducer")
        for name, original in self._saved.items():
            setattr(LeafSystem, name, original)
        self._saved.clear()
        return False

    def reset(self) -> None:
        self.seconds.clear()
        self.calls.clear()


def _system_rows(seconds: dict, calls: dict, duration: float, wall: float) -> list[dict]:
    """The per-system rows of a profile, most expensive first: time and calls per simulated
    second and the share of the wall time, from a SystemTimers run."""
    return [{"system": name, "ms_per_sim_s": 1e3 * t / duration,
             "calls_per_sim_s": calls[name] / duration, "fraction": t / wall}
            for name, t in sorted(seconds.items(), key=lambda kv: -kv[1])]


def profile_sim(task: str, duration: float, seed: int = 0, render: str = "auto") -> dict:
    """Per-system cost of `duration` s of the task's scripted demonstrator with its cameras at
    their frame rate: {"rows": [{system, ms_per_sim_s, calls_per_sim_s, fraction}], ...}, the
    rest ("Drake C++: plant step, rendering, dispatch") being the loop's wall time minus the
    Python systems' (and the recorder's) time. A second run without cameras splits rendering
    off the rest (with the frames in a worker, `render`, that row is what the worker costs the
    loop: the transfers and the wait for the last frames)."""
    from dipcom_drake.scenario_load import load_scenario

    out = {}
    for cameras in (True, False):
        scenario = load_scenario(task)
        timers = SystemTimers()
        with timers:
            cell, renderer = _scripted_cell(scenario, cameras, seed, render)
        timers.reset()
        try:
            wall, _ = _timed_rollout(cell, duration, seed=seed, cameras_read=cameras,
                                     on_start=timers.reset, renderer=renderer)
        finally:
            if renderer is not None:
                renderer.close()
        out[cameras] = (wall, dict(timers.seconds), dict(timers.calls))
    wall, seconds, calls = out[True]
    wall_nc, seconds_nc, _ = out[False]
    python = sum(seconds.values())
    rest_nc = wall_nc - sum(seconds_nc.values())
    rows = _system_rows(seconds, calls, duration, wall)
    rest = wall - python
    rows.append({"system": "Drake C++ without cameras (plant step: contact geometry + SAP; "
                           "dispatch)", "ms_per_sim_s": 1e3 * min(rest, rest_nc) / duration,
                 "calls_per_sim_s": None, "fraction": min(rest, rest_nc) / wall})
    rows.append({"system": "rendering (the run with cameras minus the one without)",
                 "ms_per_sim_s": 1e3 * max(0.0, rest - rest_nc) / duration,
                 "calls_per_sim_s": None, "fraction": max(0.0, rest - rest_nc) / wall})
    return {"task": task, "sim_s": duration, "wall_s": wall,
            "real_time_factor": real_time_factor(duration, wall), "render": render, "rows": rows}


def profile_shipped(task: str, duration: float, seed: int = 1000) -> dict | None:
    """Per-system cost of `duration` s in closed loop with the task's shipped DIPCOM, built as
    ``simulate --policy dipcom`` builds it (cameras render only the frames the policy reads,
    safety layer on): the rows of :func:`profile_sim`, with the policy's inference inside
    ``policy`` and the rest (plant step, rendering, dispatch) in one C++ row. None when the
    task has no shipped checkpoint."""
    if not has_shipped_dipcom(task):
        return None
    from dipcom_drake.cell import build_cell
    from dipcom_drake.policy_runner import checkpoint_name, load_policy_for
    from dipcom_drake.rollout import needs_frame_hold
    from dipcom_drake.scenario_load import load_scenario

    scenario = load_scenario(task)
    policy, checkpoint = load_policy_for(scenario, "dipcom")
    scenario = registered_task(task).randomize(scenario, seed)  # as simulate --seed does
    scenario.random_seed = seed
    scenario.driver.kind = "policy"
    scenario.driver.checkpoint = checkpoint_name(checkpoint)
    timers = SystemTimers()
    with timers:
        cell = build_cell(scenario, frame_hold=needs_frame_hold(True, False), policy=policy)
    wall, _ = _timed_rollout(cell, duration, seed=seed, cameras_read=False, on_start=timers.reset)
    rows = _system_rows(timers.seconds, timers.calls, duration, wall)
    rest = wall - sum(timers.seconds.values())
    rows.append({"system": "Drake C++ (plant step, rendering the frames read, dispatch)",
                 "ms_per_sim_s": 1e3 * rest / duration, "calls_per_sim_s": None,
                 "fraction": rest / wall})
    return {"task": task, "sim_s": duration, "wall_s": wall,
            "real_time_factor": real_time_factor(duration, wall), "rows": rows}


def bench_sim(sizes: Sizes, reps: int, tasks=None, render: str = "auto") -> dict:
    from dipcom_drake.scenario_load import load_scenario

    tasks = tuple(tasks or sizes.sim_tasks)
    rows = []
    jobs = [(task, cameras) for task in tasks for cameras in (False, True)]
    for task, cameras in progress_bar(jobs, "sim"):
        scenario = load_scenario(task)
        start = time.perf_counter()
        cell, renderer = _scripted_cell(scenario, cameras, 0, render)
        build_s = time.perf_counter() - start
        rtf = []
        try:
            for rep in range(reps):
                wall, _ = _timed_rollout(cell, sizes.sim_duration, seed=rep,
                                         cameras_read=cameras, renderer=renderer)
                rtf.append(real_time_factor(sizes.sim_duration, wall))
        finally:
            if renderer is not None:
                renderer.close()
        rows.append({"task": task, "cameras": len(scenario.cameras) if cameras else 0,
                     "frames": (None if not cameras else "worker" if renderer is not None
                                else "inline"),
                     "arms": len(scenario.active_arms), "sim_s": sizes.sim_duration,
                     "build_s": build_s, "real_time_factor": summary_stats(rtf)})
    return {"render": render, "rows": rows}


def has_shipped_dipcom(task: str) -> bool:
    """Whether this checkout ships a DIPCOM checkpoint for `task` (models/policies/<task>_dipcom)."""
    return (REPO_ROOT / "models" / "policies" / f"{task}_dipcom").is_dir()


def _closed_loop_policy(scenario, preset: str, folder: str):
    """A freshly initialized DIPCOM for the scenario, statistics of a tiny synthetic dataset."""
    import torch

    from dipcom_drake.data import DatasetSpec
    from dipcom_drake.data.stats import load_or_compute_stats
    from dipcom_drake.data.synthetic import make_synthetic_dataset
    from dipcom_drake.policies import make_config, make_policy
    from dipcom_drake.policies.config import PolicySpec

    cam = scenario.cameras[0]
    data_spec = DatasetSpec(task=scenario.task, arms=tuple(scenario.active_arms),
                            cameras=tuple(scenario.camera_names),
                            image_shape=(cam.height, cam.width))
    path = make_synthetic_dataset(os.path.join(folder, f"{scenario.task}.h5"), data_spec,
                                  n_episodes=2, T=24, seed=0)
    horizons = make_config("dipcom", preset).horizons
    spec = PolicySpec.make(task=scenario.task, arms=scenario.active_arms,
                           cameras=scenario.camera_names, image_shape=(3, cam.height, cam.width),
                           To=horizons.To, Tp=horizons.Tp)
    torch.manual_seed(0)
    return make_policy("dipcom", spec, preset, stats=load_or_compute_stats(path)).eval()


def bench_closed_loop(sizes: Sizes, reps: int, task: str = "peg") -> dict:
    """Rows: torch's intra-op threads as set, and 1 (on a loaded machine the simulator and a
    second torch thread compete for the cores, and each parallel region waits for the thread
    that lost)."""
    import torch

    from dipcom_drake.cell import build_cell
    from dipcom_drake.policies.timing import synthetic_batch
    from dipcom_drake.episode_log import latency_summary
    from dipcom_drake.scenario_load import load_scenario

    scenario = load_scenario(task)
    with tempfile.TemporaryDirectory() as folder:
        policy = _closed_loop_policy(scenario, sizes.closed_loop_preset, folder)
    obs = {k: v for k, v in synthetic_batch(policy.spec, 1).items()
           if k.startswith("observation.")}
    with torch.no_grad():
        policy.predict_action_chunk(obs)  # warm-up (first call allocates)
    threads_as_set = torch.get_num_threads()
    # (num_threads None: the driver leaves torch's threads alone; this loop sets them.)
    scenario.driver.kind, scenario.driver.num_threads = "policy", None
    scenario.safety.enabled = False  # (the timed loop has no safety layer, as it always had)
    # As simulate and evaluate run a learned policy: cameras render only the frames it reads.
    cell = build_cell(scenario, cameras=True, frame_hold=False, policy=policy)
    horizons = policy.horizons
    rows = []
    variants = sorted({threads_as_set, 1}, reverse=True)
    jobs = [(threads, rep) for threads in variants for rep in range(reps)]
    results = {threads: ([], []) for threads in variants}
    try:
        for threads, rep in progress_bar(jobs, "closed-loop"):
            torch.set_num_threads(threads)
            policy.reset()
            wall, log = _timed_rollout(cell, sizes.closed_loop_duration, seed=rep,
                                       cameras_read=False)
            results[threads][0].append(real_time_factor(sizes.closed_loop_duration, wall))
            latency = latency_summary(log)
            if latency is not None:
                results[threads][1].append(latency)
    finally:
        torch.set_num_threads(threads_as_set)
    for threads, (rtf, latencies) in results.items():
        rows.append({
            "task": task, "policy": "dipcom", "preset": sizes.closed_loop_preset,
            "cameras": len(scenario.cameras), "arms": len(scenario.active_arms),
            "To": horizons.To, "Tp": horizons.Tp, "Ta": horizons.Ta,
            "ddim_steps": policy.config.num_inference_steps, "sim_s": sizes.closed_loop_duration,
            "torch_threads": threads, "real_time_factor": summary_stats(rtf),
            "chunk_latency_ms": {
                "median": float(np.median([x["median_ms"] for x in latencies])),
                "p95": float(max(x["p95_ms"] for x in latencies)),
                "chunks": int(sum(x["chunks"] for x in latencies))} if latencies else None,
        })
    return {"safety_layer": "off", "rows": rows}

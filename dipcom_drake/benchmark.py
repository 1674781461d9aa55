"""Benchmarks of the whole stack, written as JSON and a markdown table with the machine.

    python -m dipcom_drake.benchmark all --out benchmarks/run            # about 10 min, 2 cores
    python -m dipcom_drake.benchmark all --quick --out /tmp/bench       # smoke test, < 1 min
    python -m dipcom_drake.benchmark policy controller --reps 5 --out /tmp/bench.json

Sections (each measurement repeated ``--reps`` times; medians reported):

  sim          real-time factor of every task with its scripted demonstrator, without cameras
               and with every camera rendered at its frame rate (as when collecting data);
               short episodes, timed after the build and the first render
  controller   wall time per 1 kHz control period of the two peg-task arms, via a Simulator
               on a diagram of just those systems with fixed inputs: the impedance
               controllers, the safety layer, and both (microseconds)
  policy       chunk latency (median, p95) of DIPCOM at 1, 10, 16 and 100 DDIM steps and of
               Comp-ACT, `cpu` preset, one camera 96x96, To 2, Tp 48, untrained weights
               (dipcom_drake.policies.timing)
  train        training samples/s of every preset of both policies (forward, backward,
               AdamW; dipcom_drake.policies.timing)
  closed-loop  real-time factor of the peg task (two arms, three cameras) driven by a freshly
               initialized `cpu`-preset DIPCOM policy (statistics of a tiny synthetic
               dataset) through PolicySystem and the temporal ensemble, with the chunk
               latency measured in the loop; with torch's threads as set and with 1
  data         dataset sampler windows/s on a synthetic dataset (dipcom_drake.data.throughput)
  shipped      (only when named) real-time factor of every task in closed loop with its
               shipped DIPCOM checkpoint, run as `simulate --policy dipcom` runs it (cameras
               render what the policy reads)

``--baseline DIR`` (sim and shipped): also run the same measurements from another checkout
(e.g. ``git worktree add --detach DIR COMMIT``) in subprocesses that alternate with this one's,
and report both and their ratio (the machine's load cancels in the ratio). ``--profile`` (sim):
add a per-system cost table of every task (Python systems timed in their callbacks; the rest
is Drake's C++: the plant step and rendering).

Output: ``--out DIR`` writes DIR/benchmark.json and DIR/benchmark.md; ``--out FILE.json`` writes
FILE.json and FILE.md. ``--quick`` runs every section at its smallest size (a smoke test; its
numbers mean little).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
import traceback
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from dipcom_drake import cli_checks
from dipcom_drake.progress import real_time_factor

SECTIONS = ("sim", "controller", "policy", "train", "closed-loop", "data")
# Sections run only when named (not part of "all").
EXTRA_SECTIONS = ("shipped",)


@dataclass(frozen=True)
class Sizes:
    """How big each section's measurements are."""

    # sim: tasks, episode length [s].
    sim_tasks: tuple[str, ...]
    sim_duration: float
    # controller: simulated time per timing run [s].
    controller_duration: float
    # policy: DDIM step counts of DIPCOM; timed chunks per repetition; untimed warm-up chunks.
    ddim_steps: tuple[int, ...]
    chunks_per_rep: int
    warmup_chunks: int
    # train: presets per policy; timed optimizer steps per repetition; batch size (None:
    # the preset's).
    train_presets: tuple[str, ...] | None
    train_steps: int
    train_batch_size: int | None
    # closed-loop: preset, episode length [s].
    closed_loop_preset: str
    closed_loop_duration: float
    # data: synthetic episodes x steps, batch size, timed batches, DataLoader worker counts.
    data_episodes: int
    data_steps: int
    data_batch_size: int
    data_batches: int
    data_workers: tuple[int, ...]


FULL = Sizes(sim_tasks=("grinding", "eraser", "peg", "peg_cuboid"), sim_duration=2.0,
             controller_duration=1.0, ddim_steps=(1, 10, 16, 100), chunks_per_rep=10,
             warmup_chunks=3, train_presets=None, train_steps=2, train_batch_size=None,
             closed_loop_preset="cpu", closed_loop_duration=2.0, data_episodes=6,
             data_steps=300, data_batch_size=64, data_batches=10, data_workers=(0, 2))
QUICK = Sizes(sim_tasks=("peg",), sim_duration=0.1, controller_duration=0.02,
              ddim_steps=(1, 10), chunks_per_rep=2, warmup_chunks=1, train_presets=("tiny",),
              train_steps=1, train_batch_size=4, closed_loop_preset="cpu",
              closed_loop_duration=0.2, data_episodes=2, data_steps=60, data_batch_size=8,
              data_batches=3, data_workers=(0,))


def _progress(iterable, desc: str, total: int | None = None):
    from tqdm import tqdm

    return tqdm(iterable, desc=desc, total=total, leave=False, file=sys.stderr, disable=None)


def _stats(values) -> dict:
    v = np.asarray(values, dtype=float)
    return {"median": float(np.median(v)), "min": float(v.min()), "max": float(v.max()),
            "n": int(len(v))}


# ------------------------------------------------------------------------------------------------
# The machine.


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _memory_gib() -> float | None:
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal:"):
                return round(int(line.split()[1]) / 2**20, 1)
    except (OSError, ValueError):
        pass
    return None


def _git_commit() -> str | None:
    try:
        root = Path(__file__).resolve().parent.parent
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root,
                                capture_output=True, text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=root, capture_output=True, text=True, timeout=10).stdout.strip()
        return (commit + ("+dirty" if dirty else "")) or None
    except (OSError, subprocess.SubprocessError):
        return None


def machine_info() -> dict:
    """CPU model, cores, memory, library versions, GPU (if any), load average."""
    from importlib.metadata import PackageNotFoundError, version

    import torch

    def package(name):
        try:
            return version(name)
        except PackageNotFoundError:
            return None

    gpu = None
    if torch.cuda.is_available():
        gpu = ", ".join(torch.cuda.get_device_name(i) for i in range(torch.cuda.device_count()))
    from dipcom_drake.engine import usable_cores

    usable = usable_cores()
    return {
        "cpu_model": _cpu_model(),
        "cpu_cores_logical": os.cpu_count(),
        "cpu_cores_usable": usable,
        "memory_gib": _memory_gib(),
        "gpu": gpu,
        "python": platform.python_version(),
        "platform": platform.platform(),
        "drake": package("drake"),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "numpy": np.__version__,
        "git_commit": _git_commit(),
        "load_average_start": [round(x, 2) for x in os.getloadavg()],
        "date_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
    }


# ------------------------------------------------------------------------------------------------
# Rollouts (sim and closed-loop).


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

    from dipcom_drake.rollout import StepRecorder, record_steps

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
    if not _has_shipped_dipcom(task):
        return None
    from dipcom_drake.cell import build_cell
    from dipcom_drake.policy_runner import checkpoint_name, load_policy_for
    from dipcom_drake.rollout import needs_frame_hold
    from dipcom_drake.scenario_load import load_scenario
    from dipcom_drake.tasks import TASKS

    scenario = load_scenario(task)
    policy, checkpoint = load_policy_for(scenario, "dipcom")
    scenario = TASKS[task].randomize(scenario, seed)  # as simulate --seed does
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
    for task, cameras in _progress(jobs, "sim"):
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
                     "build_s": build_s, "real_time_factor": _stats(rtf)})
    return {"render": render, "rows": rows}


# LP_NUM_THREADS as the user set it (None: unset) when this module was imported.
_USER_LP_NUM_THREADS = os.environ.get("LP_NUM_THREADS")


def _subprocess_json(command, tree: Path, out: Path) -> dict:
    """Runs `command` (a list, after the python executable) in `tree` with only that tree's
    package importable; returns the JSON it wrote to `out`."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    if _USER_LP_NUM_THREADS is None:
        # (Each checkout picks its own rasterizer threads: station sets LP_NUM_THREADS in this
        # process once it has built cameras, which must not leak into the baseline's runs.)
        env.pop("LP_NUM_THREADS", None)
    done = subprocess.run([sys.executable, *command], cwd=str(tree), env=env,
                          stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    if done.returncode != 0:
        tail = done.stderr.decode(errors="replace").strip().splitlines()[-15:]
        raise RuntimeError(f"a benchmark run in {tree} failed (exit code {done.returncode}):\n"
                           + "\n".join(tail))
    return json.loads(out.read_text())


def _trees(baseline: str | None) -> list[tuple[str, Path]]:
    here = Path(__file__).resolve().parents[1]
    trees = [("current", here)]
    if baseline is not None:
        trees.insert(0, ("baseline", Path(baseline).resolve()))
    return trees


# Run in the other checkout's interpreter: the sim section's measurement with that checkout's
# own code (build_cell, the task's demonstrator, benchmark._timed_rollout), timing both the
# wall clock and the process's CPU time (all its threads: the renderer's too).
_SIM_PROBE = """
import json, sys, time
from dipcom_drake.benchmark import _timed_rollout
from dipcom_drake.cell import build_cell
try:
    from dipcom_drake.cell import expert_action_source
except ImportError:  # (older checkouts kept it in rollout)
    from dipcom_drake.rollout import expert_action_source
try:
    from dipcom_drake.scenario_load import load_scenario
except ImportError:  # (older checkouts loaded scenarios in scenario)
    from dipcom_drake.scenario import load_scenario
try:  # (checkouts that can render a recording's frames in a worker)
    from dipcom_drake.benchmark import _scripted_cell
except ImportError:
    _scripted_cell = None
tasks, duration, seed, out = sys.argv[1].split(","), float(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
render = sys.argv[5]
rows = []
for task in tasks:
    for cameras in (False, True):
        scenario = load_scenario(task)
        renderer = None
        if _scripted_cell is not None:
            cell, renderer = _scripted_cell(scenario, cameras, seed, render)
        else:
            cell = build_cell(scenario, cameras=cameras,
                              action_source=expert_action_source(scenario, 0, seed))
        # (CPU time from before the call, as older checkouts' probes measured it; a worker's
        # from when it is ready.)
        worker_cpu = 0.0
        if renderer is not None:
            renderer.wait_ready()
            worker_cpu = renderer.cpu_seconds() or 0.0
        cpu = time.process_time()
        # (Older checkouts' _timed_rollout takes no renderer.)
        extra = {} if renderer is None else {"renderer": renderer}
        wall, _ = _timed_rollout(cell, duration, seed=seed, cameras_read=cameras, **extra)
        cpu = time.process_time() - cpu
        if renderer is not None:
            cpu += (renderer.cpu_seconds() or 0.0) - worker_cpu
            renderer.close()
        # (The ratios written out: older checkouts have no progress.real_time_factor.)
        rows.append({"task": task, "cameras": len(scenario.cameras) if cameras else 0,
                     "frames": (None if not cameras else "worker" if renderer is not None
                                else "inline"),
                     "rtf": duration / wall, "cpu_rtf": duration / cpu})
open(out, "w").write(json.dumps(rows))
"""


def bench_sim_side_by_side(sizes: Sizes, reps: int, tasks, baseline: str,
                           render: str = "auto") -> dict:
    """The sim section's measurement with the baseline checkout's code and with this one's,
    each repetition one subprocess per checkout, alternating (baseline, current, baseline,
    ...), so that both see the same machine load; rows carry both real-time factors (wall
    clock, and CPU time of the process, which a loaded machine disturbs less) and the ratios.
    The CPU-time factor is timed from the rollout's start, like the wall-clock one; it
    includes the renderer's threads."""
    tasks = tuple(tasks or sizes.sim_tasks)
    values, cpu_values, frames = {}, {}, {}
    with tempfile.TemporaryDirectory() as folder:
        for rep in _progress(range(reps), "sim side by side"):
            for label, tree in _trees(baseline):
                out = Path(folder) / f"{label}_{rep}.json"
                rows = _subprocess_json(["-c", _SIM_PROBE, ",".join(tasks),
                                         str(sizes.sim_duration), str(rep), str(out), render],
                                        tree, out)
                for row in rows:
                    key = (row["task"], row["cameras"])
                    if row.get("frames"):
                        frames.setdefault(key, {})[label] = row["frames"]
                    values.setdefault(key, {}).setdefault(label, []).append(row["rtf"])
                    cpu_values.setdefault(key, {}).setdefault(label, []).append(row["cpu_rtf"])
    rows = _side_by_side_rows(values, sizes.sim_duration, "scripted")
    for row, cpu_row in zip(rows, _side_by_side_rows(cpu_values, sizes.sim_duration,
                                                      "scripted")):
        row["cpu_baseline_real_time_factor"] = cpu_row["baseline_real_time_factor"]
        row["cpu_real_time_factor"] = cpu_row["real_time_factor"]
        row["cpu_ratio"] = cpu_row["ratio"]
        by_tree = frames.get((row["task"], row["cameras"]), {})
        row["frames"] = by_tree.get("current")
        row["baseline_frames"] = by_tree.get("baseline")
    return {"baseline": str(Path(baseline).resolve()), "render": render, "rows": rows}


def _side_by_side_rows(values: dict, sim_s: float, policy: str) -> list[dict]:
    rows = []
    for (task, cameras), by_tree in values.items():
        base, cur = by_tree.get("baseline", []), by_tree.get("current", [])
        rows.append({"task": task, "policy": policy, "cameras": cameras, "sim_s": sim_s,
                     "baseline_real_time_factor": _stats(base) if base else None,
                     "real_time_factor": _stats(cur),
                     "ratio": (float(np.median(cur)) / float(np.median(base))) if base else None})
    return rows


def _has_shipped_dipcom(task: str) -> bool:
    """Whether this checkout ships a DIPCOM checkpoint for `task` (models/policies/<task>_dipcom)."""
    return (Path(__file__).resolve().parents[1] / "models" / "policies" / f"{task}_dipcom").is_dir()


def bench_shipped(sizes: Sizes, reps: int, tasks=None, baseline: str | None = None) -> dict:
    """Real-time factor of every task in closed loop with its shipped DIPCOM checkpoint, as a
    user runs it (``python -m dipcom_drake.simulate --task T --policy dipcom --no-meshcat``:
    cameras render the frames the policy reads, safety layer on), in a subprocess per run;
    with a baseline checkout, alternating with it run by run. Tasks without a shipped
    checkpoint are left out. The factor is simulate's own (timed after the build; it includes
    the first camera render, about 1 s)."""
    tasks = [t for t in (tasks or sizes.sim_tasks) if _has_shipped_dipcom(t)]
    values = {}
    with tempfile.TemporaryDirectory() as folder:
        jobs = [(rep, task) for rep in range(reps) for task in tasks]
        for rep, task in _progress(jobs, "shipped"):
            for label, tree in _trees(baseline):
                out = Path(folder) / f"{label}_{task}_{rep}.json"
                result = _subprocess_json(
                    ["-m", "dipcom_drake.simulate", "--task", task, "--policy", "dipcom",
                     "--no-meshcat", "--duration", str(sizes.closed_loop_duration), "--seed",
                     str(1000 + rep), "--json", str(out)], tree, out)
                values.setdefault((task, "as read"), {}).setdefault(label, []).append(
                    result["real_time_factor"])
    return {"baseline": str(Path(baseline).resolve()) if baseline else None,
            "safety_layer": "on",
            "rows": _side_by_side_rows(values, sizes.closed_loop_duration, "dipcom (shipped)")}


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
    from dipcom_drake.rollout import latency_summary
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
        for threads, rep in _progress(jobs, "closed-loop"):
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
            "torch_threads": threads, "real_time_factor": _stats(rtf),
            "chunk_latency_ms": {
                "median": float(np.median([x["median_ms"] for x in latencies])),
                "p95": float(max(x["p95_ms"] for x in latencies)),
                "chunks": int(sum(x["chunks"] for x in latencies))} if latencies else None,
        })
    return {"safety_layer": "off", "rows": rows}


# ------------------------------------------------------------------------------------------------
# Controller.


def _controller_diagram(which: str):
    """A diagram of the peg task's two arms' controller(s) and/or safety layer, fixed inputs."""
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource

    from dipcom_drake.cell import initial_action
    from dipcom_drake.kinematics import make_arm_control_model, rpy_deg_transform, solve_ik
    from dipcom_drake.layout import ACTION_TARGETS, POSE, POSITION, STIFFNESS, arm_block
    from dipcom_drake.scenario_load import load_scenario
    from dipcom_drake.systems.impedance_controller import CartesianImpedanceController
    from dipcom_drake.systems.safety import SafetyLayer, safety_config_for
    from dipcom_drake.tasks import TASKS

    scenario = load_scenario("peg")
    arms = scenario.active_arms
    a0 = initial_action(scenario)
    target = a0.copy()
    for i in range(len(arms)):
        arm_block(target, i)[POSITION] += [0.01, -0.005, 0.005]  # a pose error, as while moving
    models = {a: make_arm_control_model(scenario, a) for a in arms}
    q0 = {}
    for a in arms:
        arm = scenario.arm(a)
        q0[a] = solve_ik(models[a], rpy_deg_transform(arm.initial_tcp_rpy_deg,
                                                      arm.initial_tcp_position), arm.seed_q)
    builder = DiagramBuilder()

    def constant(value):
        return builder.AddSystem(ConstantVectorSource(np.asarray(value, float))).get_output_port()

    states = {a: constant(np.concatenate([q0[a], 0.01 * np.ones(6)])) for a in arms}
    targets = {f"{a}.{name}": constant(arm_block(target, i)[ACTION_TARGETS[name]])
               for i, a in enumerate(arms) for name in ("target_pose", "stiffness")}
    if which in ("safety", "both"):
        layer = builder.AddSystem(SafetyLayer(
            arms, models, safety_config_for(scenario, TASKS[scenario.task].workspace), a0))
        builder.Connect(constant(target), layer.action_input)
        for i, a in enumerate(arms):
            builder.Connect(states[a], layer.inputs[f"{a}.state_estimated"])
            builder.Connect(constant(arm_block(a0, i)[POSE]), layer.inputs[f"{a}.pose_measured"])
            builder.Connect(constant([0.0, 0.0, 5.0, 0.0, 0.0, 0.0]),
                            layer.inputs[f"{a}.wrench_measured"])
        targets = layer.ports
    if which in ("controller", "both"):
        for i, a in enumerate(arms):
            controller = builder.AddSystem(CartesianImpedanceController(
                models[a], scenario.controller, q0[a], arm_block(a0, i)[POSE],
                arm_block(a0, i)[STIFFNESS]))
            builder.Connect(targets[f"{a}.target_pose"], controller.target_input)
            builder.Connect(targets[f"{a}.stiffness"], controller.stiffness_input)
            builder.Connect(states[a], controller.state_input)
    return builder.Build(), scenario.controller.period, len(arms)


def bench_controller(sizes: Sizes, reps: int) -> dict:
    from pydrake.systems.analysis import Simulator

    rows = []
    labels = {"controller": "impedance controllers", "safety": "safety layer",
              "both": "safety layer + impedance controllers"}
    for which in _progress(("controller", "safety", "both"), "controller"):
        diagram, period, n_arms = _controller_diagram(which)
        steps = int(round(sizes.controller_duration / period))
        per_step = []
        for _ in range(reps):
            simulator = Simulator(diagram)
            simulator.Initialize()
            simulator.AdvanceTo(10 * period)  # warm-up (the first inertia refresh, caches)
            start = time.perf_counter()
            simulator.AdvanceTo((10 + steps) * period)
            per_step.append((time.perf_counter() - start) / steps * 1e6)
        rows.append({"systems": labels[which], "arms": n_arms, "rate_hz": 1.0 / period,
                     "steps": steps, "us_per_step": _stats(per_step),
                     "fraction_of_real_time": float(np.median(per_step)) * 1e-6 / period})
    return {"rows": rows}


# ------------------------------------------------------------------------------------------------
# Policies.


def _latency_spec():
    from dipcom_drake.policies.timing import synthetic_spec

    return synthetic_spec(To=2, Tp=48, n_arms=1, n_cameras=1, image_hw=(96, 96))


def bench_policy(sizes: Sizes, reps: int, device: str = "cpu") -> dict:
    from dipcom_drake.policies.timing import benchmark_policy

    jobs = [("dipcom", s) for s in sizes.ddim_steps] + [("compact", None)]
    rows = []
    for name, steps in _progress(jobs, "policy"):
        r = benchmark_policy(name, "cpu", num_inference_steps=steps, spec=_latency_spec(),
                             reps=sizes.chunks_per_rep * reps, warmup=sizes.warmup_chunks,
                             train_steps=0, device=device)
        rows.append({"policy": name, "preset": "cpu", "ddim_steps": r.num_inference_steps,
                     "parameters": r.parameters, "chunks": sizes.chunks_per_rep * reps,
                     "latency_median_ms": r.latency_median_ms, "latency_p95_ms": r.latency_p95_ms,
                     "threads": r.num_threads, "device": r.device})
    return {"rows": rows, "spec": {"cameras": 1, "image": [96, 96], "To": 2, "Tp": 48,
                                   "arms": 1}}


def bench_train(sizes: Sizes, reps: int, device: str = "cpu") -> dict:
    import torch

    from dipcom_drake.policies import PRESETS, make_config, make_policy
    from dipcom_drake.policies.timing import (
        measure_train_throughput, synthetic_batch, synthetic_spec, unit_stats,
    )

    jobs = [(name, preset) for name in ("dipcom", "compact")
            for preset in (sizes.train_presets or tuple(PRESETS[name]))]
    rows = []
    for name, preset in _progress(jobs, "train"):
        cfg = make_config(name, preset)
        spec = synthetic_spec(To=cfg.horizons.To, Tp=cfg.horizons.Tp)
        torch.manual_seed(0)
        policy = make_policy(name, spec, preset, unit_stats(spec)).to(device)
        batch_size = sizes.train_batch_size or cfg.batch_size
        batch = synthetic_batch(spec, batch_size, device=device)
        rates = [measure_train_throughput(policy, batch, steps=sizes.train_steps,
                                          warmup=1 if rep == 0 else 0) for rep in range(reps)]
        rows.append({"policy": name, "preset": preset, "batch_size": batch_size,
                     "parameters": sum(p.numel() for p in policy.parameters() if p.requires_grad),
                     "steps_per_rep": sizes.train_steps, "samples_per_s": _stats(rates),
                     "device": device, "threads": torch.get_num_threads()})
    return {"rows": rows, "pipelines": bench_train_pipeline(sizes, reps, device)}


# Training pipelines timed side by side: (name, data, bf16, config overrides). The first is the
# version 0.1.1 pipeline: per-sample HDF5 reads through a DataLoader, fp32, Mish in the small CNN,
# one noise draw per window.
PIPELINES = (
    ("version 0.1.1: lazy reads, fp32", "lazy", False, {"small_cnn_activation": "mish", "noise_draws": 1}),
    ("in-memory batches, fp32", "memory", False, {"small_cnn_activation": "mish", "noise_draws": 1}),
    ("in-memory, bf16", "memory", True, {"small_cnn_activation": "mish", "noise_draws": 1}),
    ("in-memory, bf16, SiLU", "memory", True, {"small_cnn_activation": "silu", "noise_draws": 1}),
    ("in-memory, bf16, SiLU, 4 noise draws", "memory", True,
     {"small_cnn_activation": "silu", "noise_draws": 4}),
)


def bench_train_pipeline(sizes: Sizes, reps: int, device: str = "cpu") -> dict:
    """Whole DIPCOM training steps (next batch + forward + backward + AdamW) at the `cpu` preset
    on a grinding-shaped synthetic dataset (1 arm, 1 camera 96x96), every pipeline of PIPELINES
    in turn within each repetition, so that machine noise hits them alike."""
    import torch
    from torch.utils.data import BatchSampler, DataLoader, RandomSampler

    from dipcom_drake.data.sampler import WindowDataset
    from dipcom_drake.data.schema import DatasetSpec
    from dipcom_drake.data.stats import load_or_compute_stats
    from dipcom_drake.data.synthetic import make_synthetic_dataset
    from dipcom_drake.policies import PolicySpec, make_config, make_policy

    preset = "cpu" if not sizes.train_presets or "cpu" in sizes.train_presets else sizes.train_presets[0]
    cfg = make_config("dipcom", preset)
    batch_size = sizes.train_batch_size or cfg.batch_size
    spec = DatasetSpec(task="grinding", arms=("r1",), cameras=("wrist_r1",), image_shape=(96, 96))
    steps = max(2, 4 * sizes.train_steps)
    n_episodes, n_steps = max(1, sizes.data_episodes // 2), 2 * sizes.data_steps
    device_type = torch.device(device).type
    with tempfile.TemporaryDirectory() as folder:
        path = make_synthetic_dataset(os.path.join(folder, "grinding.h5"), spec, n_episodes,
                                      n_steps, seed=0)
        stats = load_or_compute_stats(path)
        h = cfg.horizons
        datasets = {"lazy": WindowDataset(path, To=h.To, Tp=h.Tp),
                    "memory": WindowDataset(path, To=h.To, Tp=h.Tp, in_memory=True)}
        policy_spec = PolicySpec.from_dataset_spec(datasets["lazy"].spec, To=h.To, Tp=h.Tp)

        def endless(data):
            generator = torch.Generator().manual_seed(0)
            while True:
                sampler = RandomSampler(datasets[data], generator=generator)
                if data == "lazy":
                    yield from DataLoader(datasets[data], batch_size=batch_size, sampler=sampler,
                                          drop_last=True)
                else:
                    for idx in BatchSampler(sampler, batch_size, drop_last=True):
                        yield datasets[data].get_batch(idx)

        runs = []
        for name, data, bf16, overrides in PIPELINES:
            torch.manual_seed(0)
            policy = make_policy("dipcom", policy_spec, preset, stats, **overrides).to(device).train()
            runs.append({"name": name, "data": data, "bf16": bf16, "overrides": overrides,
                         "policy": policy, "opt": torch.optim.AdamW(policy.parameters(), lr=cfg.lr),
                         "batches": endless(data), "rates": []})

        def train_steps(run, n):
            policy, opt = run["policy"], run["opt"]
            t0 = time.perf_counter()
            for _ in range(n):
                batch = {k: v.to(device) for k, v in next(run["batches"]).items()}
                with torch.autocast(device_type=device_type, dtype=torch.bfloat16, enabled=run["bf16"]):
                    loss, _ = policy.compute_loss(batch)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
            return time.perf_counter() - t0

        for run in _progress(runs, "train pipelines (warm-up)"):
            train_steps(run, 2)
        for _ in _progress(range(reps), "train pipelines"):
            for run in runs:
                run["rates"].append(steps * batch_size / train_steps(run, steps))
        for dataset in datasets.values():
            dataset.close()
    base = float(np.median(runs[0]["rates"]))
    rows = []
    for run in runs:
        draws = run["overrides"].get("noise_draws", 1)
        windows = _stats(run["rates"])
        rows.append({"pipeline": run["name"], "preset": preset, "batch_size": batch_size,
                     "data": run["data"], "bf16": run["bf16"], "overrides": run["overrides"],
                     "steps_per_rep": steps, "windows_per_s": windows,
                     "denoising_samples_per_s": _stats(np.asarray(run["rates"]) * draws),
                     "speedup_windows": windows["median"] / base,
                     "speedup_denoising_samples": windows["median"] * draws / base,
                     "threads": torch.get_num_threads(), "device": device})
    return {"rows": rows, "dataset": f"synthetic grinding-shaped, {n_episodes} x {n_steps} steps, "
                                     "1 camera 96x96"}


def bench_data(sizes: Sizes, reps: int) -> dict:
    from dipcom_drake.data.throughput import benchmark_sampler
    from dipcom_drake.data.schema import DatasetSpec
    from dipcom_drake.data.synthetic import make_synthetic_dataset

    spec = DatasetSpec(task="bench", arms=("r1",), cameras=("cam0",), image_shape=(96, 96))
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        path = make_synthetic_dataset(os.path.join(folder, "bench.h5"), spec,
                                      sizes.data_episodes, sizes.data_steps, seed=0)
        for workers in _progress(sizes.data_workers, "data"):
            rates = [benchmark_sampler(path, To=2, Tp=48, batch_size=sizes.data_batch_size,
                                       num_workers=workers, n_batches=sizes.data_batches,
                                       seed=rep)["windows_per_s"] for rep in range(reps)]
            rows.append({"dataset": f"synthetic {sizes.data_episodes} x {sizes.data_steps} steps,"
                                    " 1 arm, 1 camera 96x96",
                         "num_workers": workers, "batch_size": sizes.data_batch_size,
                         "batches": sizes.data_batches, "To": 2, "Tp": 48,
                         "windows_per_s": _stats(rates)})
    return {"rows": rows}


# ------------------------------------------------------------------------------------------------
# Report.


def _fmt(x, digits=3) -> str:
    if x is None:
        return "-"
    if isinstance(x, float):
        return f"{x:.{digits}g}" if abs(x) < 1e4 else f"{x:.0f}"
    return str(x)


def _latency(s: dict | None) -> str:
    return "-" if s is None else f"{_fmt(s['median'])} / {_fmt(s['p95'])}"


def _range(s: dict, digits=3) -> str:
    return f"{_fmt(s['median'], digits)} ({_fmt(s['min'], digits)}-{_fmt(s['max'], digits)})"


def _cameras_cell(r: dict) -> str:
    """A sim row's cameras, with where their frames rendered when a row says it."""
    frames, base = r.get("frames"), r.get("baseline_frames")
    if not frames:
        return str(r["cameras"])
    if base and base != frames:
        return f"{r['cameras']} (baseline {base}, this checkout {frames})"
    return f"{r['cameras']} ({frames})"


def markdown(report: dict) -> str:
    m = report["machine"]
    lines = ["# dipcom_drake benchmark", "",
             f"`{report['command']}`" + (" (quick: smoke-test sizes)" if report["quick"] else ""),
             "", "| machine | |", "|---|---|"]
    for key in ("cpu_model", "cpu_cores_logical", "cpu_cores_usable", "memory_gib", "gpu",
                "python", "drake", "torch", "torch_threads", "numpy", "git_commit",
                "load_average_start", "load_average_end", "date_utc"):
        lines.append(f"| {key} | {_fmt(m.get(key))} |")
    lines += ["", f"Medians of {report['reps']} repetitions (min-max in parentheses).", ""]
    s = report["sections"]

    def table(title, header, rows):
        lines.extend([f"## {title}", "", "| " + " | ".join(header) + " |",
                      "|" + "---|" * len(header)])
        lines.extend("| " + " | ".join(r) + " |" for r in rows)
        lines.append("")

    for name, section in s.items():
        if "error" in section:
            lines += [f"## {name}", "", f"FAILED: `{section['error']}`", ""]
    for name, title in (("sim", "Simulation, scripted demonstrator, side by side with the "
                                 "baseline: real-time factor"),
                        ("shipped", "Closed loop with the shipped DIPCOM (safety layer on), side "
                                    "by side with the baseline: real-time factor")):
        rows = s.get(name, {}).get("rows") or []
        if rows and "ratio" in rows[0]:
            lines.append(f"Baseline: `{s[name].get('baseline')}`")
            lines.append("")
            cpu = "cpu_ratio" in rows[0]
            table(title, ["task", "policy", "cameras", "episode [s]", "baseline",
                          "this checkout", "ratio"]
                  + (["baseline (CPU time)", "this checkout (CPU time)", "ratio (CPU time)"]
                     if cpu else []),
                  [[r["task"], r["policy"], _cameras_cell(r), _fmt(r["sim_s"]),
                    _range(r["baseline_real_time_factor"]) if r["baseline_real_time_factor"]
                    else "-", _range(r["real_time_factor"]), _fmt(r["ratio"], 3)]
                   + ([_range(r["cpu_baseline_real_time_factor"]),
                       _range(r["cpu_real_time_factor"]), _fmt(r["cpu_ratio"], 3)] if cpu else [])
                   for r in rows])
    for name, run_kind in (("sim", "scripted, cameras on"),
                           ("shipped", "closed loop with the shipped DIPCOM")):
        for prof in s.get(name, {}).get("profile", []):
            table(f"Where the time goes: {prof['task']}, {run_kind} "
                  f"(real-time factor {_fmt(prof['real_time_factor'])} in this run)",
                  ["system", "ms per simulated s", "calls per simulated s", "share of wall time"],
                  [[r["system"], _fmt(r["ms_per_sim_s"]), _fmt(r["calls_per_sim_s"]),
                    f"{100 * r['fraction']:.1f} %"] for r in prof["rows"]])
    if "rows" in s.get("sim", {}) and s["sim"]["rows"] and "ratio" not in s["sim"]["rows"][0]:
        table("Simulation, scripted demonstrator: real-time factor",
              ["task", "arms", "cameras rendered", "episode [s]", "real-time factor",
               "build [s]"],
              [[r["task"], str(r["arms"]), _cameras_cell(r), _fmt(r["sim_s"]),
                _range(r["real_time_factor"]), _fmt(r["build_s"], 2)] for r in s["sim"]["rows"]])
    if "rows" in s.get("controller", {}):
        table("Controller cost per 1 kHz period (peg task, both arms)",
              ["systems", "arms", "us per period", "fraction of real time"],
              [[r["systems"], str(r["arms"]), _range(r["us_per_step"]),
                _fmt(r["fraction_of_real_time"], 2)] for r in s["controller"]["rows"]])
    if "rows" in s.get("policy", {}):
        table("Policy chunk latency (cpu preset, 1 camera 96x96, To 2, Tp 48, batch 1)",
              ["policy", "DDIM steps", "parameters", "median [ms]", "p95 [ms]", "chunks",
               "device"],
              [[r["policy"], _fmt(r["ddim_steps"]), _fmt(r["parameters"]),
                _fmt(r["latency_median_ms"]), _fmt(r["latency_p95_ms"]), str(r["chunks"]),
                r["device"]] for r in s["policy"]["rows"]])
    if "rows" in s.get("train", {}):
        table("Training throughput (1 camera 96x96, forward + backward + AdamW)",
              ["policy", "preset", "batch", "parameters", "samples/s", "device"],
              [[r["policy"], r["preset"], str(r["batch_size"]), _fmt(r["parameters"]),
                _range(r["samples_per_s"]), r["device"]] for r in s["train"]["rows"]])
    if "pipelines" in s.get("train", {}):
        p = s["train"]["pipelines"]
        table(f"DIPCOM training pipelines side by side ({p['dataset']}; next batch + forward + "
              "backward + AdamW; speed-up against the first row, medians)",
              ["pipeline", "preset", "batch", "windows/s", "denoising samples/s",
               "speed-up (windows)", "speed-up (denoising samples)", "threads"],
              [[r["pipeline"], r["preset"], str(r["batch_size"]), _range(r["windows_per_s"]),
                _range(r["denoising_samples_per_s"]), f"{r['speedup_windows']:.2f}x",
                f"{r['speedup_denoising_samples']:.2f}x", str(r["threads"])]
               for r in p["rows"]])
    if "rows" in s.get("closed-loop", {}):
        table("Closed loop: DIPCOM drives the cell (chunk latency measured in the loop; "
              f"safety layer {s['closed-loop'].get('safety_layer', 'off').upper()})",
              ["task", "arms", "cameras", "preset", "To/Tp/Ta", "DDIM steps", "episode [s]",
               "torch threads", "real-time factor", "chunk latency median / p95 [ms]"],
              [[r["task"], str(r["arms"]), str(r["cameras"]), r["preset"],
                f"{r['To']}/{r['Tp']}/{r['Ta']}", str(r["ddim_steps"]), _fmt(r["sim_s"]),
                str(r["torch_threads"]), _range(r["real_time_factor"]),
                _latency(r["chunk_latency_ms"])] for r in s["closed-loop"]["rows"]])
    if "rows" in s.get("data", {}):
        table("Dataset sampler (shuffled DataLoader over WindowDataset)",
              ["dataset", "workers", "batch", "windows/s"],
              [[r["dataset"], str(r["num_workers"]), str(r["batch_size"]),
                _range(r["windows_per_s"])] for r in s["data"]["rows"]])
    return "\n".join(lines)


def output_paths(out: str) -> tuple[Path, Path]:
    """(json path, markdown path) of --out."""
    path = Path(out)
    if path.suffix == ".json":
        return path, path.with_suffix(".md")
    return path / "benchmark.json", path / "benchmark.md"


# ------------------------------------------------------------------------------------------------
# Command line.


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a whole number, got {text!r}") from None
    if not 1 <= value <= 1000:
        raise argparse.ArgumentTypeError(f"must be between 1 and 1000, got {value}")
    return value


def _duration(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number of seconds, got {text!r}") from None
    if not 0 < value <= 600:
        raise argparse.ArgumentTypeError(f"must be in (0, 600] seconds, got {value}")
    return value


def _tasks(text: str) -> tuple[str, ...]:
    from dipcom_drake.scenario import TASK_NAMES

    tasks = tuple(t.strip() for t in text.split(",") if t.strip())
    unknown = [t for t in tasks if t not in TASK_NAMES]
    if not tasks or unknown:
        raise argparse.ArgumentTypeError(
            f"unknown task(s) {unknown or text!r}; tasks: {','.join(TASK_NAMES)}")
    return tasks


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m dipcom_drake.benchmark", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("sections", nargs="+", metavar="SECTION",
                        help=f"what to measure: all or any of {', '.join(SECTIONS)}")
    parser.add_argument("--out", required=True,
                        help="output folder (benchmark.json and benchmark.md in it), or a .json "
                             "file (the .md beside it)")
    parser.add_argument("--quick", action="store_true",
                        help="every section at its smallest size: a smoke test, well under a "
                             "minute")
    parser.add_argument("--reps", type=_positive_int, default=None,
                        help="repetitions of every measurement (episodes, timing runs; latency: "
                             "10 chunks per repetition); default 3, 1 with --quick")
    parser.add_argument("--tasks", type=_tasks, default=None,
                        help="sim section: comma-separated tasks; default all four (peg with "
                             "--quick)")
    parser.add_argument("--duration", type=_duration, default=None,
                        help="episode length [s] of the sim and closed-loop sections; default "
                             "2 (0.1 and 0.2 with --quick)")
    parser.add_argument("--threads", type=_positive_int, default=None,
                        help="torch intra-op threads (torch.set_num_threads) of the torch "
                             "sections; default torch's (the closed-loop section also runs 1)")
    parser.add_argument("--baseline", default=None, metavar="DIR",
                        help="sim and shipped sections: run them side by side with the checkout "
                             "in DIR (alternating subprocesses) and report the ratio")
    parser.add_argument("--render", choices=("auto", "inline", "worker"), default="auto",
                        help="sim section: where the scripted runs' camera frames render: in "
                             "a second process (worker; auto where the machine has 2 cores "
                             "or more, as run_episode does) or in the simulation's thread "
                             "(inline)")
    parser.add_argument("--profile", action="store_true",
                        help="sim section: add a per-system cost table of every task")
    parser.add_argument("--device", default="cpu",
                        help="torch device of the policy and train sections: cpu or cuda[:N]")
    return parser


def _check_args(parser, args) -> list[str]:
    sections = []
    for s in args.sections:
        if s == "all":
            sections.extend(SECTIONS)
        elif s in SECTIONS or s in EXTRA_SECTIONS:
            sections.append(s)
        else:
            parser.error(f"unknown section {s!r}; choose all or any of "
                         f"{', '.join(SECTIONS + EXTRA_SECTIONS)}")
    sections = [s for s in SECTIONS + EXTRA_SECTIONS if s in sections]  # canonical order
    if args.baseline is not None and not (Path(args.baseline) / "dipcom_drake").is_dir():
        parser.error(f"--baseline {args.baseline}: not a checkout of this project (no "
                     "dipcom_drake/ in it)")
    try:
        cli_checks.torch_device("--device", args.device)
        (cli_checks.output_file if Path(args.out).suffix == ".json"
         else cli_checks.output_dir)("--out", args.out)
    except cli_checks.UsageError as e:
        parser.error(cli_checks.one_line(e))
    return sections


def _sim_section(sizes: Sizes, reps: int, tasks, baseline, profile: bool,
                 render: str = "auto") -> dict:
    if baseline is not None:
        result = bench_sim_side_by_side(sizes, reps, tasks, baseline, render)
    else:
        result = bench_sim(sizes, reps, tasks, render)
    if profile:
        result["profile"] = [profile_sim(task, sizes.sim_duration, render=render)
                             for task in _progress(tuple(tasks or sizes.sim_tasks), "profile")]
    return result


_PROFILE_SHIPPED_PROBE = (
    "import json, sys\n"
    "from dipcom_drake.benchmark import profile_shipped\n"
    "json.dump(profile_shipped(sys.argv[1], float(sys.argv[2])), open(sys.argv[3], 'w'))\n")


def _shipped_section(sizes: Sizes, reps: int, tasks, baseline, profile: bool) -> dict:
    result = bench_shipped(sizes, reps, tasks, baseline)
    if profile:
        # One subprocess per task: many VTK render engines built in one process after the
        # sim section's profiles crashed it (a segfault in libc, version 0.1.7).
        here = Path(__file__).resolve().parents[1]
        profiles = []
        with tempfile.TemporaryDirectory() as folder:
            for task in _progress(tuple(tasks or sizes.sim_tasks), "profile shipped"):
                out = Path(folder) / f"{task}.json"
                profiles.append(_subprocess_json(
                    ["-c", _PROFILE_SHIPPED_PROBE, task, str(sizes.closed_loop_duration),
                     str(out)], here, out))
        result["profile"] = [p for p in profiles if p is not None]
    return result


def run(sections, sizes: Sizes, reps: int, tasks=None, device: str = "cpu",
        baseline: str | None = None, profile: bool = False, render: str = "auto") -> dict:
    """Runs the sections; a section that fails records its error (the others still run)."""
    functions = {
        "sim": lambda: _sim_section(sizes, reps, tasks, baseline, profile, render),
        "shipped": lambda: _shipped_section(sizes, reps, tasks, baseline, profile),
        "controller": lambda: bench_controller(sizes, reps),
        "policy": lambda: bench_policy(sizes, reps, device),
        "train": lambda: bench_train(sizes, reps, device),
        "closed-loop": lambda: bench_closed_loop(sizes, reps),
        "data": lambda: bench_data(sizes, reps),
    }
    results = {}
    for name in sections:
        start = time.perf_counter()
        try:
            results[name] = functions[name]()
        except Exception as e:  # noqa: BLE001 - reported in the results, and by the exit code
            traceback.print_exc()
            results[name] = {"error": f"{type(e).__name__}: {e}"}
        results[name]["seconds"] = time.perf_counter() - start
        print(f"benchmark: {name} done in {results[name]['seconds']:.1f} s", file=sys.stderr)
    return results


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    sections = _check_args(parser, args)
    sizes = QUICK if args.quick else FULL
    if args.duration is not None:
        sizes = Sizes(**{**asdict(sizes), "sim_duration": args.duration,
                         "closed_loop_duration": args.duration})
    reps = args.reps or (1 if args.quick else 3)
    command = "python -m dipcom_drake.benchmark " + " ".join(
        argv if argv is not None else sys.argv[1:])
    import torch

    threads_before = torch.get_num_threads()
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    try:
        machine = machine_info()
        start = time.perf_counter()
        results = run(sections, sizes, reps, tasks=args.tasks, device=args.device,
                      baseline=args.baseline, profile=args.profile, render=args.render)
    finally:
        torch.set_num_threads(threads_before)
    machine["load_average_end"] = [round(x, 2) for x in os.getloadavg()]
    report = {"command": command, "quick": args.quick, "reps": reps, "sizes": asdict(sizes),
              "machine": machine, "seconds": time.perf_counter() - start, "sections": results}
    json_path, md_path = output_paths(args.out)
    json_path.parent.mkdir(parents=True, exist_ok=True)
    json_path.write_text(json.dumps(report, indent=2) + "\n")
    md_path.write_text(markdown(report) + "\n")
    print(f"benchmark: wrote {json_path} and {md_path} ({report['seconds']:.0f} s)",
          file=sys.stderr)
    failed = [name for name, r in results.items() if "error" in r]
    if failed:
        print(f"benchmark: FAILED sections: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())

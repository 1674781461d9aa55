"""Measurements side by side with another checkout (``--baseline DIR``): the sim section's and
the shipped checkpoints' real-time factors, each run in a subprocess per checkout, alternating,
so that both see the same machine load."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from dipcom_drake.benchmark.rollouts import has_shipped_dipcom
from dipcom_drake.benchmark.sizes import Sizes, progress_bar, summary_stats
from dipcom_drake.scenario import REPO_ROOT


# LP_NUM_THREADS as the user set it (None: unset) when this module was imported.
_USER_LP_NUM_THREADS = os.environ.get("LP_NUM_THREADS")


def subprocess_json(command, tree: Path, out: Path) -> dict:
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


def trees(baseline: str | None) -> list[tuple[str, Path]]:
    here = REPO_ROOT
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
        for rep in progress_bar(range(reps), "sim side by side"):
            for label, tree in trees(baseline):
                out = Path(folder) / f"{label}_{rep}.json"
                rows = subprocess_json(["-c", _SIM_PROBE, ",".join(tasks),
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
                     "baseline_real_time_factor": summary_stats(base) if base else None,
                     "real_time_factor": summary_stats(cur),
                     "ratio": (float(np.median(cur)) / float(np.median(base))) if base else None})
    return rows


def bench_shipped(sizes: Sizes, reps: int, tasks=None, baseline: str | None = None) -> dict:
    """Real-time factor of every task in closed loop with its shipped DIPCOM checkpoint, as a
    user runs it (``python -m dipcom_drake.simulate --task T --policy dipcom --no-meshcat``:
    cameras render the frames the policy reads, safety layer on), in a subprocess per run;
    with a baseline checkout, alternating with it run by run. Tasks without a shipped
    checkpoint are left out. The factor is simulate's own (timed after the build; it includes
    the first camera render, about 1 s)."""
    tasks = [t for t in (tasks or sizes.sim_tasks) if has_shipped_dipcom(t)]
    values = {}
    with tempfile.TemporaryDirectory() as folder:
        jobs = [(rep, task) for rep in range(reps) for task in tasks]
        for rep, task in progress_bar(jobs, "shipped"):
            for label, tree in trees(baseline):
                out = Path(folder) / f"{label}_{task}_{rep}.json"
                result = subprocess_json(
                    ["-m", "dipcom_drake.simulate", "--task", task, "--policy", "dipcom",
                     "--no-meshcat", "--duration", str(sizes.closed_loop_duration), "--seed",
                     str(1000 + rep), "--json", str(out)], tree, out)
                values.setdefault((task, "as read"), {}).setdefault(label, []).append(
                    result["real_time_factor"])
    return {"baseline": str(Path(baseline).resolve()) if baseline else None,
            "safety_layer": "on",
            "rows": _side_by_side_rows(values, sizes.closed_loop_duration, "dipcom (shipped)")}

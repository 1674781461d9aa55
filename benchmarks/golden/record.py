"""Golden records of short deterministic runs, to show that a refactor changes no behaviour.

    python benchmarks/golden/record.py --out benchmarks/golden/before.json
    python benchmarks/golden/record.py --out after.json --compare benchmarks/golden/before.json

For each task it runs a short episode (--duration s of sim time, the first seed of the
selection split) with the shipped default policy and with the scripted demonstrator, the way
``python -m dipcom_drake.simulate`` does (its functions, no Meshcat, no video), and records the
summary and a hash of every logged series (times, actions, observations, task signals) and of
the final discrete state, rounded to 1e-9. It also records one
``python -m dipcom_drake.evaluate --task peg --policies scripted --rollouts 1`` run
(results.json and hashes of forces.npz and paths.npz). Wall-clock fields (wall time,
real-time factor, policy latency, the machine, the command) are left out: they differ from run
to run.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

TASK_ORDER = ("grinding", "eraser", "peg", "peg_cuboid")
POLICY_ORDER = ("default", "scripted")
# Keys whose values come from the wall clock or the machine, left out at any depth.
CLOCK_KEYS = {"wall_time_s", "real_time_factor", "policy_latency", "rtf", "machine",
              "command", "timestamp", "started", "finished", "date", "latency_ms",
              "median_ms", "p95_ms", "max_ms", "elapsed_s", "wall_s", "created",
              "policy_latency_s", "max_policy_latency_ms", "median_policy_latency_ms"}
# Logged signals measured by the wall clock (policy inference time).
CLOCK_SIGNALS = ("latency",)
DECIMALS = 9


def array_hash(values) -> str:
    """sha256 of `values` as float64 rounded to DECIMALS (-0.0 folded into 0.0)."""
    a = np.asarray(values)
    if a.dtype.kind in "fc" or a.dtype.kind in "iub":
        a = np.round(a.astype(np.float64), DECIMALS) + 0.0
    digest = hashlib.sha256(str(a.shape).encode())
    digest.update(np.ascontiguousarray(a).tobytes())
    return digest.hexdigest()[:16]


def without_clock(value):
    """`value` with every CLOCK_KEYS entry removed (dicts and lists, at any depth)."""
    if isinstance(value, dict):
        return {k: without_clock(v) for k, v in value.items() if k not in CLOCK_KEYS}
    if isinstance(value, list):
        return [without_clock(v) for v in value]
    if isinstance(value, float):
        return round(value, DECIMALS) + 0.0 if value == value else "nan"
    return value


def final_state_hashes(log) -> dict:
    """A hash of each system's final discrete and continuous state, by system name (the
    policy system's last chunk latency, a wall-clock time, left out)."""
    hashes = {}
    for system in log.cell.diagram.GetSystems():
        context = system.GetMyContextFromRoot(log.context)
        clock_group = getattr(system, "_latency_index", None)
        parts = [array_hash(context.get_discrete_state(i).value())
                 for i in range(context.num_discrete_state_groups()) if i != clock_group]
        if context.num_continuous_states():
            parts.append(array_hash(context.get_continuous_state_vector().CopyToVector()))
        if parts:
            hashes[system.get_name()] = hashlib.sha256("".join(parts).encode()).hexdigest()[:16]
    return hashes


def episode_record(task: str, policy: str, duration: float, seed: int) -> dict:
    """One episode as simulate runs it (main -> check_args -> run_scenario -> run_episode)."""
    from dipcom_drake import simulate
    from dipcom_drake.rollout import needs_frame_hold, run_episode
    from dipcom_drake.simulate import summary
    from dipcom_drake.scenario_load import load_scenario

    parser = simulate.build_parser()
    args = parser.parse_args(["--task", task, "--policy", policy, "--duration", str(duration),
                              "--seed", str(seed), "--no-meshcat"])
    scenario = load_scenario(args.task)
    args.policy = simulate.resolve_default_policy(args.policy, scenario.task, scenario.driver)
    loaded, checkpoint = simulate.check_args(parser, args, scenario)
    scenario = simulate.run_scenario(args, scenario, checkpoint)
    frame_hold = needs_frame_hold(loaded is not None, False)
    start = time.perf_counter()
    log = run_episode(scenario, duration=duration, cameras=True, record_images=False,
                      policy_name=args.policy, frame_hold=frame_hold, policy=loaded)
    wall = time.perf_counter() - start
    series = {"times": array_hash(log.times), "actions": array_hash(log.actions)}
    series.update({f"obs/{k}": array_hash(v) for k, v in sorted(log.obs.items())
                   if not k.endswith(".rgb")})
    series.update({f"signal/{k}": array_hash(v) for k, v in sorted(log.signals.items())
                   if not any(word in k for word in CLOCK_SIGNALS)})
    return {"policy": args.policy, "summary": without_clock(summary(log)), "series": series,
            "final_state": final_state_hashes(log), "steps": int(len(log.times)),
            "_wall_s": round(wall, 1)}


def evaluate_record(duration: float) -> dict:
    """results.json of one scripted peg evaluation, without the clock and machine fields."""
    with tempfile.TemporaryDirectory() as out:
        command = [sys.executable, "-m", "dipcom_drake.evaluate", "--task", "peg",
                   "--policies", "scripted", "--rollouts", "1", "--duration", str(duration),
                   "--no-video", "--no-html", "--out", out]
        subprocess.run(command, check=True, env=dict(os.environ), stdout=subprocess.DEVNULL)
        results = without_clock(json.loads((Path(out) / "results.json").read_text()))
        for name in ("forces.npz", "paths.npz"):
            with np.load(Path(out) / name) as arrays:
                results[f"series/{name}"] = {k: array_hash(arrays[k]) for k in sorted(arrays)}
    return results


def compare(a: dict, b: dict, where: str = "") -> list[str]:
    """The differences between two records, one line each (keys starting with _ skipped)."""
    lines = []
    if isinstance(a, dict) and isinstance(b, dict):
        for key in sorted(set(a) | set(b)):
            if str(key).startswith("_"):
                continue
            if key not in a or key not in b:
                lines.append(f"{where}/{key}: only in {'after' if key not in a else 'before'}")
            else:
                lines += compare(a[key], b[key], f"{where}/{key}")
    elif isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        for i, (x, y) in enumerate(zip(a, b)):
            lines += compare(x, y, f"{where}[{i}]")
    elif a != b:
        lines.append(f"{where}: {a!r} -> {b!r}")
    return lines


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, required=True, help="JSON file to write")
    p.add_argument("--compare", type=Path, default=None,
                   help="a record to compare with: exit 1 and list the differences if any")
    p.add_argument("--duration", type=float, default=3.0, help="sim seconds per run (3)")
    p.add_argument("--tasks", default=",".join(TASK_ORDER), help="comma-separated tasks")
    args = p.parse_args(argv)
    from dipcom_drake.splits import SPLITS

    seed = SPLITS["selection"].first
    record = {"duration_s": args.duration, "seed": seed, "episodes": {}}
    for task in args.tasks.split(","):
        for policy in POLICY_ORDER:
            entry = episode_record(task, policy, args.duration, seed)
            record["episodes"][f"{task}/{policy}"] = entry
            print(f"{task}/{policy} ({entry['policy']}): {entry['_wall_s']} s", file=sys.stderr)
    record["evaluate_peg_scripted"] = evaluate_record(args.duration)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(record, indent=1, sort_keys=True, default=float) + "\n")
    if args.compare is None:
        return 0
    differences = compare(json.loads(args.compare.read_text()), json.loads(args.out.read_text()))
    print("\n".join(differences) or "identical", file=sys.stderr)
    return 1 if differences else 0


if __name__ == "__main__":
    sys.exit(main())

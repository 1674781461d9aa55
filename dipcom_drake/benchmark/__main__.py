"""Benchmarks of the whole stack, written as JSON and a markdown table with the machine.

    python -m dipcom_drake.benchmark all --out benchmarks/run            # about 10 min, 2 cores
    python -m dipcom_drake.benchmark all --quick --out outputs/bench       # smoke test, < 1 min
    python -m dipcom_drake.benchmark policy controller --reps 5 --out outputs/bench.json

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
import json
import os
import sys
import tempfile
import time
import traceback
from dataclasses import asdict
from pathlib import Path

from dipcom_drake import cli_checks
from dipcom_drake.benchmark.controller import bench_controller
from dipcom_drake.benchmark.learning import bench_data, bench_policy, bench_train
from dipcom_drake.benchmark.machine import machine_info
from dipcom_drake.benchmark.report import markdown, output_paths
from dipcom_drake.benchmark.rollouts import bench_closed_loop, bench_sim, profile_sim
from dipcom_drake.benchmark.side_by_side import (
    bench_shipped, bench_sim_side_by_side, subprocess_json,
)
from dipcom_drake.benchmark.sizes import (
    EXTRA_SECTIONS, FULL, QUICK, SECTIONS, Sizes, progress_bar,
)
from dipcom_drake.scenario import REPO_ROOT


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
                             for task in progress_bar(tuple(tasks or sizes.sim_tasks), "profile")]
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
        here = REPO_ROOT
        profiles = []
        with tempfile.TemporaryDirectory() as folder:
            for task in progress_bar(tuple(tasks or sizes.sim_tasks), "profile shipped"):
                out = Path(folder) / f"{task}.json"
                profiles.append(subprocess_json(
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

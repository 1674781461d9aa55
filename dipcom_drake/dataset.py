"""Inspect, plot and replay demonstration datasets.

    python -m dipcom_drake.dataset info outputs/grinding.h5
    python -m dipcom_drake.dataset plot outputs/grinding.h5 --out outputs/plots
    python -m dipcom_drake.dataset replay outputs/grinding.h5 --episode 3

`replay` needs the simulator: it imports `dipcom_drake.replay` lazily and calls

    replay_episode(path: str, episode: int, out: str | None = None) -> None

which re-runs the episode's resolved scenario with its recorded actions (and, with `out`,
writes what it produced there). Everything else uses numpy, h5py and matplotlib only.
"""

from __future__ import annotations

import argparse
import collections
import importlib
import json
import os
import sys

import numpy as np

from dipcom_drake import cli_checks
from dipcom_drake.data.reader import LOWDIM_KEYS, DatasetReader
from dipcom_drake.data.schema import DatasetError

REPLAY_MODULE = "dipcom_drake.replay"
REPLAY_FUNCTION = "replay_episode"


def dataset_summary(reader: DatasetReader) -> dict:
    """Everything `info` prints, as a JSON-serializable dict."""
    spec = reader.spec
    for k in reader.episode_ids:  # every episode's arrays finite (a DatasetError names the row)
        reader.load_lowdim(k)
    attrs = {k: reader.episode_attrs(k) for k in reader.episode_ids}
    lengths = [reader.episode_length(k) for k in reader.episode_ids]
    flags = collections.Counter(f for a in attrs.values() for f in a.flags)
    summary = {
        "path": reader.path,
        "task": spec.task, "arms": list(spec.arms), "cameras": list(spec.cameras),
        "image_shape": list(spec.image_shape), "action_rate_hz": spec.action_rate_hz,
        "dims": {"observation.state": spec.state_dim, "observation.wrench": spec.wrench_dim,
                 "action": spec.action_dim},
        "episodes": reader.n_episodes,
        "successful": sum(a.success for a in attrs.values()),
        "failed": sum(not a.success for a in attrs.values()),
        "steps": int(sum(lengths)),
        "seconds": float(sum(lengths) / spec.action_rate_hz),
        "length": ({"min": int(min(lengths)), "mean": float(np.mean(lengths)),
                    "max": int(max(lengths))} if lengths else None),
        "styles": {str(s): n for s, n in sorted(collections.Counter(
            a.style for a in attrs.values()).items())},
        "success_by_style": {str(s): sum(a.success for a in attrs.values() if a.style == s)
                             for s in sorted({a.style for a in attrs.values()})},
        "flags": dict(sorted(flags.items())),
        "file_mb": os.path.getsize(reader.path) / 1e6,
    }
    ids = reader.select(include_failed=False) or reader.select(include_failed=True)
    summary["statistics_over"] = ("successful episodes" if reader.select() else
                                  "all episodes (none successful)") if ids else "no episodes"
    if ids:
        from dipcom_drake.data.stats import compute_stats
        stats = compute_stats(reader, include_failed=not reader.select())
        names = {"observation.state": spec.state_names(),
                 "observation.wrench": spec.wrench_names(), "action": spec.action_names()}
        summary["statistics"] = {
            key: {name: {s: float(stats[key][s][i]) for s in ("min", "max", "mean", "std")}
                  for i, name in enumerate(names[key])} for key in LOWDIM_KEYS}
    return summary


def format_summary(summary: dict) -> str:
    lines = [
        f"dataset   {summary['path']} ({summary['file_mb']:.1f} MB)",
        f"task      {summary['task']}   arms {', '.join(summary['arms'])}   cameras "
        f"{', '.join(summary['cameras']) or '-'} ({summary['image_shape'][0]}x"
        f"{summary['image_shape'][1]})   action rate {summary['action_rate_hz']:g} Hz",
        "dims      " + "   ".join(f"{k} {v}" for k, v in summary["dims"].items()),
        f"episodes  {summary['episodes']} ({summary['successful']} successful, "
        f"{summary['failed']} failed)   steps {summary['steps']} "
        f"({summary['seconds']:.1f} s)",
    ]
    if summary["length"]:
        lengths = summary["length"]
        lines.append(f"length    min {lengths['min']}   mean {lengths['mean']:.1f}   "
                     f"max {lengths['max']} steps")
    lines.append("styles    " + ("   ".join(
        f"{s}: {n} ({summary['success_by_style'][s]} successful)"
        for s, n in summary["styles"].items()) or "-"))
    lines.append("flags     " + ("   ".join(f"{f}: {n}" for f, n in summary["flags"].items())
                                 or "-"))
    for key, per_dim in summary.get("statistics", {}).items():
        lines.append(f"\n{key} over {summary['statistics_over']}")
        lines.append(f"  {'':26s}{'min':>11s}{'max':>11s}{'mean':>11s}{'std':>11s}")
        for name, s in per_dim.items():
            lines.append(f"  {name:26s}" + "".join(f"{s[v]:11.4g}" for v in
                                                    ("min", "max", "mean", "std")))
    return "\n".join(lines)


def run_info(args) -> int:
    with DatasetReader(args.path) as reader:
        summary = dataset_summary(reader)
    print(json.dumps(summary, indent=1) if args.json else format_summary(summary))
    return 0


def run_plot(args) -> int:
    from dipcom_drake.data import figures

    cli_checks.output_dir("--out", args.out)
    cli_checks.integer("--frame-episodes", args.frame_episodes, low=1)
    cli_checks.integer("--frame-times", args.frame_times, low=1)
    with DatasetReader(args.path) as reader:
        stem = os.path.splitext(os.path.basename(args.path))[0]
        written = [figures.plot_force_profile(
            reader, os.path.join(args.out, f"{stem}_force.png"), include_failed=args.include_failed,
            axis=args.force_axis, prefer_contact=not args.wrench_only)]
        for camera in reader.spec.cameras:
            written.append(figures.plot_frame_grid(
                reader, os.path.join(args.out, f"{stem}_frames_{camera}.png"), camera,
                n_episodes=args.frame_episodes, n_times=args.frame_times))
    for path in written:
        print(f"wrote {path}")
    return 0


def run_replay(args) -> int:
    cli_checks.output_dir("--out", args.out)
    with DatasetReader(args.path) as reader:
        reader.episode_length(args.episode)  # a clear error for a missing episode, before sim
    try:
        module = importlib.import_module(REPLAY_MODULE)
    except ModuleNotFoundError as e:
        if e.name != REPLAY_MODULE:
            raise
        print(f"error: replay needs the simulator module {REPLAY_MODULE}, which is not "
              f"installed in this checkout (it must define {REPLAY_FUNCTION}(path, episode, "
              f"out=None)); info and plot work without it", file=sys.stderr)
        return 3
    replay_episode = getattr(module, REPLAY_FUNCTION, None)
    if replay_episode is None:
        print(f"error: {REPLAY_MODULE} has no function {REPLAY_FUNCTION}(path, episode, out=None)",
              file=sys.stderr)
        return 3
    replay_episode(args.path, args.episode, out=args.out)
    return 0


def run_export(args) -> int:
    from dipcom_drake.data.lerobot import export_lerobot

    info = export_lerobot(args.path, args.out, overwrite=args.overwrite,
                          include_failed=not args.successful_only)
    print(f"wrote {args.out}: LeRobotDataset {info['codebase_version']}, "
          f"{info['total_episodes']} episodes, {info['total_frames']} frames at {info['fps']} fps")
    return 0


def run_import(args) -> int:
    from dipcom_drake.data.lerobot import import_lerobot

    import_lerobot(args.path, args.out, overwrite=args.overwrite)
    with DatasetReader(args.out) as reader:
        print(f"wrote {args.out}: {reader.n_episodes} episodes, {reader.n_steps} steps")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m dipcom_drake.dataset",
                                     description="Inspect, plot and replay demonstration datasets "
                                                 "(one HDF5 file per task).")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    info = commands.add_parser("info", help="print episodes, steps, dims, statistics, styles",
                               description="Validate a dataset and print its summary: episodes, "
                                           "steps, dims, per-dimension statistics of state, "
                                           "wrench and action, demonstrator styles, success "
                                           "and flag counts.")
    info.add_argument("path", help="dataset file (.h5)")
    info.add_argument("--json", action="store_true", help="print the summary as JSON")
    info.set_defaults(run=run_info)

    plot = commands.add_parser("plot", help="write the force profile and frame grid PNGs",
                               description="Write <stem>_force.png (mean and standard deviation "
                                           "over demonstrations of each arm's normal contact "
                                           "force over time) and <stem>_frames_<camera>.png "
                                           "(a few episodes x a few times) into --out.")
    plot.add_argument("path", help="dataset file (.h5)")
    plot.add_argument("--out", required=True, help="folder for the PNG files (created)")
    plot.add_argument("--force-axis", choices=("x", "y", "z", "norm"), default="z",
                      help="wrench force component whose magnitude is the normal force when an "
                           "episode has no <arm>.contact_normal_force (default z, the tool axis)")
    plot.add_argument("--wrench-only", action="store_true",
                      help="use the wrench even where contact_normal_force is recorded")
    plot.add_argument("--include-failed", action="store_true",
                      help="include failed episodes in the force profile")
    plot.add_argument("--frame-episodes", type=int, default=4,
                      help="episodes (rows) in the frame grid (default 4)")
    plot.add_argument("--frame-times", type=int, default=5,
                      help="frames per episode (columns) in the frame grid (default 5)")
    plot.set_defaults(run=run_plot)

    replay = commands.add_parser("replay", help="re-simulate one episode from its actions",
                                 description=f"Re-run one episode's scenario with its recorded "
                                             f"actions through {REPLAY_MODULE}."
                                             f"{REPLAY_FUNCTION} (needs the simulator).")
    replay.add_argument("path", help="dataset file (.h5)")
    replay.add_argument("--episode", type=int, required=True, help="episode index k (demo_<k>)")
    replay.add_argument("--out", default=None,
                        help="folder for what the replay writes (e.g. a Meshcat recording)")
    replay.set_defaults(run=run_replay)

    export = commands.add_parser("export", help="write a dataset in another format (LeRobot)",
                                 description="Write the dataset as a LeRobotDataset v3.0 folder "
                                             "(parquet + mp4 + meta/; see "
                                             "dipcom_drake.data.lerobot and docs/lerobot.md).")
    export.add_argument("path", help="dataset file (.h5)")
    export.add_argument("out", help="folder to write (created; must be empty or absent)")
    export.add_argument("--format", choices=("lerobot",), default="lerobot",
                        help="output format (default lerobot: LeRobotDataset v3.0)")
    export.add_argument("--successful-only", action="store_true",
                        help="leave out the episodes whose success is False")
    export.add_argument("--overwrite", action="store_true", help="replace an existing folder")
    export.set_defaults(run=run_export)

    imp = commands.add_parser("import", help="read a LeRobot dataset folder into a .h5 file",
                              description="Read a LeRobotDataset v3.0 folder written by export "
                                          "(its meta/dipcom_drake.json gives task, arms and "
                                          "cameras) into a dataset file.")
    imp.add_argument("path", help="LeRobotDataset v3.0 folder")
    imp.add_argument("out", help="dataset file to write (.h5)")
    imp.add_argument("--format", choices=("lerobot",), default="lerobot",
                     help="input format (default lerobot)")
    imp.add_argument("--overwrite", action="store_true", help="replace an existing file")
    imp.set_defaults(run=run_import)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.run(args)
    except (DatasetError, cli_checks.UsageError) as e:
        print(f"error: {cli_checks.one_line(e)}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

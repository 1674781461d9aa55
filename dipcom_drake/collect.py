"""Collect scripted demonstrations of a task into a dataset (one HDF5 file per task).

    python -m dipcom_drake.collect --task peg --out outputs/peg.h5
    python -m dipcom_drake.collect --task peg --episodes 6 --out /tmp/peg.h5 --workers 2 \\
        --image-size 64 64 --duration 10
    python -m dipcom_drake.collect --task peg --out outputs/peg.h5 --resume
    python -m dipcom_drake.collect --task peg --out outputs/peg.h5 --engine ray \\
        --ray-address HEAD:6379

Episode k of a collection with base seed S runs the task's scripted demonstrator in style
k % num_styles with seed S + k, from a start that ``TASKS[task].randomize(scenario, S + k)``
draws, so episode k is the same whether collected fresh, resumed or in another worker. Every
finished episode is committed through :class:`dipcom_drake.data.DatasetWriter` (crash safe:
killing the process loses at most the episodes not yet written) with its style, seed, success
(see ``Task.success``), metrics, flags and the resolved scenario YAML (its driver: the
scripted demonstrator in the episode's style). Episodes whose scripted
run failed the task are kept, with success = False and the flag ``failed_task``.

Episodes are written in index order, so a file always holds episodes 0..m-1 and ``--resume``
continues with episode m. Only the active arms of the scenario go into the dataset. Episodes
run on the local engine (``--workers`` processes) or as Ray tasks (``--engine ray``, see
dipcom_drake.engine); one that finishes early waits for those before it, and a failed one is
reported with its seed and run once more. Each episode's camera frames render in a second
process (:mod:`dipcom_drake.frame_renderer`) where the local engine leaves a core for it
(``--workers 1`` on 2 cores); otherwise inline
(:func:`dipcom_drake.engine.frame_render_mode_for`).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

from dipcom_drake import cli_checks
from dipcom_drake.data import DatasetError, DatasetReader, DatasetWriter, journal
from dipcom_drake.engine import (
    EngineError, EngineOptions, add_engine_arguments, engine_options, engine_session,
    frame_render_mode_for, in_job_order, run_jobs,
)
from dipcom_drake.recording import (
    dataset_spec, episode_attrs, episode_from_log, episode_scenario, with_image_size,
)
from dipcom_drake.scenario import TASK_NAMES, ScenarioError
from dipcom_drake.scenario_load import load_scenario
from dipcom_drake.task_lookup import registered_task

# One episode (runs in the parent or in a worker process) ---------------------------------------

@dataclasses.dataclass(frozen=True)
class EpisodeJob:
    task: str  # task name
    index: int  # episode index k in the dataset
    style: int  # demonstrator style, k % num_styles
    seed: int  # S + k
    duration: float | None  # simulated seconds (None: the scenario's episode duration)
    image_size: tuple[int, int] | None  # (H, W) camera override, or None
    images: bool  # render and record the cameras
    # Where the frames render (rollout.frame_render_mode): "auto" (a second process for each
    # episode), or "inline" where every core already runs an episode.
    render: str = "auto"


def job_for(task: str, index: int, base_seed: int, duration, image_size, images) -> EpisodeJob:
    return EpisodeJob(task=task, index=index, style=index % registered_task(task).num_styles,
                      seed=base_seed + index, duration=duration,
                      image_size=None if image_size is None else tuple(image_size),
                      images=images)


def run_job(job: EpisodeJob) -> dict:
    """Simulates one episode; returns {"index", "episode", "attrs", "summary"} (picklable)."""
    from dipcom_drake.rollout import run_episode

    start = time.perf_counter()
    scenario = episode_scenario(job.task, job.seed, job.image_size)
    scenario.driver.kind, scenario.driver.style = "scripted", job.style
    spec = dataset_spec(scenario, job.images)
    log = run_episode(scenario, duration=job.duration, cameras=job.images,
                      record_images=job.images, render=job.render)
    attrs = episode_attrs(log, job.style, job.seed)
    primary = registered_task(job.task).primary_metric
    summary = {**log.summary(), "episode": job.index, "primary_metric": primary,
               "primary_value": log.metrics.get(primary), "success": attrs.success,
               "length": len(log.times), "wall_s": time.perf_counter() - start}
    return {"index": job.index, "episode": episode_from_log(log, spec), "attrs": attrs,
            "summary": summary}


def format_summary(s: dict) -> str:
    metric = ""
    if s["primary_metric"] and s["primary_metric"] != "success":
        metric = f"  {s['primary_metric']} {s['primary_value']:.4g}"
    return (f"episode {s['episode']:3d}  style {s['style']}  seed {s['seed']}{metric}  "
            f"{'success' if s['success'] else 'FAILED '}  {s['length']} steps  "
            f"{s['wall_s']:.1f} s")


def describe_job(job: EpisodeJob) -> str:
    return f"episode {job.index} (seed {job.seed}, style {job.style})"


# The collection --------------------------------------------------------------------------------

def _check_existing(writer: DatasetWriter, task: str, base_seed: int) -> None:
    """A resumed file must hold episodes 0..m-1 of this collection (same seeds and styles)."""
    ids = writer.episode_ids
    if ids != list(range(len(ids))):
        raise DatasetError(writer.path, f"episodes are not 0..{len(ids) - 1} ({ids}); collect "
                                        f"resumes only files it wrote")
    if not ids:
        return
    with DatasetReader(writer.path) as reader:
        for k in ids:
            attrs = reader.episode_attrs(k)
            expected = job_for(task, k, base_seed, None, None, True)
            if (attrs.seed, attrs.style) != (expected.seed, expected.style):
                raise DatasetError(writer.path, f"episode {k} has seed {attrs.seed} and style "
                                                f"{attrs.style}, not seed {expected.seed} and "
                                                f"style {expected.style} of --seed {base_seed} "
                                                f"(resume with --seed {attrs.seed - k}?)")


def _check_train_seeds(seed: int, episodes: int, out: str) -> None:
    """Demonstrations use the train split's seeds only: an episode on a selection or test seed
    would put an evaluation scene into the training data (dipcom_drake.splits)."""
    from dipcom_drake.splits import SPLITS, split_of_seed

    for k in range(episodes):
        split = split_of_seed(seed + k)
        if split is not None and split.name != "train":
            raise DatasetError(out, f"--seed {seed} with {episodes} episodes reaches seed "
                                    f"{seed + k} of the {split.name} split "
                                    f"({split.first}-{split.last}); demonstrations take the "
                                    f"train split's seeds "
                                    f"{SPLITS['train'].first}-{SPLITS['train'].last}")


def collect(task: str, episodes: int, out: str, workers: int = 1, seed: int = 0,
            resume: bool = False, overwrite: bool = False, duration: float | None = None,
            image_size: tuple[int, int] | None = None, images: bool = True,
            progress: bool = True, engine: EngineOptions | None = None) -> list[dict]:
    """Collects episodes 0..episodes-1 into `out`; returns the summaries of those it ran.
    `engine` says where the episodes run (default: the local engine with `workers`
    processes); they are committed in index order whatever order they finish in."""
    engine = engine or EngineOptions(workers=workers)
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover
        tqdm = None
    # Everything that can be refused is refused before the first simulation.
    _check_train_seeds(seed, episodes, out)
    spec = dataset_spec(with_image_size(load_scenario(task), image_size), images)
    folder = os.path.dirname(os.path.abspath(out))
    if not os.path.exists(folder):
        try:
            os.makedirs(folder)
        except OSError as e:
            raise DatasetError(out, f"cannot create the output folder {folder} ({e})") from None
    if os.path.exists(out) and not (resume or overwrite):
        raise DatasetError(out, "exists; pass --resume to continue it or --overwrite to replace it")
    with engine_session(engine):  # connects to Ray (or fails) before the file is made
        return _collect(task, episodes, out, seed, resume, duration, image_size, images,
                        progress, engine, spec, tqdm)


def _collect(task, episodes, out, seed, resume, duration, image_size, images, progress, engine,
             spec, tqdm) -> list[dict]:
    writer = DatasetWriter(out, spec, mode="a" if resume else "w")
    summaries = []
    fresh = writer.n_episodes == 0  # a failure before the first episode is written removes it
    try:
        _check_existing(writer, task, seed)
        render = frame_render_mode_for(engine)
        todo = [dataclasses.replace(job_for(task, k, seed, duration, image_size, images),
                                    render=render)
                for k in range(writer.n_episodes, episodes)]
        bar = None
        if progress and tqdm is not None:
            bar = tqdm(total=episodes, initial=writer.n_episodes, unit="episode",
                       desc=f"collect {task}", file=sys.stderr, dynamic_ncols=True)
        def warn(line):  # failures go to stderr, above the bar
            (bar.write if bar is not None else print)(line, file=sys.stderr)

        say = (bar.write if bar is not None else print) if progress else (lambda line: None)
        if not todo:
            say(f"{out} already holds {writer.n_episodes} episodes (asked for {episodes})")

        def counted(results):  # the bar counts episodes as they finish, in any order
            for index, result in results:
                if bar is not None:
                    bar.update(1)
                yield index, result

        finished = run_jobs(run_job, todo, engine, describe=describe_job, say=warn)
        for _, result in in_job_order(counted(finished)):  # the file holds episodes 0..m-1
            index = writer.write_episode(result["episode"], result["attrs"])
            assert index == result["index"], (index, result["index"])
            summaries.append(result["summary"])
            say(format_summary(result["summary"]))
        if bar is not None:
            bar.close()
    except BaseException:
        failed_empty = fresh and writer.n_episodes == 0
        writer.close()
        if failed_empty:  # nothing collected: leave no file that blocks a rerun
            for leftover in (out, journal.lock_path(out)):
                if os.path.exists(leftover):
                    os.remove(leftover)
        raise
    writer.close()
    return summaries


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m dipcom_drake.collect", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", required=True, choices=TASK_NAMES, help="task to demonstrate")
    p.add_argument("--episodes", type=int, default=None,
                   help="episodes the file holds at the end (default: the paper's count for the "
                        "task, Task.demonstrations: grinding 40, the others 60)")
    p.add_argument("--out", required=True, help="dataset file to write (.h5)")
    p.add_argument("--workers", type=int, default=1,
                   help="local engine: episodes simulated in parallel, each in its own process "
                        "(default 1)")
    add_engine_arguments(p)
    p.add_argument("--seed", type=int, default=0,
                   help="base seed S: episode k uses seed S + k (default 0)")
    p.add_argument("--resume", action="store_true",
                   help="continue an existing file up to --episodes (same --seed, image size "
                        "and images as before)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing file")
    p.add_argument("--duration", type=float, default=None,
                   help="simulated seconds per episode (default: the scenario's duration)")
    p.add_argument("--image-size", type=int, nargs=2, metavar=("H", "W"), default=None,
                   help="render the cameras at H x W pixels (default: the scenario's size)")
    p.add_argument("--no-images", action="store_true",
                   help="leave the cameras out (faster; a dataset without images)")
    args = p.parse_args(argv)
    if args.episodes is None:
        args.episodes = registered_task(args.task).demonstrations
    if args.episodes < 0 or args.workers < 1:
        p.error("--episodes must be >= 0 and --workers >= 1")
    if args.resume and args.overwrite:
        p.error("--resume and --overwrite exclude each other")
    if args.ray_address is not None and args.engine != "ray":
        p.error(f"--ray-address {args.ray_address}: needs --engine ray")
    return args


def check_args(args: argparse.Namespace) -> None:
    """Refuses a bad --duration, --seed or --out before any work (cli_checks.UsageError)."""
    rate = load_scenario(args.task).controller.action_rate
    cli_checks.duration("--duration", args.duration, 2.0 / rate)
    cli_checks.seed("--seed", args.seed)
    cli_checks.output_file("--out", args.out)


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        check_args(args)
        collect(args.task, args.episodes, args.out, workers=args.workers, seed=args.seed,
                resume=args.resume, overwrite=args.overwrite, duration=args.duration,
                image_size=args.image_size, images=not args.no_images,
                engine=engine_options(args))
    except (DatasetError, ScenarioError, EngineError, cli_checks.UsageError) as e:
        print(f"error: {cli_checks.one_line(e)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted; the episodes written so far are kept (continue with --resume)",
              file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Simulate one task of the cell and print its metrics.

    python -m dipcom_drake.simulate --task peg
    python -m dipcom_drake.simulate --task grinding --policy scripted --style 1 --seed 3
    python -m dipcom_drake.simulate --task eraser --duration 5 --no-meshcat --json out.json
    python -m dipcom_drake.simulate --task peg --policy scripted --graphviz diagrams/peg.svg
    python -m dipcom_drake.simulate --task peg --policy dipcom --graphviz diagrams/peg_dipcom.svg

Policies: `scripted` (the task's scripted demonstrator), `hold` (arms hold their start pose), or
a checkpoint directory / registered policy name (see docs/policies.md).

The run is the scenario (diagrams/<task>.yaml, or a file) with the flags applied to it: --policy
and --style set its driver (without them: the file's driver, where it names the scripted
demonstrator or a checkpoint), --faults its faults, --no-safety its safety layer, --seed its
random_seed; the start is randomized from the seed (not for hold), as collect and evaluate do;
`dipcom_drake.cell.build_cell` builds exactly that. --json writes the resolved
scenario with the summary (key "scenario", YAML), so the record says what ran.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

from dipcom_drake import cli_checks
from dipcom_drake.media import aim_meshcat_at_task, save_recording, start_recording, write_video
from dipcom_drake.progress import real_time_factor, redraw_interval
from dipcom_drake.scenario import TASK_NAMES, ScenarioError
from dipcom_drake.scenario_load import load_scenario
from dipcom_drake.task_lookup import registered_task


def write_graphviz(diagram, path: Path) -> None:
    """Writes the diagram as Graphviz: .dot as text, .svg/.png through `dot` when available."""
    dot = diagram.GetGraphvizString(max_depth=1)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix == ".dot":
        path.write_text(dot)
        return
    fmt = path.suffix.lstrip(".") or "svg"
    try:
        subprocess.run(["dot", f"-T{fmt}", "-o", str(path)], input=dot.encode(), check=True)
    except FileNotFoundError:
        raise SystemExit(f"error: writing {path} needs Graphviz `dot` (apt-get install graphviz);"
                         f" or give a .dot path")


def parse_args(argv=None) -> argparse.Namespace:
    return build_parser().parse_args(argv)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m dipcom_drake.simulate", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="peg", help=f"task name ({', '.join(TASK_NAMES)}) or a "
                   "scenario YAML path (default: peg)")
    p.add_argument("--policy", default=None,
                   help="default | scripted | hold | dipcom | compact | a checkpoint directory. "
                        "dipcom/compact are the shipped checkpoints models/policies/<task>_<name>; "
                        "default is the shipped DIPCOM checkpoint of the task, or the scripted "
                        "demonstrator where none is shipped (default: the scenario's driver where "
                        "it is scripted or a checkpoint, else default)")
    p.add_argument("--style", type=int, default=None,
                   help="demonstrator style 0-2 for --policy scripted (default: the scenario "
                        "driver's, 0)")
    p.add_argument("--duration", type=float, default=None,
                   help="simulated seconds (default: the scenario's episode duration)")
    p.add_argument("--seed", type=int, default=None,
                   help="random seed: start pose, demonstrator, sensor noise (default: scenario's)")
    p.add_argument("--no-meshcat", action="store_true", help="do not start Meshcat")
    p.add_argument("--no-cameras", action="store_true",
                   help="leave the cameras out (faster; policies that need images refuse this)")
    p.add_argument("--json", type=Path, default=None,
                   help="write the full summary record as JSON here (stdout gets a short "
                        "human-readable summary)")
    p.add_argument("--log", type=Path, default=None,
                   help="write the time series (poses, wrenches, actions, task signals) as .npz")
    p.add_argument("--video", type=Path, default=None, help="write an MP4 of --video-camera")
    p.add_argument("--video-camera", default=None,
                   help="camera for --video (default: the scenario's first camera)")
    p.add_argument("--record-html", type=Path, default=None,
                   help="save a Meshcat recording of the run as a self-contained HTML file")
    p.add_argument("--graphviz", type=Path, default=None,
                   help="write the diagram picture (.svg, .png or .dot) and exit")
    p.add_argument("--faults", default=None,
                   help="inject faults, e.g. noise=2,bias=5,drop=0.1,delay=0.033 (replaces the "
                        "scenario's faults section; sensor faults act on every policy, the others "
                        "on learned ones): see dipcom_drake.faults")
    p.add_argument("--no-safety", action="store_true",
                   help="drive learned policies without the safety layer (not recommended)")
    p.add_argument("--override", default=None,
                   help="YAML merged over the scenario, e.g. 'controller: {period: 0.002}'")
    return p


def check_args(parser: argparse.ArgumentParser, args: argparse.Namespace, scenario):
    """Refuses a bad flag value before anything is built (parser.error or
    cli_checks.UsageError: one line naming the flag and its value, exit code 2). Returns the
    loaded learned policy and its checkpoint directory, or (None, None)."""
    cli_checks.duration("--duration", args.duration, 2.0 / scenario.controller.action_rate)
    cli_checks.seed("--seed", args.seed)
    for flag in ("json", "log", "video", "record_html", "graphviz"):
        cli_checks.output_file(f"--{flag.replace('_', '-')}", getattr(args, flag))
    if args.graphviz is not None and args.graphviz.suffix != ".dot" and not shutil.which("dot"):
        cli_checks.refuse("--graphviz", args.graphviz, "writing it needs Graphviz `dot` "
                                                       "(apt-get install graphviz); or give a "
                                                       ".dot path")
    cameras = scenario.camera_names
    if args.video_camera is not None and args.video_camera not in cameras:
        parser.error(f"--video-camera {args.video_camera}: task {scenario.task!r} has cameras "
                     f"{', '.join(cameras) or 'none'}")
    if args.video is not None and (args.no_cameras or not cameras):
        parser.error(f"--video {args.video}: needs a camera (--no-cameras was given or the "
                     f"scenario has none)")
    if args.policy in ("hold", "scripted"):
        return None, None
    cli_checks.fault_delay("--faults", args.faults,  # (the delay acts on learned policies)
                           args.duration or scenario.task_config.episode_duration)
    from dipcom_drake.policy_runner import load_policy_for

    try:
        policy, path = load_policy_for(scenario, args.policy)
    except FileNotFoundError:
        parser.error(f"--policy {args.policy}: not default, scripted, hold, dipcom, compact or a "
                     f"checkpoint directory (no shipped {scenario.task}_{args.policy} either)")
    except Exception as e:  # noqa: BLE001  (a mismatched or unreadable checkpoint)
        message = " ".join(str(e).split())
        parser.error(f"--policy {args.policy}: cannot run task {scenario.task!r}: {message}")
    return policy, path


def progress_with_rtf(bar, action_rate: float, every: int = 10):
    """A progress callback that advances `bar` one action step and shows the running
    real-time factor (simulated time over wall time since the first step)."""
    import time

    start = []

    def progress(k, n):
        now = time.perf_counter()
        if not start:
            start.append((now, k))
        bar.update(1)
        t0, k0 = start[0]
        if (k - k0) % every == 0 and now > t0:
            rtf = real_time_factor((k - k0) / action_rate, now - t0)
            bar.set_postfix_str(f"rtf {rtf:.2f}", refresh=False)

    return progress


def _number(x) -> str:
    if isinstance(x, float):
        return f"{x:.3g}" if x == x else "nan"
    return str(x)


def summary(log) -> dict:
    """The record simulate prints a few lines of and writes with --json (keys documented in
    docs/tasks.md): the episode's summary (``EpisodeLog.summary``) with the task, the
    real-time factor and the policy latency."""
    from dipcom_drake.episode_log import latency_summary

    return {"task": log.scenario.task, **log.summary(),
            "real_time_factor": real_time_factor(log.duration, log.wall_time),
            "policy_latency": latency_summary(log)}


def format_summary(result: dict) -> str:
    """A few lines for people: task, policy, the task's metrics, contact force, controller
    events, policy latency and the real-time factor (--json keeps the full record)."""
    lines = [f"task      {result['task']}   policy {result['policy']}   style {result['style']}"
             f"   seed {result['seed']}"]
    metrics = ", ".join(f"{k} {_number(v)}" for k, v in result["metrics"].items())
    lines.append(f"metrics   {metrics or '-'}")
    for key, f in (result.get("force") or {}).items():
        arm = key.split(".")[0]
        lines.append(f"force     {arm}: mean {f['mean_in_contact_N']:.1f} N in contact "
                     f"({100 * f['fraction_in_contact']:.0f} % of the time), max "
                     f"{f['max_N']:.1f} N")
    events = {k: v for k, v in (result.get("controller_events") or {}).items() if v}
    lines.append("events    " + (", ".join(f"{k} {v}" for k, v in events.items()) or "none"))
    if events.get("safety_layer_off"):  # episode_log.SAFETY_OFF_EVENT
        lines.append("WARNING   safety layer OFF: the policy drove the arms without it "
                     "(--no-safety or safety.enabled false)")
    latency = result.get("policy_latency")
    if latency:
        lines.append(f"policy    {latency['chunks']} chunks, median {latency['median_ms']:.0f} ms,"
                     f" p95 {latency['p95_ms']:.0f} ms")
    rtf = result.get("real_time_factor")
    lines.append(f"time      {result['sim_time_s']:.1f} s simulated in "
                 f"{result['wall_time_s']:.1f} s: real-time factor "
                 f"{rtf:.2f}" if rtf is not None else "time      -")
    return "\n".join(lines)


def resolve_default_policy(policy: str | None, task: str, driver=None) -> str:
    """The --policy value to run: None -> the scenario's `driver` where it is the scripted
    demonstrator or a checkpoint, else "default"; "default" -> "dipcom" when its checkpoint is
    shipped for the task, else "scripted"."""
    if policy is None and driver is not None and driver.kind in ("scripted", "policy"):
        return "scripted" if driver.kind == "scripted" else driver.checkpoint
    if policy not in (None, "default"):
        return policy
    from dipcom_drake.policy_runner import SHIPPED_POLICIES_DIR

    return "dipcom" if (SHIPPED_POLICIES_DIR / f"{task}_dipcom").is_dir() else "scripted"


def run_scenario(args: argparse.Namespace, scenario, checkpoint):
    """The scenario with the flags applied: the start randomized from the seed (not for hold),
    --seed, --policy and --style as its driver (`checkpoint`: the learned policy's directory),
    --faults as its faults, --no-safety. Raises ValueError for a bad --style or --faults."""
    from dipcom_drake.policy_runner import checkpoint_name

    task = registered_task(scenario.task)
    seed = scenario.random_seed if args.seed is None else args.seed
    style = scenario.driver.style if args.style is None else args.style
    if args.policy == "scripted" and not 0 <= style < task.num_styles:
        raise ValueError(f"--style {style} outside 0..{task.num_styles - 1}")
    faults = None
    if args.faults:
        from dipcom_drake.faults import parse_faults

        try:
            faults = parse_faults(args.faults)
        except ValueError as e:
            raise ValueError(f"--faults: {e}") from None
    if args.policy != "hold":
        scenario = task.randomize(scenario, seed)
    scenario.random_seed = seed
    driver = scenario.driver
    driver.kind = args.policy if args.policy in ("hold", "scripted") else "policy"
    driver.style = style
    if checkpoint is not None:
        driver.checkpoint = checkpoint_name(checkpoint)
    if faults is not None:
        scenario.faults = faults
    if args.no_safety:
        scenario.safety.enabled = False
    return scenario


@cli_checks.refusals(ScenarioError)
def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        scenario = load_scenario(args.task, overrides=args.override)
    except ScenarioError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    args.policy = resolve_default_policy(args.policy, scenario.task, scenario.driver)
    try:
        loaded, checkpoint = check_args(parser, args, scenario)
    except cli_checks.UsageError as e:  # in argparse's form, as simulate's other flag errors
        parser.error(cli_checks.one_line(e))
    print(f"policy: {args.policy}", file=sys.stderr)
    try:
        scenario = run_scenario(args, scenario, checkpoint)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    from dipcom_drake.rollout import needs_frame_hold

    frame_hold = needs_frame_hold(loaded is not None, args.video is not None)
    if args.graphviz is not None:  # the cell that the run would simulate (run_episode's build)
        from dipcom_drake.cell import build_cell

        cell = build_cell(scenario, cameras=not args.no_cameras, frame_hold=frame_hold,
                          policy=loaded)
        write_graphviz(cell.diagram, args.graphviz)
        print(f"wrote {args.graphviz}")
        return 0
    log = simulate_run(args, scenario, loaded, frame_hold)
    return write_outputs(args, log)


def simulate_run(args: argparse.Namespace, scenario, policy, frame_hold: bool):
    """Runs the episode (Meshcat and its recording, a progress bar); returns its log."""
    from dipcom_drake.rollout import run_episode

    meshcat = None
    if not args.no_meshcat or args.record_html is not None:
        from pydrake.geometry import StartMeshcat

        meshcat = StartMeshcat()
        aim_meshcat_at_task(meshcat, scenario)
        print(f"Meshcat: {meshcat.web_url()}", flush=True)
    if meshcat is not None and args.record_html is not None:
        start_recording(meshcat)
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover
        tqdm = None
    duration = args.duration if args.duration is not None else scenario.task_config.episode_duration
    # (In a log file at most every LOG_REDRAW_S: see dipcom_drake.progress.)
    bar = tqdm(total=int(round(duration * scenario.controller.action_rate)), unit="step",
               desc=f"{scenario.task} {args.policy}", file=sys.stderr, leave=False,
               mininterval=redraw_interval(sys.stderr)) if tqdm else None
    log = run_episode(scenario, duration=duration, cameras=not args.no_cameras,
                      record_images=args.video is not None, meshcat=meshcat,
                      progress=progress_with_rtf(bar, scenario.controller.action_rate)
                      if bar else None,
                      policy_name=args.policy, frame_hold=frame_hold, policy=policy)
    if bar:
        bar.close()
    if meshcat is not None and args.record_html is not None:
        save_recording(meshcat, args.record_html)
        print(f"wrote {args.record_html}")
    return log


def write_outputs(args: argparse.Namespace, log) -> int:
    """Prints the summary and writes --json (with the resolved scenario), --log and --video."""
    from dipcom_drake.recording import plain_scenario
    from dipcom_drake.scenario import scenario_to_yaml

    scenario = log.scenario
    result = summary(log)
    print(format_summary(result))
    if args.json is not None:
        result["scenario"] = scenario_to_yaml(plain_scenario(scenario))
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2, default=float))
    if args.log is not None:
        args.log.parent.mkdir(parents=True, exist_ok=True)
        arrays = {f"obs/{k}": v for k, v in log.obs.items() if not k.endswith(".rgb")}
        arrays.update({f"signal/{k}": v for k, v in log.signals.items()})
        np.savez_compressed(args.log, times=log.times, actions=log.actions, **arrays)
    if args.video is not None:
        camera = args.video_camera or scenario.camera_names[0]
        key = f"{camera}.rgb"
        if key not in log.obs:
            print(f"error: no camera {camera!r} (cameras: {scenario.camera_names})",
                  file=sys.stderr)
            return 2
        write_video(log.obs[key], args.video, scenario.controller.action_rate)
        print(f"wrote {args.video}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

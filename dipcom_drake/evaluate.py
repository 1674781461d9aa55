"""Evaluate policies on a task with seeded rollouts and write the paper's result tables.

    python -m dipcom_drake.evaluate --task grinding --policies dipcom,compact --demos \\
        --rollouts 30 --split test --out outputs/eval/grinding
    python -m dipcom_drake.evaluate --all-tasks --demos --rollouts 20 --workers 2 --out outputs/eval
    python -m dipcom_drake.evaluate --task peg --policies outputs/train/peg_dipcom/last \\
        --rollouts 2 --duration 5 --no-video --no-html --out /tmp/eval_peg
    python -m dipcom_drake.evaluate --task peg --policies dipcom --rollouts 20 --engine ray \\
        --ray-address HEAD:6379 --out outputs/eval/peg

Policies (comma separated): ``dipcom`` / ``compact`` (the shipped checkpoints
models/policies/<task>_<name>/), a checkpoint directory, ``scripted`` (the task's scripted
demonstrator: the "demonstrations" row of the paper's tables; ``--demos`` adds it) or ``hold``
(the arms hold their start pose, a floor). Every policy, checkpoint and task is checked before
any simulation starts.

Seeds (dipcom_drake.splits): ``--split selection`` (the default, seeds 2000+) is where every
setting is chosen, ``--split test`` (5000+) the report, run once per checkpoint, and
``--split test_wide`` (7000+) the report with every scene-variation range 1.5x wider;
``--seed S`` gives the first seed instead. Rollout i of every policy runs with seed S + i from
the start and scene ``TASKS[task].randomize(scenario, S + i)`` draws, as the demonstrations
were collected (the scripted demonstrator runs style i % 3), so policies are compared on the
same scenes; a learned policy's sampling noise is seeded with S + i too. Learned policies run
as trained (DIPCOM sampled from noise); ``NAME:init_noise_scale=0`` (or ``replan_steps``,
``ensemble``, ``ensemble_k``, ``warm_start``, ``best_of``; Comp-ACT's ``latent_scale``; the
safety layer's ``max_approach_speed``) adds a named deployment mode as its own row. results.md gives
Wilson 95 % intervals of success rates, bootstrap intervals of means, DIPCOM - Comp-ACT paired
differences on the same seeds with a sign test, and path spreads against the demonstrators'. Rollouts run on the local engine (``--workers`` spawned processes) or
as Ray tasks (``--engine ray [--ray-address HOST:PORT]``, see dipcom_drake.engine), each
building its own diagram and loading its own policy; the results do not depend on the engine
or on the order rollouts finish in, and a failed rollout is reported with its seed and run
once more. Cameras that the policy does not read are left out of the
diagram (they do not affect the physics) except the video camera of the recorded rollout.

What it writes under --out DIR (with --all-tasks: DIR/<task>/ per task, plus DIR/results.md
and DIR/results.json over all tasks):

    results.json        per policy: metrics (mean, SD, min, max), success rate, normal contact
                        force, controller events, policy latency, real-time factor, every
                        rollout; the paper's numbers; the machine; the exact command
    results.csv         one row per rollout
    results.md          the paper's table of the task with the paper's numbers beside ours,
                        per-policy details, the machine and the command
    force_profile.png   normal contact force mean and SD over time, one curve per policy
    forces.npz          the force series behind it ("<policy>/<rollout>", N at the action rate)
    paths.png           every rollout's r1 tcp path (x-y, x-z) per policy, with the path spread
    paths.npz           the tcp paths behind it ("<policy>/<rollout>/<arm>", m at the action rate)
    videos/<policy>.mp4 rollout 0 of each policy seen by --video-camera (--no-video: none)
    rollout.html        a Meshcat recording of rollout 0 of the first learned policy
                        (--no-html: none); open it in a browser, no server needed
    scenario.yaml       the task's scenario before randomization
    scenarios/<policy>.yaml  the resolved scenario of rollout 0 of each policy (and fault
                        condition): its driver, safety layer and faults, what ran
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import shlex
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dipcom_drake import cli_checks
from dipcom_drake.engine import (
    EngineError, EngineOptions, add_engine_arguments, engine_session, frame_render_mode_for,
    run_jobs,
)
from dipcom_drake.media import save_recording, start_recording, write_video
from dipcom_drake.progress import real_time_factor
from dipcom_drake.recording import episode_scenario
from dipcom_drake.results import (
    aggregate, combined_markdown, diversity, paired_comparisons, path_stats, path_summary,
    paper_table, task_markdown, write_csv, write_force_profiles, write_paths,
)
from dipcom_drake.splits import SPLITS, describe_seeds, split_seeds
from dipcom_drake.scenario import (
    TASK_NAMES, Scenario, ScenarioError, scenario_to_yaml, validate_values,
)
from dipcom_drake.scenario_load import load_scenario
from dipcom_drake.task_lookup import registered_task

SPECIAL_POLICIES = ("scripted", "hold")
LEARNED_FAMILIES = ("dipcom", "compact")
DISPLAY_NAMES = {"scripted": "Demonstrations (scripted)", "hold": "Hold (no motion)",
                 "dipcom": "DIPCOM", "compact": "Comp-ACT"}

# The paper's results, its notes and each task's title are facts of the task (Task.paper_results,
# Task.paper_note, Task.title in dipcom_drake.tasks).


class EvaluationError(ValueError):
    """A task, policy or checkpoint that cannot be evaluated (raised before any simulation)."""


# Policies ---------------------------------------------------------------------------------------

@dataclass(frozen=True)
class PolicyRef:
    """A policy to evaluate, resolved and checked against its task."""

    name: str  # as given on the command line
    label: str  # key in the results: the name, or a checkpoint directory's name
    kind: str  # "scripted", "hold" or "learned"
    family: str  # "scripted", "hold", "dipcom" or "compact": its row in the paper's tables
    path: str | None = None  # checkpoint directory of a learned policy
    cameras: tuple[str, ...] = ()  # cameras the policy reads
    image_shape: tuple[int, int] | None = None  # (H, W) the policy's cameras render at
    faults: str | None = None  # fault spec of this row (dipcom_drake.faults), None: clean
    # Deployment settings other than the checkpoint's, ((driver field, value), ...): a named
    # mode reported beside the policy as trained (NAME:init_noise_scale=0 on the command line).
    deployment: tuple = ()

    @property
    def base_label(self) -> str:
        """The policy's label without its fault condition."""
        return self.label.split("@", 1)[0]

    @property
    def display(self) -> str:
        name = DISPLAY_NAMES.get(self.family, self.family)
        label = self.base_label.split(":", 1)[0]
        base = name if label == self.family else f"{label} ({name})"
        if self.deployment:
            base += " deployed with " + ", ".join(f"{k}={v}" for k, v in self.deployment)
        return base if not self.faults else f"{base} under faults {self.faults}"

    def under_faults(self, spec: str, index: int) -> "PolicyRef":
        """The same policy evaluated under fault condition `index` (1, 2, ...)."""
        return dataclasses.replace(self, label=f"{self.label}@faults{index}", faults=spec)


# Deployment settings a policy name may carry after a colon (NAME:KEY=VALUE[:KEY=VALUE]): the
# fields of dipcom_drake.scenario.DriverConfig (or, SAFETY_DEPLOYMENT_KEYS, SafetySettings)
# they set, and their types.
DEPLOYMENT_KEYS = {"init_noise_scale": float, "replan_steps": int, "ensemble": str,
                   "ensemble_k": float, "warm_start": float, "best_of": int,
                   "latent_scale": float, "max_approach_speed": float}
# The deployment keys that set the scenario's safety section instead of its driver.
SAFETY_DEPLOYMENT_KEYS = ("max_approach_speed",)


def apply_deployment(scenario: Scenario, deployment) -> None:
    """Sets a named deployment mode's settings on `scenario` (driver or safety fields)."""
    for key, value in deployment:
        setattr(scenario.safety if key in SAFETY_DEPLOYMENT_KEYS else scenario.driver, key, value)


def split_deployment(name: str) -> tuple[str, tuple]:
    """'dipcom:init_noise_scale=0' -> ('dipcom', (('init_noise_scale', 0.0),))."""
    base, *items = name.split(":")
    settings = []
    for item in items:
        key, eq, raw = item.partition("=")
        if not eq or key not in DEPLOYMENT_KEYS:
            raise EvaluationError(f"policy {name!r}: {item!r} is not KEY=VALUE with KEY one of "
                                  f"{', '.join(DEPLOYMENT_KEYS)}")
        try:
            settings.append((key, DEPLOYMENT_KEYS[key](raw)))
        except ValueError:
            raise EvaluationError(f"policy {name!r}: {key}={raw!r} is not a "
                                  f"{DEPLOYMENT_KEYS[key].__name__}") from None
    return base, tuple(settings)


def resolve_policy(name: str, task: str, device: str | None = None) -> PolicyRef:
    """The PolicyRef of `name` for `task`; a learned policy is loaded once and checked against
    the task's scenario (arms, cameras), so a bad checkpoint fails here."""
    full_name, (name, deployment) = name, split_deployment(name)
    ref = _resolve_policy(name, task, device, deployment)
    if not deployment:
        return ref
    if ref.kind != "learned":
        raise EvaluationError(f"policy {full_name!r}: deployment settings apply to learned "
                              f"policies only")
    return dataclasses.replace(ref, name=full_name, label=f"{ref.label}:" + ":".join(
        f"{k}={v}" for k, v in deployment), deployment=deployment)


def _resolve_policy(name: str, task: str, device, deployment) -> PolicyRef:
    if name in SPECIAL_POLICIES:
        if name == "scripted" and registered_task(task).make_expert is None:
            raise EvaluationError(f"task {task!r} has no scripted demonstrator")
        return PolicyRef(name=name, label=name, kind=name, family=name)

    from dipcom_drake.policy_runner import SHIPPED_POLICIES_DIR, resolve_policy_path

    try:
        path = resolve_policy_path(name, task)
    except FileNotFoundError:
        if name in LEARNED_FAMILIES:
            raise EvaluationError(
                f"policy {name!r}: no shipped checkpoint {SHIPPED_POLICIES_DIR / f'{task}_{name}'}"
                f" for task {task!r} (train one with python -m dipcom_drake.train, or pass a "
                f"checkpoint directory)") from None
        if os.sep in name or Path(name).exists():
            raise EvaluationError(f"policy {name!r}: no such checkpoint directory") from None
        raise EvaluationError(
            f"unknown policy {name!r}: use {', '.join(LEARNED_FAMILIES + SPECIAL_POLICIES)} or a "
            f"checkpoint directory") from None

    from dipcom_drake.policies.checkpoint import CONFIG_FILE, read_json

    config_path = path / CONFIG_FILE
    try:
        meta = read_json(config_path)
        family = str(meta["policy"])
        spec = meta["spec"]
        cameras = tuple(spec["cameras"])
        image_shape = (int(spec["image_shape"][1]), int(spec["image_shape"][2]))
    except Exception as e:  # noqa: BLE001  (any unreadable checkpoint is the same error here)
        raise EvaluationError(f"policy {name!r}: {config_path}: not a policy checkpoint ({e})") \
            from None
    ref = PolicyRef(name=name, label=name if name in LEARNED_FAMILIES else path.name,
                    kind="learned", family=family, path=str(path), cameras=cameras,
                    image_shape=image_shape)
    from dipcom_drake.policy_runner import load_policy_for

    try:
        scenario = rollout_scenario(task, ref, seed=0)
        apply_deployment(scenario, deployment)
        validate_values(scenario, where="its deployment settings")
        load_policy_for(scenario, str(path), device=device)
    except Exception as e:  # noqa: BLE001
        raise EvaluationError(f"policy {name!r} ({path}) cannot run task {task!r}: {e}") from None
    return ref


def resolve_policies(names: list[str], task: str, device: str | None = None) -> list[PolicyRef]:
    refs = [resolve_policy(n, task, device) for n in names]
    labels = [r.label for r in refs]
    for i, ref in enumerate(refs):  # two checkpoint directories with the same name
        if labels.count(ref.label) > 1:
            refs[i] = dataclasses.replace(ref, label=f"{ref.label}_{i}")
    return refs


def rollout_scenario(task: str, ref: PolicyRef, seed: int,
                     video_camera: str | None = None) -> Scenario:
    """The scenario of rollout `seed` of `ref`: the randomized start, the policy's cameras at
    its image size, plus `video_camera`; no other cameras."""
    scenario = episode_scenario(task, seed)
    keep = set(ref.cameras) | ({video_camera} if video_camera else set())
    scenario.cameras = [c for c in scenario.cameras if c.name in keep]
    for camera in scenario.cameras:
        if camera.name in ref.cameras and ref.image_shape is not None:
            camera.height, camera.width = ref.image_shape
    return scenario


# One rollout (runs in the parent or in a worker process) ----------------------------------------

@dataclass(frozen=True)
class RolloutJob:
    task: str
    policy: PolicyRef
    index: int  # rollout i
    seed: int  # S + i
    style: int  # demonstrator style for the scripted policy, i % num_styles
    duration: float  # simulated seconds
    video_camera: str | None = None  # record this camera's frames into video_path
    video_path: str | None = None
    html_path: str | None = None  # save a Meshcat recording here
    device: str | None = None
    faults: str | None = None  # fault spec (dipcom_drake.faults.parse_faults), None: clean
    scenario_path: str | None = None  # save the resolved scenario of the rollout here
    # Where recorded frames render (rollout.frame_render_mode; engine.frame_render_mode_for).
    render: str = "auto"


def job_scenario(job: RolloutJob) -> Scenario:
    """The scenario of a rollout: its start and seed (rollout_scenario), the policy as its
    driver (a learned one's sampling noise seeded with the rollout's seed; learned policies
    drive the arms through the safety layer, the scenario's default), the job's faults."""
    scenario = rollout_scenario(job.task, job.policy, job.seed, job.video_camera)
    driver = scenario.driver
    driver.kind = {"learned": "policy"}.get(job.policy.kind, job.policy.kind)
    driver.style = job.style
    if job.policy.kind == "learned":
        from dipcom_drake.policy_runner import checkpoint_name

        driver.checkpoint = checkpoint_name(job.policy.path)
        driver.noise_seed = job.seed
        driver.device = job.device
        apply_deployment(scenario, job.policy.deployment)
    if job.faults:
        from dipcom_drake.faults import parse_faults

        scenario.faults = parse_faults(job.faults)
    return scenario


def run_rollout(job: RolloutJob) -> dict:
    """Simulates one rollout; returns a picklable record (metrics, forces, events, timing).
    The video and the Meshcat recording come back in the record ("files": {path: bytes}) for
    the caller to write, so a rollout on another machine writes nothing there."""
    from dipcom_drake.episode_log import chunk_latencies
    from dipcom_drake.recording import plain_scenario
    from dipcom_drake.rollout import needs_frame_hold, run_episode

    scenario = job_scenario(job)
    meshcat = None
    if job.html_path is not None:
        from pydrake.geometry import StartMeshcat

        meshcat = StartMeshcat()
        start_recording(meshcat)
    log = run_episode(scenario, duration=job.duration, cameras=bool(scenario.cameras),
                      record_images=job.video_path is not None, meshcat=meshcat,
                      style=job.style, policy_name=job.policy.label,
                      frame_hold=needs_frame_hold(job.policy.kind == "learned",
                                                  job.video_path is not None),
                      render=job.render)
    files = {}
    with tempfile.TemporaryDirectory(prefix="dipcom_rollout_") as tmp:
        if job.video_path is not None:
            write_video(log.obs[f"{job.video_camera}.rgb"], Path(tmp) / "video.mp4",
                        scenario.controller.action_rate)
            files[job.video_path] = (Path(tmp) / "video.mp4").read_bytes()
        if meshcat is not None:
            save_recording(meshcat, Path(tmp) / "rollout.html")
            files[job.html_path] = (Path(tmp) / "rollout.html").read_bytes()
    if job.scenario_path is not None:
        files[job.scenario_path] = scenario_to_yaml(plain_scenario(log.scenario)).encode()
    forces = {k: np.asarray(v[:, 0], np.float32) for k, v in log.signals.items()
              if k.endswith("contact_normal_force")}
    # The tcp path of every active arm (m, at the action rate): path spread, circles, lifts.
    paths = {arm: np.asarray(log.obs[f"{arm}.pose"][:, :3], np.float32)
             for arm in scenario.active_arms if f"{arm}.pose" in log.obs}
    latency = chunk_latencies(log.signals["policy_latency"]) if "policy_latency" in log.signals \
        else np.zeros(0)
    summary = log.summary()
    return {
        **summary, "rollout": job.index,
        "style": summary["style"] if job.policy.kind == "scripted" else None,
        "metrics": {k: float(v) if np.isfinite(v) else None for k, v in log.metrics.items()},
        "forces": forces, "paths": paths,
        "path_stats": path_stats(registered_task(job.task).path_stats, paths, forces,
                                 scenario.controller.action_rate),
        "policy_latency_s": latency.tolist(),
        "real_time_factor": real_time_factor(log.sim_time, log.wall_time),
        "video": job.video_path, "html": job.html_path, "files": files,
    }


def describe_job(job: RolloutJob) -> str:
    return f"rollout {job.index} of {job.policy.label} (seed {job.seed})"


# The machine ------------------------------------------------------------------------------------

def machine_info() -> dict:
    from importlib import metadata

    cpu = platform.processor()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next((line.split(":", 1)[1].strip() for line in f
                        if line.startswith("model name")), cpu)
    except OSError:
        pass
    try:
        memory_gib = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2 ** 30
    except (ValueError, OSError, AttributeError):
        memory_gib = None
    versions = {"python": platform.python_version()}
    for package in ("drake", "torch", "numpy"):
        try:
            versions[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            versions[package] = None
    gpu = None
    torch = sys.modules.get("torch")  # only if already loaded (a learned policy was checked)
    if torch is not None and torch.cuda.is_available():
        gpu = torch.cuda.get_device_name(0)
    return {"host": platform.node(), "platform": platform.platform(), "cpu": cpu,
            "cpu_count": os.cpu_count(), "memory_gib": memory_gib, "gpu": gpu,
            "load_average_at_start": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
            "versions": versions}


# One task ---------------------------------------------------------------------------------------

@dataclass(frozen=True)
class EvalOptions:
    rollouts: int  # rollouts per policy
    seed: int  # rollout i uses seed + i
    duration: float | None  # simulated seconds (None: the scenario's episode duration)
    workers: int  # worker processes
    video: bool  # an MP4 of rollout 0 of each policy
    html: bool  # a Meshcat recording of one rollout
    video_camera: str | None  # camera of the videos (None: the scenario's first camera)
    device: str | None  # torch device of learned policies
    progress: bool = True  # tqdm bar
    # Fault conditions (dipcom_drake.faults specs): every policy also runs under each.
    faults: tuple[str, ...] = ()
    clean: bool = True  # with faults: run the clean condition too (the baseline)
    engine: str = "local"  # where rollouts run: "local" (workers processes) or "ray"
    ray_address: str | None = None  # ray: HOST:PORT of a running cluster (None: ray.init())

    @property
    def engine_options(self) -> EngineOptions:
        return EngineOptions(engine=self.engine, workers=self.workers,
                             ray_address=self.ray_address)


def make_jobs(task: str, refs: list[PolicyRef], options: EvalOptions, out: Path,
              duration: float, video_camera: str | None) -> list[RolloutJob]:
    html_owner = next((r for r in refs if r.kind == "learned"), refs[0]) if options.html else None
    render = frame_render_mode_for(options.engine_options)
    jobs = []
    for i in range(options.rollouts):  # interleaved, so partial progress covers every policy
        for ref in refs:
            record_video = options.video and i == 0 and video_camera is not None
            jobs.append(RolloutJob(
                task=task, policy=ref, index=i, seed=options.seed + i,
                style=i % registered_task(task).num_styles, duration=duration,
                video_camera=video_camera if record_video else None,
                video_path=str(out / "videos" / f"{ref.label}.mp4") if record_video else None,
                html_path=str(out / "rollout.html") if ref is html_owner and i == 0 else None,
                device=options.device, faults=ref.faults,
                scenario_path=str(out / "scenarios" / f"{ref.label}.yaml") if i == 0 else None,
                render=render))
    return jobs


def with_fault_conditions(refs: list[PolicyRef], options: EvalOptions) -> list[PolicyRef]:
    """Every policy clean (unless options.clean is off) and under each fault condition; the
    video and HTML go to the clean rows (or the first condition without them)."""
    rows = list(refs) if options.clean or not options.faults else []
    for k, spec in enumerate(options.faults, start=1):
        rows += [ref.under_faults(spec, k) for ref in refs]
    return rows


def run_rollouts(task: str, jobs: list[RolloutJob], options: EvalOptions) -> list[dict]:
    """Runs the jobs on options' engine with a progress bar (without one, a line per finished
    rollout on stderr, so a background run's log says where it stands); writes each record's
    files (videos, recordings, scenarios) here as it arrives; returns the records in arrival
    order."""
    bar = None
    if options.progress:
        from tqdm import tqdm

        bar = tqdm(total=len(jobs), unit="rollout", desc=f"evaluate {task}", file=sys.stderr)
    primary = _primary_metric(task)

    def progress(record):
        for path, data in record.pop("files").items():  # written here, whoever ran it
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            Path(path).write_bytes(data)
        value = record["metrics"].get(primary)
        where = (f"{record['policy']} #{record['rollout']} {primary}={value:.3g}"
                 if value is not None else record["policy"])
        if bar is not None:
            bar.set_postfix_str(where)
            bar.update(1)
        else:
            print(f"rollout {len(records) + 1}/{len(jobs)}: {where}", file=sys.stderr, flush=True)

    def say(line):  # failures go to stderr, above the bar
        (bar.write if bar is not None else print)(line, file=sys.stderr)

    records = []
    try:
        for _, record in run_jobs(run_rollout, jobs, options.engine_options,
                                  describe=describe_job, say=say):
            progress(record)
            records.append(record)
    finally:
        if bar is not None:
            bar.close()
    return records


def policy_entries(task: str, refs: list[PolicyRef], records: list[dict]) -> dict:
    """results.json's "policies": per policy its identity, the paper's numbers, the summary of
    its rollouts and the rollouts themselves (without their series)."""
    from dipcom_drake.policy_runner import checkpoint_hash, checkpoint_name

    policies = {}
    for ref in refs:
        own = [r for r in records if r["policy"] == ref.label]
        policies[ref.label] = {
            "label": ref.label, "display": ref.display, "family": ref.family, "kind": ref.kind,
            "faults": ref.faults,
            "source": checkpoint_name(ref.path) if ref.path else ref.name,
            "paper": registered_task(task).paper_results.get(ref.family),
            "checkpoint_sha256": checkpoint_hash(ref.path) if ref.path else None,
            "summary": {**aggregate(own), "paths": path_summary(own)},
            "rollouts": [{k: v for k, v in r.items() if k not in ("forces", "paths")} for r in own],
        }
    return policies


def evaluate_task(task: str, refs: list[PolicyRef], options: EvalOptions, out: Path,
                  command: str, machine: dict) -> dict:
    """Runs every rollout of `refs` on `task`, writes the files under `out`, returns
    results.json's content."""
    scenario = load_scenario(task)
    duration = options.duration or scenario.task_config.episode_duration
    video_camera = options.video_camera or (scenario.camera_names[0] if scenario.cameras else None)
    out.mkdir(parents=True, exist_ok=True)
    (out / "scenario.yaml").write_text(scenario_to_yaml(scenario))
    refs = with_fault_conditions(refs, options)
    jobs = make_jobs(task, refs, options, out, duration, video_camera)

    started = time.perf_counter()
    records = run_rollouts(task, jobs, options)
    records.sort(key=lambda r: ([ref.label for ref in refs].index(r["policy"]), r["rollout"]))
    figures = write_force_profiles(out, task, refs, records, scenario.controller.action_rate)
    write_paths(out, task, refs, records)

    videos = {ref.display: os.path.relpath(j.video_path, out) for ref in refs for j in jobs
              if j.policy is ref and j.video_path}
    html = next((os.path.relpath(j.html_path, out) for j in jobs if j.html_path), None)
    scenarios = {j.policy.label: os.path.relpath(j.scenario_path, out) for j in jobs
                 if j.scenario_path}
    results = {
        "task": task, "primary_metric": _primary_metric(task), "rollouts": options.rollouts,
        "seed": options.seed, "duration_s": duration, "workers": options.workers,
        "engine": options.engine, "ray_address": options.ray_address,
        "created": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
        "wall_time_s": time.perf_counter() - started,
        "command": command, "machine": machine,
        "split": describe_seeds(range(options.seed, options.seed + options.rollouts)),
        "policies": policy_entries(task, refs, records), "paper": registered_task(task).paper_results,
        "files": {"force_profile": figures, "videos": videos, "html": html,
                  "csv": "results.csv", "markdown": "results.md", "forces": "forces.npz",
                  "paths": "paths.png", "path_series": "paths.npz",
                  "scenario": "scenario.yaml", "scenarios": scenarios},
    }
    policies = list(results["policies"].values())
    results["comparisons"] = paired_comparisons(policies, results["primary_metric"])
    results["diversity"] = diversity(policies)
    (out / "results.json").write_text(json.dumps(results, indent=2, default=_json_default))
    write_csv(out / "results.csv", task, records)
    (out / "results.md").write_text(task_markdown(results))
    return results


def _primary_metric(task: str) -> str:
    return registered_task(task).primary_metric


def _json_default(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON serializable: {type(value)}")


# Command line -----------------------------------------------------------------------------------

def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m dipcom_drake.evaluate", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default=None, help=f"task to evaluate: {', '.join(TASK_NAMES)}")
    p.add_argument("--all-tasks", action="store_true",
                   help="evaluate every task into OUT/<task>/ and write OUT/results.md")
    p.add_argument("--policies", default="dipcom,compact",
                   help="comma-separated: dipcom, compact (shipped checkpoints), checkpoint "
                        "directories, scripted, hold (default: dipcom,compact)")
    p.add_argument("--demos", action="store_true",
                   help="also evaluate the scripted demonstrator (the demonstrations row)")
    p.add_argument("--rollouts", type=int, default=20, help="rollouts per policy (default: 20)")
    p.add_argument("--workers", type=int, default=1,
                   help="local engine: worker processes running rollouts in parallel "
                        "(default: 1)")
    add_engine_arguments(p)
    p.add_argument("--split", default=None, choices=sorted(SPLITS),
                   help="seed range of the rollouts (dipcom_drake.splits): selection (2000+, "
                        "for choosing settings; the default), test (5000+, the report, once "
                        "per checkpoint), test_wide (7000+, every scene-variation range 1.5x)")
    p.add_argument("--seed", type=int, default=None,
                   help="instead of --split: rollout i uses seed SEED + i")
    p.add_argument("--duration", type=float, default=None,
                   help="simulated seconds per rollout (default: the task's episode duration)")
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--video", action=argparse.BooleanOptionalAction, default=True,
                   help="write an MP4 of rollout 0 of each policy (default: yes)")
    p.add_argument("--video-camera", default=None,
                   help="camera of the videos (default: the scenario's first camera)")
    p.add_argument("--html", action=argparse.BooleanOptionalAction, default=True,
                   help="write a Meshcat recording (HTML) of one rollout (default: yes)")
    p.add_argument("--faults", action="append", default=[],
                   help="also run every policy under these faults (repeat for more "
                        "conditions), e.g. noise=2,bias=5,drop=0.1,delay=0.267 (see "
                        "dipcom_drake.faults); results.md puts each next to the clean run of "
                        "the same seeds. Sensor faults apply to every policy, policy faults "
                        "(delay, jitter, drop, nan, garbage) to learned ones")
    p.add_argument("--no-clean", action="store_true",
                   help="with --faults: skip the clean condition")
    p.add_argument("--device", default=None,
                   help="torch device for learned policies, e.g. cuda (default: cpu)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p.parse_args(argv)


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parse_args(argv)
    command = "python -m dipcom_drake.evaluate " + shlex.join(argv)
    try:
        if args.all_tasks == (args.task is not None):
            raise EvaluationError("give exactly one of --task TASK and --all-tasks")
        tasks = list(TASK_NAMES) if args.all_tasks else [args.task]
        if tasks[0] not in TASK_NAMES:
            raise EvaluationError(f"unknown task {tasks[0]!r}; tasks: {', '.join(TASK_NAMES)}")
        if args.rollouts < 1 or args.workers < 1:
            raise EvaluationError("--rollouts and --workers must be >= 1")
        if args.seed is not None and args.split is not None:
            raise EvaluationError(f"--seed {args.seed} and --split {args.split}: give one")
        if args.seed is None:
            try:
                args.seed = split_seeds(args.split or "selection", args.rollouts)[0]
            except ValueError as e:
                raise EvaluationError(f"--split {args.split or 'selection'}: {e}") from e
        cli_checks.integer("--seed", args.seed, 0, cli_checks.MAX_SEED - args.rollouts + 1)
        rate = load_scenario(tasks[0]).controller.action_rate
        cli_checks.duration("--duration", args.duration, 2.0 / rate)
        cli_checks.torch_device("--device", args.device)
        cli_checks.output_dir("--out", args.out)
        names = [n.strip() for n in args.policies.split(",") if n.strip()]
        if args.demos and "scripted" not in names:
            names.insert(0, "scripted")
        if not names:
            raise EvaluationError("no policies given")
        if len(set(names)) != len(names):
            raise EvaluationError(f"a policy is listed twice: {names}")
        if args.ray_address is not None and args.engine != "ray":
            raise EvaluationError(f"--ray-address {args.ray_address}: needs --engine ray")
        if args.no_clean and not args.faults:
            raise EvaluationError("--no-clean needs at least one --faults condition")
        if args.faults:
            from dipcom_drake.faults import parse_faults

            for spec in args.faults:
                try:
                    parse_faults(spec)
                except ValueError as e:
                    raise EvaluationError(f"--faults {spec!r}: {e}") from e
                for task in tasks:
                    cli_checks.fault_delay("--faults", spec, args.duration or load_scenario(
                        task).task_config.episode_duration, where=f" of {task}")
        # Everything is resolved and checked before the first simulation.
        refs = {task: resolve_policies(names, task, args.device) for task in tasks}
        for task in tasks:
            cams = load_scenario(task).camera_names
            if args.video_camera is not None and args.video_camera not in cams:
                raise EvaluationError(f"--video-camera {args.video_camera!r}: task {task!r} has "
                                      f"cameras {cams}")
    except (EvaluationError, ScenarioError, cli_checks.UsageError) as e:
        print(f"error: {cli_checks.one_line(e)}", file=sys.stderr)
        return 2

    options = EvalOptions(rollouts=args.rollouts, seed=args.seed, duration=args.duration,
                          workers=args.workers, video=args.video, html=args.html,
                          video_camera=args.video_camera, device=args.device,
                          progress=not args.no_progress, faults=tuple(args.faults),
                          clean=not args.no_clean, engine=args.engine,
                          ray_address=args.ray_address)
    machine = dict(machine_info(), policy_device=args.device or "cpu")
    all_results = {}
    running = False
    try:
        with engine_session(options.engine_options):  # fails here, before any simulation
            running = True
            for task in tasks:
                out = args.out / task if args.all_tasks else args.out
                all_results[task] = evaluate_task(task, refs[task], options, out, command,
                                                  machine)
                print(f"wrote {out / 'results.md'}", file=sys.stderr)
    except EngineError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1 if running else 2
    if args.all_tasks:
        (args.out / "results.md").write_text(combined_markdown(all_results, command, machine))
        (args.out / "results.json").write_text(json.dumps(
            {"command": command, "machine": machine, "tasks": all_results}, indent=2,
            default=_json_default))
        print(f"wrote {args.out / 'results.md'}", file=sys.stderr)
        print((args.out / "results.md").read_text())
    else:
        print(paper_table(tasks[0], list(all_results[tasks[0]]["policies"].values())))
    return 0


if __name__ == "__main__":
    sys.exit(main())

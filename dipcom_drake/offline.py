"""Offline check of a trained policy on held-out demonstrations, before spending rollouts.

    python -m dipcom_drake.offline --checkpoint outputs/train/grinding_dipcom/last \
        --dataset outputs/data/grinding.h5 --out outputs/offline/grinding_dipcom
    python -m dipcom_drake.offline --checkpoint models/policies/grinding_dipcom \
        --dataset outputs/data/grinding.h5 --episodes 38,39 --out /tmp/offline

For every held-out episode (default: the checkpoint's own validation episodes, from its
train_meta.json) the policy is queried every Ta steps, as it is in the cell, on the recorded
observations (open loop: the demonstrator's observations, not the policy's own), and the Ta
actions it would execute are compared with the demonstrated ones:

    position   |p_pred - p_demo|                       mm, per arm
    rotation   angle of R_pred^T R_demo                degrees
    stiffness  |k_pred - k_demo|, translational axes   N/m (rotational axes: N m/rad)
    gripper    |w_pred - w_demo|                       mm

It writes ``offline.json`` (mean, median, p95 of each, over all executed steps), ``offline.md``
and ``offline.png``: one episode's executed predictions against the demonstration over time
(tcp x, y, z, the stiffness of the z axis), the pestle's circles in x-y and the press depth in
z for grinding. A policy whose executed steps are centimetres or a stiffness mode off here
will not do the task in closed loop. Uses torch and numpy only (no simulation).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from dipcom_drake import cli_checks
from dipcom_drake.data.schema import DatasetError
from dipcom_drake.policies.checkpoint import CheckpointError
from dipcom_drake.layout import (
    ACTION_DIM_PER_ARM, GRIPPER, POSITION, ROT6D, STIFFNESS, rotation_6d_to_matrix,
)


def rotation_error_deg(r6_pred: np.ndarray, r6_demo: np.ndarray) -> np.ndarray:
    """Angle [deg] between the rotations of (..., 6) 6-D representations (first two columns)."""
    R_pred = np.asarray(rotation_6d_to_matrix(np.asarray(r6_pred, dtype=np.float64)))
    R_demo = np.asarray(rotation_6d_to_matrix(np.asarray(r6_demo, dtype=np.float64)))
    trace = np.einsum("...ji,...ji->...", R_pred, R_demo)  # trace(R_pred^T R_demo)
    return np.degrees(np.arccos(np.clip((trace - 1.0) / 2.0, -1.0, 1.0)))


def action_errors(pred: np.ndarray, demo: np.ndarray) -> dict[str, np.ndarray]:
    """Per-step errors of (N, 16 n) executed actions against the demonstrated ones (per arm
    values stacked over arms: (N * n,))."""
    pred = np.asarray(pred, dtype=np.float64).reshape(len(pred), -1, ACTION_DIM_PER_ARM)
    demo = np.asarray(demo, dtype=np.float64).reshape(len(demo), -1, ACTION_DIM_PER_ARM)
    k_pred, k_demo = pred[..., STIFFNESS], demo[..., STIFFNESS]  # translational 3, rotational 3
    return {
        "position_mm": 1000.0 * np.linalg.norm(pred[..., POSITION] - demo[..., POSITION],
                                               axis=-1).ravel(),
        "rotation_deg": rotation_error_deg(pred[..., ROT6D], demo[..., ROT6D]).ravel(),
        "gripper_mm": 1000.0 * np.abs(pred[..., GRIPPER] - demo[..., GRIPPER]).ravel(),
        "stiffness_translation": np.abs(k_pred[..., :3] - k_demo[..., :3]).mean(-1).ravel(),
        "stiffness_rotation": np.abs(k_pred[..., 3:] - k_demo[..., 3:]).mean(-1).ravel(),
    }


def executed_predictions(policy, dataset, position: int, replan: int, batch_size: int = 32,
                         seed: int = 0):
    """(steps (N,), predicted (N, Da), demonstrated (N, Da)) of episode ``position`` of a
    WindowDataset: the policy queried at t = 0, Ta, 2 Ta, ..., keeping its first Ta actions."""
    import torch

    length = dataset.episode_lengths[position]
    queries = np.arange(0, length, replan)
    predicted, demonstrated, steps = [], [], []
    generator = torch.Generator().manual_seed(seed)
    for lo in range(0, len(queries), batch_size):
        t = queries[lo:lo + batch_size]
        batch = dataset.get_batch(dataset.sample_index(position, t))
        obs = {k: v for k, v in batch.items() if k.startswith("observation.")}
        chunk = policy.predict_action_chunk(obs, generator=generator).cpu().numpy()
        for i, t0 in enumerate(t):
            n = min(replan, length - t0)
            predicted.append(chunk[i, :n])
            demonstrated.append(batch["action"][i, :n].numpy())
            steps.append(np.arange(t0, t0 + n))
    return np.concatenate(steps), np.concatenate(predicted), np.concatenate(demonstrated)


def step_sizes(steps: np.ndarray, actions: np.ndarray, replan: int) -> np.ndarray:
    """Distance [mm] between consecutive executed target positions of the same query, per arm
    (stacked over arms). The steps across two queries are left out: they measure the ensemble,
    not the chunk. A chunk made of fragments (a step of centimetres every few actions) has a
    p95 far above the demonstration's."""
    steps = np.asarray(steps)
    a = np.asarray(actions, dtype=np.float64).reshape(len(actions), -1, ACTION_DIM_PER_ARM)
    same_query = (steps[1:] == steps[:-1] + 1) & (steps[1:] % replan != 0)
    d = np.linalg.norm(np.diff(a[..., POSITION], axis=0), axis=-1)[same_query]
    return 1000.0 * d.ravel()


def summarize(errors: dict[str, np.ndarray]) -> dict[str, dict[str, float]]:
    return {k: {"mean": float(np.mean(v)), "median": float(np.median(v)),
                "p95": float(np.percentile(v, 95)), "n": int(len(v))} for k, v in errors.items()}


def plot_episode(path: Path, steps, predicted, demonstrated, rate_hz: float, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = steps / rate_hz
    fig, axes = plt.subplots(2, 3, figsize=(14, 7), dpi=90)
    labels = ("x [mm]", "y [mm]", "z [mm]")
    for i in range(3):
        ax = axes.flat[i]
        ax.plot(t, 1000 * demonstrated[:, i], label="demonstrated", lw=1.2)
        ax.plot(t, 1000 * predicted[:, i], label="executed prediction", lw=0.9, alpha=0.85)
        ax.set_xlabel("t [s]")
        ax.set_ylabel(f"target {labels[i]}")
        ax.grid(alpha=0.3)
    axes.flat[0].legend(fontsize=8)
    ax = axes.flat[3]
    ax.plot(t, demonstrated[:, 12], label="demonstrated")
    ax.plot(t, predicted[:, 12], label="executed prediction", alpha=0.85)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("stiffness z [N/m]")
    ax.grid(alpha=0.3)
    ax = axes.flat[4]
    ax.plot(1000 * demonstrated[:, 0], 1000 * demonstrated[:, 1], lw=0.8, label="demonstrated")
    ax.plot(1000 * predicted[:, 0], 1000 * predicted[:, 1], lw=0.8, alpha=0.85, label="predicted")
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title("tcp target path (x-y)", fontsize=9)
    ax.grid(alpha=0.3)
    ax = axes.flat[5]
    ax.plot(t, 1000 * (predicted[:, 2] - demonstrated[:, 2]))
    ax.set_xlabel("t [s]")
    ax.set_ylabel("z error [mm] (press depth = F / K)")
    ax.grid(alpha=0.3)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def evaluate_offline(checkpoint: str | Path, dataset_path: str | Path, episodes=None,
                     out: str | Path | None = None, replan: int | None = None,
                     seed: int = 0, progress: bool = True) -> dict:
    """Run the check; returns the report dict (and writes it under ``out`` when given)."""
    import torch

    from dipcom_drake.data.reader import DatasetReader
    from dipcom_drake.data.sampler import WindowDataset
    from dipcom_drake.policies import load_policy
    from dipcom_drake.policies.checkpoint import TRAIN_META_FILE, read_json

    checkpoint = Path(checkpoint)
    policy = load_policy(checkpoint)
    with DatasetReader(dataset_path) as reader:
        data_spec = reader.spec
    data_task, rate = data_spec.task, float(data_spec.action_rate_hz)
    if data_task != policy.spec.task:
        raise cli_checks.UsageError(f"{checkpoint}: the policy is for task {policy.spec.task!r} but "
                                    f"{dataset_path} holds {data_task!r}")
    lacking = [c for c in policy.spec.cameras if c not in data_spec.cameras]
    if tuple(data_spec.arms) != tuple(policy.spec.arms) or lacking or (
            policy.spec.cameras and tuple(data_spec.image_shape) != tuple(policy.spec.image_shape[1:])):
        raise cli_checks.UsageError(
            f"{checkpoint}: the policy reads arms {list(policy.spec.arms)}, cameras "
            f"{list(policy.spec.cameras)} at {tuple(policy.spec.image_shape[1:])}; {dataset_path} "
            f"holds arms {list(data_spec.arms)}, cameras {list(data_spec.cameras)} at "
            f"{tuple(data_spec.image_shape)}")
    if episodes is None:
        meta_path = checkpoint / TRAIN_META_FILE
        meta = read_json(meta_path) if meta_path.is_file() else {}
        episodes = meta.get("val_episodes") or []
        if not episodes:
            raise cli_checks.UsageError(f"{checkpoint}: no validation episodes recorded in {TRAIN_META_FILE}; "
                                        "name held-out episodes with --episodes")
    h = policy.horizons
    replan = h.Ta if replan is None else cli_checks.integer("--replan-steps", replan, 1, h.Tp)
    with DatasetReader(dataset_path) as reader:
        reader.select(episodes, include_failed=True)  # an episode the file lacks is named
    data = WindowDataset(dataset_path, To=h.To, Tp=h.Tp, episodes=list(episodes),
                         include_failed=True, in_memory=True)
    torch.manual_seed(seed)
    errors: dict[str, list] = {}
    motion: dict[str, list] = {"predicted_mm": [], "demonstrated_mm": []}
    first = None
    ids = data.episode_ids
    iterator = range(len(ids))
    if progress:
        from tqdm import tqdm

        iterator = tqdm(iterator, desc="offline check", unit="episode", file=sys.stderr)
    for position in iterator:
        steps, pred, demo = executed_predictions(policy, data, position, replan, seed=seed)
        for k, v in action_errors(pred, demo).items():
            errors.setdefault(k, []).append(v)
        motion["predicted_mm"].append(step_sizes(steps, pred, replan))
        motion["demonstrated_mm"].append(step_sizes(steps, demo, replan))
        if first is None:
            first = (ids[position], steps, pred, demo)
    data.close()
    report = {
        "checkpoint": str(checkpoint), "dataset": str(dataset_path), "task": policy.spec.task,
        "policy": policy.name, "episodes": list(ids), "executed_steps_per_query": replan,
        "errors": summarize({k: np.concatenate(v) for k, v in errors.items()}),
        "step_size": summarize({k: np.concatenate(v) for k, v in motion.items()}),
    }
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "offline.json").write_text(json.dumps(report, indent=1))
        (out / "offline.md").write_text(markdown(report))
        k, steps, pred, demo = first
        plot_episode(out / "offline.png", steps, pred[:, :ACTION_DIM_PER_ARM],
                     demo[:, :ACTION_DIM_PER_ARM], rate,
                     f"{policy.name} on held-out episode {k} of {Path(dataset_path).name} "
                     f"(first arm; executed {replan} of {h.Tp} per query)")
    return report


def markdown(report: dict) -> str:
    names = {"position_mm": "position [mm]", "rotation_deg": "rotation [deg]",
             "gripper_mm": "gripper [mm]", "stiffness_translation": "stiffness, translation [N/m]",
             "stiffness_rotation": "stiffness, rotation [N m/rad]"}
    lines = [f"# Offline check: {report['policy']} on {report['task']}", "",
             f"checkpoint `{report['checkpoint']}`, dataset `{report['dataset']}`, held-out "
             f"episodes {report['episodes']}; the policy queried every "
             f"{report['executed_steps_per_query']} steps on the recorded observations, its "
             "executed actions against the demonstrated ones.", "",
             "| error | mean | median | p95 | steps |", "|---|---|---|---|---|"]
    for key, label in names.items():
        e = report["errors"][key]
        lines.append(f"| {label} | {e['mean']:.3g} | {e['median']:.3g} | {e['p95']:.3g} | {e['n']} |")
    if "step_size" in report:
        lines += ["", "Step size: distance between consecutive executed target positions of one "
                  "query [mm] (smooth chunks: close to the demonstration's; fragmented ones: a "
                  "p95 far above it).", "",
                  "| step size [mm] | mean | median | p95 | steps |", "|---|---|---|---|---|"]
        for key, label in (("predicted_mm", "predicted"), ("demonstrated_mm", "demonstrated")):
            e = report["step_size"][key]
            lines.append(f"| {label} | {e['mean']:.3g} | {e['median']:.3g} | {e['p95']:.3g} | {e['n']} |")
    return "\n".join(lines) + "\n"


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m dipcom_drake.offline", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", required=True, type=Path, help="policy checkpoint directory")
    ap.add_argument("--dataset", required=True, type=Path, help="HDF5 dataset with the held-out episodes")
    ap.add_argument("--episodes", default=None,
                    help="comma-separated episode ids [the checkpoint's val_episodes]")
    ap.add_argument("--replan-steps", type=int, default=None, help="executed steps per query [the policy's Ta]")
    ap.add_argument("--out", type=Path, default=None, help="write offline.json, offline.md, offline.png here")
    ap.add_argument("--seed", type=int, default=0, help="seed of the diffusion noise [0]")
    ap.add_argument("--threads", type=int, default=None, help="torch threads")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    return ap


@cli_checks.refusals(DatasetError, CheckpointError)
def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    cli_checks.integer("--replan-steps", args.replan_steps, low=1)
    cli_checks.integer("--threads", args.threads, low=1)
    cli_checks.seed("--seed", args.seed)
    cli_checks.input_dir("--checkpoint", args.checkpoint)
    cli_checks.input_file("--dataset", args.dataset)
    cli_checks.output_dir("--out", args.out)
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    episodes = None
    if args.episodes:
        try:
            episodes = [int(v) for v in args.episodes.split(",")]
        except ValueError:
            cli_checks.refuse("--episodes", args.episodes, "expected comma-separated integers")
    report = evaluate_offline(args.checkpoint, args.dataset, episodes, args.out, args.replan_steps,
                              seed=args.seed, progress=not args.no_progress)
    print(markdown(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Re-simulate a recorded episode from its actions and compare it with the recording.

    python -m dipcom_drake.dataset replay outputs/peg.h5 --episode 3 [--out outputs/replay]
    python -m dipcom_drake.replay outputs/peg.h5 --episode 3 [--out replay.json]

``replay_episode`` reads the episode's resolved scenario (stored with it) and its actions, builds
the cell with an action source that plays the actions back at the action rate, runs the episode
through :func:`dipcom_drake.rollout.run_episode` with the episode's seed, and reports how closely
the replayed tool-centre points follow the recorded ones (mean / max position error per arm, mm)
and the task metrics the replay reaches next to the recorded ones. A replay of a scripted
episode is a check of determinism and of the dataset (the actions alone reproduce the motion);
a large error means the recording does not determine the episode.

Timing of a recorded action: ``run_episode`` stores at row k the action its driver computed at
t_k = k / rate from the observation of row k; the action interpolator (a discrete update, which
Drake runs after the drivers' unrestricted updates at the same time) sampled that same action at
t_k. The playback therefore presents row k at sample time t_k.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

from dipcom_drake import cli_checks
from dipcom_drake.task_lookup import registered_task


def playback_trajectory(actions: np.ndarray, period: float):
    """A zero-order hold that presents row k of `actions` around t = k period.

    Each value holds over [t_k - period / 2, t_k + period / 2), so the interpolator's sample at
    exactly t_k never falls on a break, and the last value holds afterwards.
    """
    from pydrake.trajectories import PiecewisePolynomial

    actions = np.asarray(actions, dtype=float)
    breaks = (np.arange(len(actions) + 1) - 0.5) * period
    # ZeroOrderHold uses samples[:, i] on [breaks[i], breaks[i + 1]); the last column is only
    # the value at the final break.
    samples = np.vstack([actions, actions[-1:]]).T
    return PiecewisePolynomial.ZeroOrderHold(breaks, samples)


def playback_action_source(actions: np.ndarray, period: float):
    """An action source (see dipcom_drake.cell) that plays `actions` (T, 16 n) back."""
    from pydrake.systems.primitives import TrajectorySource

    trajectory = playback_trajectory(actions, period)

    def source(builder, cell):
        system = builder.AddNamedSystem("recorded_actions", TrajectorySource(trajectory))
        cell.systems["driver"] = system
        return system.get_output_port()

    return source


def tracking_errors(recorded_obs: dict, replayed_obs: dict, arms) -> dict:
    """Per arm: mean and max tcp position error [mm] between recording and replay."""
    out = {}
    for arm in arms:
        a = np.asarray(recorded_obs[f"{arm}.pose"])[:, :3]
        b = np.asarray(replayed_obs[f"{arm}.pose"])[:, :3]
        n = min(len(a), len(b))
        error = 1000.0 * np.linalg.norm(a[:n] - b[:n], axis=1)
        out[arm] = {"mean_mm": float(error.mean()), "max_mm": float(error.max()),
                    "final_mm": float(error[-1])}
    return out


def replay_episode(path: str, episode: int, out: str | None = None,
                   quiet: bool = False) -> dict:
    """Replays episode `episode` of the dataset at `path`; prints and returns the report.

    `out`: a .json path, or a folder (created) that receives replay_<episode>.json.
    """
    from dipcom_drake.recording import episode_success
    from dipcom_drake.data import DatasetError, DatasetReader
    from dipcom_drake.rollout import run_episode
    from dipcom_drake.scenario import ScenarioError
    from dipcom_drake.scenario_load import load_scenario_text

    if out is not None:  # before any work: a path that cannot be written is refused
        (cli_checks.output_file if out.endswith(".json") else cli_checks.output_dir)("--out", out)
    with DatasetReader(path) as reader:  # non-finite rows are refused here, naming the row
        attrs = reader.episode_attrs(episode)
        recorded = reader.load_episode(episode, include_images=False)
        spec = reader.spec
    if not attrs.scenario_yaml:
        raise DatasetError(path, f"episode {episode} stores no scenario YAML; cannot replay it")
    try:
        scenario = load_scenario_text(attrs.scenario_yaml, where=f"{path} episode {episode}")
    except ScenarioError as e:
        raise DatasetError(path, f"episode {episode}: its scenario no longer loads ({e})") from None
    if tuple(scenario.active_arms) != spec.arms:
        raise DatasetError(path, f"episode {episode}: scenario arms {scenario.active_arms} are "
                                 f"not the dataset's {list(spec.arms)}")
    period = 1.0 / scenario.controller.action_rate
    actions = recorded["actions"]
    log = run_episode(scenario, playback_action_source(actions, period),
                      duration=len(actions) * period, cameras=False, record_images=False,
                      style=attrs.style, seed=attrs.seed, policy_name="replay")
    task = registered_task(scenario.task)
    primary = task.primary_metric
    try:
        replay_success = episode_success(scenario.task, log.metrics)
    except KeyError:
        replay_success = None
    report = {
        "path": os.fspath(path), "episode": int(episode), "task": scenario.task,
        "style": attrs.style, "seed": attrs.seed, "steps": int(len(actions)),
        "tracking_error": tracking_errors(recorded["obs"], log.obs, spec.arms),
        "primary_metric": primary,
        "recorded": {"success": attrs.success, "metrics": attrs.metrics},
        "replayed": {"success": replay_success, "metrics": log.metrics},
        # Recorded actions the cell did not execute (non-finite: the interpolator kept the last).
        "actions_skipped": int(log.events.get("interpolator.rejected_action", 0)),
        "wall_time_s": log.wall_time,
    }
    if not quiet:
        print(format_report(report))
    if out is not None:
        target = out if out.endswith(".json") else os.path.join(out, f"replay_{episode}.json")
        os.makedirs(os.path.dirname(os.path.abspath(target)), exist_ok=True)
        with open(target, "w") as f:
            json.dump(report, f, indent=2, default=float)
        if not quiet:
            print(f"wrote {target}")
    return report


def format_report(report: dict) -> str:
    lines = [f"replay of {report['path']} episode {report['episode']} ({report['task']}, style "
             f"{report['style']}, seed {report['seed']}, {report['steps']} steps, "
             f"{report['wall_time_s']:.1f} s)"]
    for arm, e in report["tracking_error"].items():
        lines.append(f"  {arm} tcp position error  mean {e['mean_mm']:.2f} mm  max "
                     f"{e['max_mm']:.2f} mm  final {e['final_mm']:.2f} mm")
    primary = report["primary_metric"]
    if primary and primary != "success":
        rec = report["recorded"]["metrics"].get(primary)
        rep = report["replayed"]["metrics"].get(primary)
        lines.append(f"  {primary}  recorded {rec}  replayed {rep}")
    lines.append(f"  success  recorded {report['recorded']['success']}  replayed "
                 f"{report['replayed']['success']}")
    lines.append(f"  actions skipped  {report.get('actions_skipped', 0)} of {report['steps']}")
    return "\n".join(lines)


@cli_checks.refusals()
def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m dipcom_drake.replay", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("path", help="dataset file (.h5)")
    p.add_argument("--episode", type=int, required=True, help="episode index k (demo_<k>)")
    p.add_argument("--out", default=None, help="write the report JSON here (.json or a folder)")
    args = p.parse_args(argv)
    from dipcom_drake.data import DatasetError

    try:
        replay_episode(args.path, args.episode, out=args.out)
    except DatasetError as e:
        print(f"error: {cli_checks.one_line(e)}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())

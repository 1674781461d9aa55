"""The shipped DIPCOM through the Gymnasium env (PolicyAdapter) against evaluate, same seeds.

    python benchmarks/interop/env_vs_evaluate.py --task peg --seeds 1000 1001 \
        --out benchmarks/interop/env_vs_evaluate_peg.json

Each seed runs the task's full episode twice: ``evaluate``'s rollout (run_rollout) and an env
episode driven step by step by the adapter, with ``terminate_on_success=False`` so that both
run the whole duration; it writes both metric sets, whether they are equal, and the largest
difference of the recorded tcp paths.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--task", default="peg", help="task with a shipped DIPCOM (default peg)")
    p.add_argument("--policy", default="dipcom", help="shipped name or checkpoint directory")
    p.add_argument("--seeds", type=int, nargs="+", default=[1000], help="rollout seeds")
    p.add_argument("--duration", type=float, default=None,
                   help="episode seconds (default: the task's)")
    p.add_argument("--out", default=None, help="write the results as JSON here")
    args = p.parse_args(argv)

    import gymnasium as gym

    import dipcom_drake.envs  # noqa: F401
    from dipcom_drake.envs import ENV_IDS
    from dipcom_drake.envs.policy_adapter import PolicyAdapter
    from dipcom_drake.evaluate import RolloutJob, resolve_policy, run_rollout
    from dipcom_drake.scenario_load import load_scenario

    env_id = {task: i for i, task in ENV_IDS.items()}[args.task]
    duration = args.duration or load_scenario(args.task).task_config.episode_duration
    ref = resolve_policy(args.policy, args.task)
    adapter = PolicyAdapter.load(args.policy, args.task)
    env = gym.make(env_id, cameras=ref.cameras, image_size=ref.image_shape, duration=duration,
                   terminate_on_success=False)
    rows = []
    for seed in args.seeds:
        start = time.perf_counter()
        record = run_rollout(RolloutJob(task=args.task, policy=ref, index=0, seed=seed, style=0,
                                        duration=duration))
        evaluate_s = time.perf_counter() - start
        start = time.perf_counter()
        obs, info = env.reset(seed=seed)
        adapter.reset(env.unwrapped.scenario, seed)
        steps, total = 0, 0.0
        first_success = None
        while True:
            obs, reward, terminated, truncated, info = env.step(adapter(obs))
            steps, total = steps + 1, total + reward
            if info["success"] and first_success is None:
                first_success = steps
            if terminated or truncated:
                break
        env_s = time.perf_counter() - start
        log = env.unwrapped.episode_log()
        path_error = max(float(np.abs(log.obs[f"{arm}.pose"][:, :3].astype(np.float32)
                                      - record["paths"][arm]).max())
                         for arm in record["paths"])
        rows.append({"seed": seed, "steps": steps, "env_return": total,
                     "env_first_success_step": first_success,
                     "evaluate_metrics": record["metrics"], "env_metrics": info["metrics"],
                     "metrics_equal": info["metrics"] == record["metrics"],
                     "tcp_path_max_abs_difference_m": path_error,
                     "evaluate_wall_s": evaluate_s, "env_wall_s": env_s})
        print(json.dumps(rows[-1]), flush=True)
    result = {"task": args.task, "policy": ref.label, "duration_s": duration,
              "all_equal": all(r["metrics_equal"] for r in rows), "rollouts": rows}
    if args.out:
        with open(args.out, "w") as f:
            f.write(json.dumps(result, indent=1) + "\n")
    return 0 if result["all_equal"] else 1


if __name__ == "__main__":
    raise SystemExit(main())

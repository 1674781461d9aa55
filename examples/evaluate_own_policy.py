"""Evaluate your own policy, a plain callable ``observation -> action``, on the four tasks
through their Gymnasium environments.

    python examples/evaluate_own_policy.py                      # every task, 2 seeds, 3 s
    python examples/evaluate_own_policy.py --tasks peg --seeds 1000 1001 1002 --duration 10

The policy here is a placeholder: it presses each active arm's tool gently down from its
start (low stiffness, so the contact is compliant) and keeps the grip. Put your own in
``make_policy``: it gets the env and the first observation of an episode and returns the
callable the episode steps with. Seeds S give the starts that ``python -m dipcom_drake.evaluate
--seed S`` gives its rollout 0 (evaluate's default base seed is 1000).
"""

from __future__ import annotations

import argparse
import json

import gymnasium as gym
import numpy as np

import dipcom_drake.envs  # noqa: F401  (registers the ids)
from dipcom_drake.envs import ENV_IDS
from dipcom_drake.layout import ACTION_DIM_PER_ARM, POSITION, STIFFNESS

TASK_IDS = {task: env_id for env_id, task in ENV_IDS.items()}


def make_policy(env, first_obs, descent_speed=0.01):
    """The callable of one episode: start at the env's hold action, lower each active arm's
    target `descent_speed` [m/s] at the action rate, at the controller's lowest stiffness."""
    scenario = env.unwrapped.scenario
    action = env.unwrapped.start_action()
    low = env.action_space.low
    period = 1.0 / scenario.controller.action_rate
    n = len(scenario.active_arms)

    def policy(obs):
        for i in range(n):
            block = action[i * ACTION_DIM_PER_ARM:(i + 1) * ACTION_DIM_PER_ARM]
            block[POSITION][2] -= descent_speed * period
            block[STIFFNESS] = low[i * ACTION_DIM_PER_ARM:][STIFFNESS]
        return action.copy()

    return policy


def run_episode(env, seed: int) -> dict:
    obs, info = env.reset(seed=seed)
    policy = make_policy(env, obs)
    total, steps = 0.0, 0
    while True:
        obs, reward, terminated, truncated, info = env.step(policy(obs))
        total, steps = total + reward, steps + 1
        if terminated or truncated:
            break
    return {"seed": seed, "steps": steps, "return": total, "success": info["success"],
            "metrics": info["metrics"],
            "events": {k: v for k, v in info["controller_events"].items() if v}}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--tasks", nargs="+", default=list(TASK_IDS), choices=list(TASK_IDS),
                   help="tasks to evaluate (default: all four)")
    p.add_argument("--seeds", type=int, nargs="+", default=[1000, 1001],
                   help="episode seeds (evaluate's rollout seeds; default 1000 1001)")
    p.add_argument("--duration", type=float, default=3.0,
                   help="episode seconds (default 3; the tasks' own durations are 10-80 s)")
    args = p.parse_args(argv)
    for task in args.tasks:
        env = gym.make(TASK_IDS[task], duration=args.duration)
        rows = [run_episode(env, seed) for seed in args.seeds]
        env.close()
        print(f"{task}: success {sum(r['success'] for r in rows)}/{len(rows)}, mean return "
              f"{np.mean([r['return'] for r in rows]):.3f}")
        for row in rows:
            print("  " + json.dumps(row))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

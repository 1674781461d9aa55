"""The Gymnasium environments of the four tasks (dipcom_drake.envs): the API checker, vector
envs, the seeded start of evaluate, the reward, and the shipped DIPCOM through Peg-v0 giving
evaluate's numbers."""

from __future__ import annotations

import functools
import warnings

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")
from gymnasium.utils.env_checker import check_env  # noqa: E402

import dipcom_drake.envs  # noqa: E402,F401  (registers the ids)
from dipcom_drake.scenario_load import load_scenario  # noqa: E402
from dipcom_drake.envs import ENV_IDS  # noqa: E402
from dipcom_drake.envs.progress import PROGRESS  # noqa: E402

# Short episodes: a few action steps each.
DURATION = 0.3


# check_env builds about ten cells (each new seed is a new start, hence a new cell): about 10 s
# an id, so the default suite checks Peg-v0 and the slow one all four.
@pytest.mark.parametrize("env_id", [pytest.param(i, marks=() if i == "dipcom_drake/Peg-v0"
                                                 else pytest.mark.slow) for i in sorted(ENV_IDS)])
def test_check_env_passes(env_id):
    env = gym.make(env_id, duration=DURATION, render_mode="rgb_array")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    # The only advice the checker may give: a Box action space other than [-1, 1] (ours is in
    # metres, 6-D rotation entries, newtons per metre) and the unbounded wrench.
    advice = [str(w.message) for w in caught
              if not any(known in str(w.message) for known in (
                  "symmetric and normalized", "minimum value is -infinity",
                  "maximum value is infinity"))]
    assert not advice, advice
    obs, info = env.reset(seed=5)
    assert env.observation_space.contains(obs)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    task = ENV_IDS[env_id]
    assert env.unwrapped.scenario.task == task
    assert env.action_space.shape == (16 * len(env.unwrapped.scenario.active_arms),)
    env.close()


def test_observation_action_layout_and_reward_of_a_hold_episode():
    env = gym.make("dipcom_drake/Peg-v0", duration=DURATION)
    obs, info = env.reset(seed=1000)
    scenario = env.unwrapped.scenario
    assert set(obs) == {f"{c}.rgb" for c in scenario.camera_names} | {
        f"{a}.{k}" for a in scenario.active_arms for k in ("pose", "wrench", "gripper_width")}
    assert obs["front.rgb"].shape == (96, 96, 3) and obs["r1.pose"].shape == (9,)
    c = scenario.controller
    low, high = env.action_space.low, env.action_space.high
    assert (low[10], high[10]) == (c.min_translational_stiffness, c.max_translational_stiffness)
    assert (low[13], high[15]) == (c.min_rotational_stiffness, c.max_rotational_stiffness)
    assert scenario.safety.enabled  # as for a learned policy in evaluate
    hold = env.unwrapped.start_action()
    steps, total = 0, 0.0
    while True:
        obs, reward, terminated, truncated, info = env.step(hold)
        steps, total = steps + 1, total + reward
        if terminated or truncated:
            break
    # round(D / T) rows, one fewer steps (see DipcomCellEnv's timeline).
    assert steps == round(DURATION * 30) - 1 and truncated and not terminated
    log = env.unwrapped.episode_log()
    assert len(log.times) == round(DURATION * 30) and log.metrics["success"] == 0.0
    first = PROGRESS["peg"]({k: v[0] for k, v in log.signals.items()})
    last = PROGRESS["peg"]({k: v[-1] for k, v in log.signals.items()})
    assert total == pytest.approx(last - first)
    assert info["metrics"]["success"] == 0.0 and info["success"] is False
    assert set(info["controller_events"]) >= {"rejected_target", "safety.workspace_clamped"}
    with pytest.raises(RuntimeError, match="reset"):
        env.step(hold)
    env.close()


def test_a_scenario_file_through_the_kwarg_and_a_task_mismatch():
    from dipcom_drake.scenario import DIAGRAMS_DIR

    env = gym.make("dipcom_drake/PegCuboid-v0", scenario=DIAGRAMS_DIR / "peg_cuboid.yaml",
                   cameras=("front",), image_size=(32, 48))
    assert env.observation_space["front.rgb"].shape == (32, 48, 3)
    with pytest.raises(ValueError, match="task"):
        gym.make("dipcom_drake/Peg-v0", scenario=DIAGRAMS_DIR / "eraser.yaml")


def test_reset_seed_draws_evaluates_start():
    from dipcom_drake.evaluate import PolicyRef, rollout_scenario

    env = gym.make("dipcom_drake/Grinding-v0", duration=DURATION, cameras=())
    hold = PolicyRef(name="hold", label="hold", kind="hold", family="hold")
    for seed in (1000, 1001):
        env.reset(seed=seed)
        ours, theirs = env.unwrapped.scenario, rollout_scenario("grinding", hold, seed)
        assert ours.random_seed == theirs.random_seed == seed
        for a, b in zip(ours.arms, theirs.arms):
            assert a.initial_tcp_position == pytest.approx(b.initial_tcp_position)
        assert ours.objects.keys() == theirs.objects.keys()
        for name in ours.objects:
            assert ours.objects[name].position == pytest.approx(theirs.objects[name].position)
        assert ours.task_config.params == theirs.task_config.params
    assert env.observation_space.keys() == {"r1.pose", "r1.wrench", "r1.gripper_width"}
    env.close()


def test_async_vector_env_with_two_workers():
    make = functools.partial(gym.make, "dipcom_drake.envs:dipcom_drake/Peg-v0", duration=0.2,
                             cameras=())
    envs = gym.vector.AsyncVectorEnv([make, make], context="spawn")
    try:
        obs, info = envs.reset(seed=[1000, 1001])
        assert obs["r1.pose"].shape == (2, 9)
        assert not np.array_equal(obs["r1.pose"][0], obs["r1.pose"][1])  # two starts
        for _ in range(3):
            obs, reward, terminated, truncated, info = envs.step(envs.action_space.sample())
        assert reward.shape == (2,) and obs["r2.wrench"].shape == (2, 6)
        assert "metrics" in info
    finally:
        envs.close()


def test_shipped_dipcom_through_peg_env_gives_evaluates_metrics():
    """The shipped DIPCOM driven step by step (PolicyAdapter) through Peg-v0 from seed S equals
    evaluate's rollout with seed S: the same metrics and controller events, to the bit."""
    from dipcom_drake.envs.policy_adapter import PolicyAdapter
    from dipcom_drake.evaluate import RolloutJob, resolve_policy, run_rollout

    seed, duration = 1000, 0.4
    ref = resolve_policy("dipcom", "peg")
    record = run_rollout(RolloutJob(task="peg", policy=ref, index=0, seed=seed, style=0,
                                    duration=duration))
    adapter = PolicyAdapter.load("dipcom", "peg")
    # The env reads the F/T sensor the way the checkpoint was trained (evaluate's cell does the
    # same from the checkpoint's config; the shipped peg DIPCOM predates the tare).
    scenario = load_scenario("peg")
    scenario.wrench_sensor.tare = bool(adapter.policy.config.wrench_tare)
    env = gym.make("dipcom_drake/Peg-v0", scenario=scenario, cameras=ref.cameras,
                   image_size=ref.image_shape, duration=duration)
    obs, info = env.reset(seed=seed)
    adapter.reset(env.unwrapped.scenario, seed)
    while True:
        obs, reward, terminated, truncated, info = env.step(adapter(obs))
        if terminated or truncated:
            break
    assert info["metrics"] == record["metrics"]  # (a NaN metric is None in both)
    events = dict(record["controller_events"])
    events.pop("ensemble.rejected_chunks")  # the ensemble runs in the adapter, not in the cell
    assert info["controller_events"] == events
    # The recorded tcp paths of both arms, to the bit.
    log = env.unwrapped.episode_log()
    for arm in ("r1", "r2"):
        np.testing.assert_array_equal(log.obs[f"{arm}.pose"][:, :3].astype(np.float32),
                                      record["paths"][arm])
    env.close()

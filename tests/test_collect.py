"""collect: fresh, resumed, killed and parallel collections; replay of a collected episode.

Peg episodes of 1 s without images (or 32 x 32 images), so the file stays fast.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from dipcom_drake import collect
from dipcom_drake.data import DatasetReader, count_episodes
from dipcom_drake.data.schema import FLAG_FAILED_TASK
from dipcom_drake.replay import replay_episode
from dipcom_drake.scenario_load import load_scenario_text

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHORT = ["--task", "peg", "--duration", "1", "--no-images"]  # 30 steps per episode


@pytest.fixture(scope="module")
def resumed(tmp_path_factory):
    """2 episodes from seed 5, then --resume to 3."""
    path = str(tmp_path_factory.mktemp("collect") / "peg.h5")
    assert collect.main(SHORT + ["--episodes", "2", "--seed", "5", "--out", path]) == 0
    assert count_episodes(path) == 2
    assert collect.main(SHORT + ["--episodes", "3", "--seed", "5", "--out", path,
                                 "--resume"]) == 0
    return path


def test_collect_and_resume_styles_seeds_attrs(resumed):
    with DatasetReader(resumed) as reader:
        assert reader.episode_ids == [0, 1, 2]
        assert reader.spec.arms == ("r1", "r2") and reader.spec.cameras == ()
        assert reader.spec.action_dim == 32
        starts = []
        for k in range(3):
            attrs = reader.episode_attrs(k)
            assert (attrs.style, attrs.seed) == (k % 3, 5 + k)
            # 1 s is too short to insert: kept, flagged failed.
            assert attrs.success is False and FLAG_FAILED_TASK in attrs.flags
            assert attrs.metrics["success"] == 0.0 and "max_insertion_depth_mm" in attrs.metrics
            scenario = load_scenario_text(attrs.scenario_yaml)
            assert scenario.random_seed == 5 + k
            assert (scenario.driver.kind, scenario.driver.style) == ("scripted", k % 3)
            starts.append(scenario.arm("r1").initial_tcp_position)
            episode = reader.load_episode(k)
            assert reader.episode_length(k) == 30
            assert set(episode["obs"]) == {f"{a}.{f}" for a in ("r1", "r2")
                                           for f in ("pose", "wrench", "gripper_width")} \
                | {"r1.contact_normal_force"}  # only r1's peg has a contact monitor
            assert episode["actions"].shape == (30, 32)
            np.testing.assert_allclose(episode["timestamps"], np.arange(30) / 30.0)
            # The arms start where the randomized scenario put them.
            np.testing.assert_allclose(episode["obs"]["r1.pose"][0, :3],
                                       scenario.arm("r1").initial_tcp_position, atol=2e-3)
    assert len({tuple(s) for s in starts}) == 3  # every seed draws its own start


def test_resume_refuses_other_seed_and_existing_file_needs_a_flag(resumed, capsys):
    assert collect.main(SHORT + ["--episodes", "4", "--seed", "0", "--out", resumed,
                                 "--resume"]) == 2
    assert "resume with --seed 5" in capsys.readouterr().err
    assert collect.main(SHORT + ["--episodes", "1", "--out", resumed]) == 2
    assert "--resume" in capsys.readouterr().err
    # Asking for no more than the file holds simulates nothing.
    assert collect.main(SHORT + ["--episodes", "3", "--seed", "5", "--out", resumed,
                                 "--resume"]) == 0
    assert count_episodes(resumed) == 3


def test_bad_output_path_fails_before_simulating(tmp_path, monkeypatch, capsys):
    def no_simulation(job):
        raise AssertionError("simulated before checking the output path")

    monkeypatch.setattr(collect, "run_job", no_simulation)
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    for out in (str(blocker / "peg.h5"), str(tmp_path)):  # under a file; a folder
        assert collect.main(SHORT + ["--episodes", "1", "--out", out]) == 2
        assert "error:" in capsys.readouterr().err


def test_replay_reproduces_a_collected_episode(resumed, tmp_path):
    report = replay_episode(resumed, 1, out=str(tmp_path / "replay.json"), quiet=True)
    assert (tmp_path / "replay.json").is_file()
    for arm in ("r1", "r2"):
        assert report["tracking_error"][arm]["max_mm"] < 2.0, report["tracking_error"]
    recorded, replayed = report["recorded"]["metrics"], report["replayed"]["metrics"]
    assert replayed["success"] == recorded["success"]
    assert replayed["max_insertion_depth_mm"] == pytest.approx(
        recorded["max_insertion_depth_mm"], abs=1.0, nan_ok=True)


def test_killed_collect_keeps_finished_episodes_and_resumes(tmp_path):
    path = str(tmp_path / "peg.h5")
    args = ["--task", "peg", "--duration", "1", "--image-size", "32", "32", "--out", path]
    process = subprocess.Popen([sys.executable, "-m", "dipcom_drake.collect", "--episodes", "3",
                                *args], cwd=REPO, stdout=subprocess.DEVNULL,
                               stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 240
        while count_episodes(path) < 1:
            assert process.poll() is None, process.stderr.read().decode()
            assert time.monotonic() < deadline, "no episode written in time"
            time.sleep(0.2)
    finally:
        process.send_signal(signal.SIGKILL)
        process.wait()
        process.stderr.close()
    with DatasetReader(path) as reader:
        done = reader.n_episodes
        assert 1 <= done < 3
        for k in reader.episode_ids:
            episode = reader.load_episode(k)
            assert episode["obs"]["front.rgb"].shape == (30, 32, 32, 3)
            assert episode["obs"]["front.rgb"].std() > 0  # a rendered image, not zeros
    assert collect.main(["--episodes", "3", "--resume", *args]) == 0
    with DatasetReader(path) as reader:
        assert reader.episode_ids == [0, 1, 2]
        assert [reader.episode_attrs(k).seed for k in range(3)] == [0, 1, 2]


@pytest.mark.slow
def test_workers_write_the_same_episodes_as_one_process(tmp_path):
    one, two = str(tmp_path / "one.h5"), str(tmp_path / "two.h5")
    base = ["--task", "peg", "--duration", "0.5", "--no-images", "--episodes", "2"]
    assert collect.main(base + ["--out", one]) == 0
    assert collect.main(base + ["--out", two, "--workers", "2"]) == 0
    with DatasetReader(one) as a, DatasetReader(two) as b:
        for k in (0, 1):
            assert a.episode_attrs(k) == b.episode_attrs(k)
            np.testing.assert_array_equal(a.load_episode(k)["actions"],
                                          b.load_episode(k)["actions"])


def test_recorded_frames_are_the_frames_of_their_own_step():
    """Row k's image is the camera at t_k, as its pose and wrench are (not the frame hold's
    previous sample, one camera period older): the last row equals a fresh render of the final
    state, and the scene moves enough between frames that a stale frame would differ.

    The scene that moves: the mating part held by friction in R2's gripper, settling in the
    first half second. (The peg scenarios weld it to the gripper, and then the first 0.5 s
    move no camera's image by more than a few grey levels: a stale frame would pass.)"""
    from dipcom_drake.collect import episode_scenario
    from dipcom_drake.rollout import run_episode

    scenario = episode_scenario("peg", seed=3, image_size=(48, 64))
    scenario.objects["hole_block"].grasp = "friction"
    log = run_episode(scenario, duration=0.5, seed=3, render="inline")
    cam = scenario.camera_names[0]
    frames = log.obs[f"{cam}.rgb"]
    sensor = log.cell.station.GetSubsystemByName(f"{cam}.camera")
    fresh = sensor.color_image_output_port().Eval(sensor.GetMyContextFromRoot(log.context))
    fresh = np.array(fresh.data[:, :, :3], dtype=np.uint8)
    assert np.array_equal(frames[-1], fresh)
    assert not np.array_equal(frames[-2], fresh)
    # Frames rendered in a worker process (collect's default on 2 cores) are the same rows.
    worker = run_episode(scenario, duration=0.5, seed=3, render="worker")
    for name in scenario.camera_names:
        assert np.array_equal(worker.obs[f"{name}.rgb"], log.obs[f"{name}.rgb"]), name

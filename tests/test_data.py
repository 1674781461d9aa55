"""Tests of the dataset format, writer (including kill -9), reader, sampler, stats and CLI."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import os
import pickle
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest
import torch

from dipcom_drake import dataset as dataset_cli
from dipcom_drake.data import journal, stats
from dipcom_drake.data.reader import DatasetReader, count_episodes
from dipcom_drake.data.sampler import WindowDataset
from dipcom_drake.data.schema import DatasetError, DatasetSpec, EpisodeAttrs, validate
from dipcom_drake.data.synthetic import make_synthetic_dataset, synthetic_episode
from dipcom_drake.data.writer import DatasetWriter

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ONE_ARM = DatasetSpec(task="grinding", arms=("r1",), cameras=("wrist_r1",), image_shape=(24, 32))
TWO_ARMS = DatasetSpec(task="peg_round", arms=("r1", "r2"), cameras=("front", "wrist_r1"),
                       image_shape=(16, 20))


def assert_episode_equal(read: dict, written: dict) -> None:
    assert set(read["obs"]) == set(written["obs"])
    for key, value in written["obs"].items():
        assert read["obs"][key].dtype == (np.uint8 if key.endswith(".rgb") else np.float64)
        np.testing.assert_array_equal(read["obs"][key], value, err_msg=key)
    np.testing.assert_array_equal(read["actions"], written["actions"])
    np.testing.assert_array_equal(read["timestamps"], written["timestamps"])


def assert_synthetic_intact(path, spec, lengths, seed=0, contact_force=False) -> None:
    """Every episode k of `path` equals synthetic_episode(spec, lengths[k], seed, k)."""
    with DatasetReader(path, expected_spec=spec) as reader:
        assert reader.episode_ids == list(range(len(lengths)))
        for k, length in enumerate(lengths):
            episode, attrs = synthetic_episode(spec, length, seed, k, contact_force=contact_force)
            assert_episode_equal(reader.load_episode(k), episode)
            assert reader.episode_attrs(k) == attrs


# Schema ------------------------------------------------------------------------------------------

def test_spec_dimensions_and_layouts():
    assert (ONE_ARM.action_dim, ONE_ARM.state_dim, ONE_ARM.wrench_dim) == (16, 10, 6)
    assert (TWO_ARMS.action_dim, TWO_ARMS.state_dim, TWO_ARMS.wrench_dim) == (32, 20, 12)
    assert TWO_ARMS.obs_keys() == ["front.rgb", "wrist_r1.rgb", "r1.pose", "r1.gripper_width",
                                   "r1.wrench", "r2.pose", "r2.gripper_width", "r2.wrench"]
    layout = TWO_ARMS.action_layout()
    assert layout["r1.pose"] == slice(0, 9) and layout["r1.gripper_width"] == slice(9, 10)
    assert layout["r1.stiffness"] == slice(10, 16) and layout["r2.pose"] == slice(16, 25)
    assert layout["r2.stiffness"] == slice(26, 32)
    assert TWO_ARMS.state_layout()["r2.gripper_width"] == slice(19, 20)
    assert len(TWO_ARMS.action_names()) == 32 and TWO_ARMS.action_names()[26] == "r2.stiffness.x"
    assert DatasetSpec.from_attrs(TWO_ARMS.to_attrs()) == TWO_ARMS
    with pytest.raises(ValueError):
        DatasetSpec(task="t", arms=("r1", "r1"), cameras=())
    with pytest.raises(ValueError):
        DatasetSpec(task="t", arms=("r.1",), cameras=())


def test_episode_attrs_flag_failures_and_reject_unknown_fields():
    failed = EpisodeAttrs(style=1, seed=3, success=False, flags=("timeout",))
    assert failed.flags == ("failed_task", "timeout") and failed.failed
    with pytest.raises(ValueError, match="unknown episode attributes"):
        EpisodeAttrs.coerce({"style": 0, "seed": 0, "success": True, "colour": "red"})
    with pytest.raises(ValueError):
        EpisodeAttrs(style=0, seed=0, success=True, flags=("failed_task",))


def test_synthetic_values_are_plausible(tmp_path):
    episode, _ = synthetic_episode(TWO_ARMS, 90, seed=2, index=1)
    for arm, offset in (("r1", 0), ("r2", 16)):
        for rot6 in (episode["obs"][f"{arm}.pose"][:, 3:9],
                     episode["actions"][:, offset + 3:offset + 9]):
            a, b = rot6[:, :3], rot6[:, 3:]
            np.testing.assert_allclose(np.linalg.norm(a, axis=1), 1, atol=1e-9)
            np.testing.assert_allclose(np.linalg.norm(b, axis=1), 1, atol=1e-9)
            np.testing.assert_allclose(np.sum(a * b, axis=1), 0, atol=1e-9)
        stiffness = episode["actions"][:, offset + 10:offset + 16]
        assert stiffness.min() >= 100 and stiffness.max() <= 1200
    assert episode["obs"]["front.rgb"].dtype == np.uint8


# Writer and reader ---------------------------------------------------------------------------

def test_round_trip_is_exact(tmp_path):
    path = tmp_path / "peg.h5"
    written = []
    with DatasetWriter(path, TWO_ARMS, mode="w") as writer:
        for k, length in enumerate((7, 12)):
            episode, attrs = synthetic_episode(TWO_ARMS, length, seed=5, index=k,
                                               success=k == 0, contact_force=k == 1)
            assert writer.write_episode(episode, attrs) == k
            written.append((episode, attrs))
        # float32 input is stored losslessly as float64; missing timestamps are k / rate
        episode, _ = synthetic_episode(TWO_ARMS, 5, seed=5, index=2)
        as_float32 = {"obs": {k: (v.astype(np.float32) if v.dtype != np.uint8 else v)
                              for k, v in episode["obs"].items()},
                      "actions": episode["actions"].astype(np.float32)}
        writer.write_episode(as_float32, {"style": 2, "seed": 9, "success": True,
                                          "metrics": {"depth_mm": np.float32(1.5)}})
        assert writer.n_episodes == 3
    with DatasetReader(path, expected_spec=TWO_ARMS) as reader:
        assert reader.episode_ids == [0, 1, 2] and reader.n_steps == 24
        for k, (episode, attrs) in enumerate(written):
            assert_episode_equal(reader.load_episode(k), episode)
            assert reader.episode_attrs(k) == attrs
        assert reader.episode_attrs(0).success and not reader.episode_attrs(1).success
        assert reader.episode_attrs(1).flags == ("failed_task",)
        assert reader.has_key(1, "obs/r1.contact_normal_force")
        assert not reader.has_key(0, "obs/r1.contact_normal_force")
        third = reader.load_episode(2)
        assert third["actions"].dtype == np.float64
        np.testing.assert_array_equal(third["actions"], as_float32["actions"].astype(np.float64))
        np.testing.assert_array_equal(third["timestamps"], np.arange(5) / 30.0)
        assert reader.episode_attrs(2).metrics == {"depth_mm": 1.5}
        assert reader.select() == [0, 2] and reader.select(include_failed=True) == [0, 1, 2]
        lowdim = reader.load_lowdim(1)
        e = written[1][0]
        np.testing.assert_array_equal(lowdim["observation.state"][:, 10:19], e["obs"]["r2.pose"])
        np.testing.assert_array_equal(lowdim["observation.wrench"][:, :6], e["obs"]["r1.wrench"])
        h5 = reader.h5
        assert h5.attrs["format_version"] == 1 and h5.attrs["action_dim"] == 32
        images = h5["data/demo_0/obs/front.rgb"]
        assert images.chunks == (1, 16, 20, 3) and images.compression == "lzf"
    assert validate(path, expected_spec=TWO_ARMS) == TWO_ARMS
    assert count_episodes(path) == 3 and count_episodes(tmp_path / "absent.h5") == 0


def test_append_mode_resumes_and_rejects_another_spec(tmp_path):
    path = tmp_path / "grinding.h5"
    make_synthetic_dataset(path, ONE_ARM, 2, [6, 8], seed=0)
    with DatasetWriter(path, ONE_ARM, mode="a", compression="gzip") as writer:
        assert writer.n_episodes == 2 and writer.next_episode_index == 2
        episode, attrs = synthetic_episode(ONE_ARM, 9, seed=0, index=2)
        writer.write_episode(episode, attrs)
    assert_synthetic_intact(path, ONE_ARM, [6, 8, 9])
    with pytest.raises(DatasetError, match="spec differs") as error:
        DatasetWriter(path, dataclasses.replace(ONE_ARM, task="eraser"), mode="a")
    assert str(path) in str(error.value)


def test_writer_refuses_bad_episodes_and_leaves_the_file_unchanged(tmp_path):
    path = tmp_path / "grinding.h5"
    make_synthetic_dataset(path, ONE_ARM, 1, 6)
    good, attrs = synthetic_episode(ONE_ARM, 6, seed=0, index=1)

    def variant(**obs_changes):
        return {"obs": {**good["obs"], **obs_changes}, "actions": good["actions"],
                "timestamps": good["timestamps"]}

    missing = {"obs": {k: v for k, v in good["obs"].items() if k != "r1.wrench"},
               "actions": good["actions"]}
    nan_wrench = good["obs"]["r1.wrench"].copy()
    nan_wrench[2, 1] = np.nan
    bad_cases = {
        "missing key 'obs/r1.wrench'": missing,
        "shape": variant(**{"r1.pose": good["obs"]["r1.pose"][:, :7]}),
        "NaN": variant(**{"r1.wrench": nan_wrench}),
        "uint8": variant(**{"wrist_r1.rgb": good["obs"]["wrist_r1.rgb"].astype(np.float32)}),
        "unknown keys": variant(**{"r1.joint_angles": np.zeros((6, 6))}),
        "strictly increasing": {**variant(), "timestamps": np.zeros(6)},
    }
    with DatasetWriter(path, ONE_ARM, mode="a") as writer:
        for expected, episode in bad_cases.items():
            with pytest.raises(DatasetError, match=expected) as error:
                writer.write_episode(episode, attrs)
            assert str(path) in str(error.value)
        with pytest.raises(DatasetError, match="unknown episode attributes"):
            writer.write_episode(good, {"style": 0, "seed": 1, "success": True, "note": "x"})
        assert writer.n_episodes == 1
    assert_synthetic_intact(path, ONE_ARM, [6])


def test_errors_inside_a_commit_roll_back(tmp_path, monkeypatch):
    """A failing write (disk full, Ctrl-C) early or late in a commit leaves the file as it was."""
    lengths = [6, 6, 6]
    path = tmp_path / "grinding.h5"
    make_synthetic_dataset(path, ONE_ARM, 2, lengths[:2])
    before = path.read_bytes()
    writes = count_crash_points(tmp_path, ONE_ARM, lengths)["write"]
    episode, attrs = synthetic_episode(ONE_ARM, 6, seed=0, index=2)
    with DatasetWriter(path, ONE_ARM, mode="a") as writer:
        for nth, error in ((1, OSError(28, "No space left on device (simulated)")),
                           (writes // 2, KeyboardInterrupt("simulated")),
                           (writes, OSError(5, "I/O error (simulated)"))):
            seen = []

            def fail(label):
                if label == "write":
                    seen.append(label)
                    if len(seen) == nth:
                        raise error

            monkeypatch.setattr(journal, "_crash_hook", fail)
            with pytest.raises(type(error), match="simulated"):
                writer.write_episode(episode, attrs)
            monkeypatch.setattr(journal, "_crash_hook", None)
            assert writer.n_episodes == 2
            assert path.read_bytes() == before
            assert not os.path.exists(journal.journal_path(str(path)))
        writer.write_episode(episode, attrs)
    assert_synthetic_intact(path, ONE_ARM, lengths)


def test_second_writer_is_refused(tmp_path):
    path = tmp_path / "grinding.h5"
    with DatasetWriter(path, ONE_ARM):
        with pytest.raises(DatasetError, match="another process") as error:
            DatasetWriter(path, ONE_ARM, mode="a")
        assert str(path) in str(error.value)
    DatasetWriter(path, ONE_ARM, mode="a").close()  # released on close


# Killing a writer -----------------------------------------------------------------------------

CHILD = r"""
import json, os, signal, sys
from dipcom_drake.data import journal
from dipcom_drake.data.schema import DatasetSpec
from dipcom_drake.data.synthetic import synthetic_episode
from dipcom_drake.data.writer import DatasetWriter

path, spec_json, lengths, label, nth = sys.argv[1:]
lengths, nth = json.loads(lengths), int(nth)
spec = DatasetSpec(**json.loads(spec_json))
seen = [0]
def hook(point):
    if point == label:
        seen[0] += 1
        if seen[0] == nth:
            os.kill(os.getpid(), signal.SIGKILL)
with DatasetWriter(path, spec, mode="a") as writer:
    for k in range(writer.next_episode_index, len(lengths)):
        if k == len(lengths) - 1:
            journal._crash_hook = hook  # crash inside the commit of the last episode
        episode, attrs = synthetic_episode(spec, lengths[k], 0, k)
        writer.write_episode(episode, attrs)
        print("committed", k, flush=True)
"""


def run_child(path, spec, lengths, label="", nth=0, timeout=60):
    env = {**os.environ, "PYTHONPATH": REPO + os.pathsep + os.environ.get("PYTHONPATH", "")}
    spec_json = json.dumps(dataclasses.asdict(spec))
    return subprocess.run([sys.executable, "-c", CHILD, str(path), spec_json, json.dumps(lengths),
                           label, str(nth)], env=env, capture_output=True, text=True,
                          timeout=timeout)


def count_crash_points(tmp_path, spec, lengths) -> dict[str, int]:
    """How often each crash point is passed while committing the last of `lengths`."""
    path = tmp_path / "count.h5"
    make_synthetic_dataset(path, spec, len(lengths) - 1, lengths[:-1])
    counts: dict[str, int] = {}
    journal._crash_hook = lambda label: counts.__setitem__(label, counts.get(label, 0) + 1)
    try:
        with DatasetWriter(path, spec, mode="a") as writer:
            writer.write_episode(*synthetic_episode(spec, lengths[-1], 0, len(lengths) - 1))
    finally:
        journal._crash_hook = None
    return counts


def test_kill_at_every_stage_of_a_commit_loses_only_that_episode(tmp_path):
    lengths = [5, 9, 7, 6]
    counts = count_crash_points(tmp_path, TWO_ARMS, lengths)
    assert counts["journal_appended"] >= 2 and counts["write"] > 20
    writes = counts["write"]
    stages = [("journal_created", 1), ("journal_header_written", 1), ("journal_ready", 1),
              ("write", 1), ("write", writes // 2), ("write", writes - 1), ("write", writes),
              ("data_synced", 1), ("journal_unlinked", 1)]
    stages += [("journal_appended", n) for n in range(1, counts["journal_appended"] + 1)]
    for i, (label, nth) in enumerate(stages):
        path = tmp_path / f"kill_{i}.h5"
        make_synthetic_dataset(path, TWO_ARMS, 3, lengths[:3])
        result = run_child(path, TWO_ARMS, lengths, label, nth)
        assert result.returncode == -signal.SIGKILL, (label, nth, result.stderr)
        committed = 4 if label == "journal_unlinked" else 3
        # The file is readable right away (the reader rolls back the dead writer's commit) ...
        assert_synthetic_intact(path, TWO_ARMS, lengths[:committed])
        assert not os.path.exists(journal.journal_path(str(path)))
        # ... and a resumed writer completes the count.
        resumed = lengths[:committed] + [4 + k for k in range(committed, 5)]
        with DatasetWriter(path, TWO_ARMS, mode="a") as writer:
            assert writer.n_episodes == committed
            for k in range(committed, 5):
                writer.write_episode(*synthetic_episode(TWO_ARMS, resumed[k], 0, k))
        assert_synthetic_intact(path, TWO_ARMS, resumed)


def test_kill_during_the_first_episode_leaves_an_empty_readable_dataset(tmp_path):
    path = tmp_path / "first.h5"
    result = run_child(path, ONE_ARM, [6], "write", 3)
    assert result.returncode == -signal.SIGKILL, result.stderr
    with DatasetReader(path, expected_spec=ONE_ARM) as reader:
        assert reader.n_episodes == 0


def test_kill_during_recovery_is_recovered_again(tmp_path):
    lengths = [5, 6, 7]
    path = tmp_path / "recover.h5"
    make_synthetic_dataset(path, ONE_ARM, 2, lengths[:2])
    last_write = count_crash_points(tmp_path, ONE_ARM, lengths)["write"]
    assert run_child(path, ONE_ARM, lengths, "write", last_write).returncode == -signal.SIGKILL
    assert os.path.exists(journal.journal_path(str(path)))
    code = ("import os, signal, sys; from dipcom_drake.data import journal; "
            "journal._crash_hook = lambda p: p == 'recover_page_1' and os.kill(os.getpid(), 9); "
            "journal.recover(sys.argv[1])")
    env = {**os.environ, "PYTHONPATH": REPO}
    killed = subprocess.run([sys.executable, "-c", code, str(path)], env=env)
    assert killed.returncode == -signal.SIGKILL
    assert os.path.exists(journal.journal_path(str(path)))
    assert_synthetic_intact(path, ONE_ARM, lengths[:2])


def test_torn_journals_and_a_live_writer(tmp_path):
    lengths = [5, 6, 7]
    path = tmp_path / "torn.h5"
    make_synthetic_dataset(path, ONE_ARM, 2, lengths[:2])
    last_write = count_crash_points(tmp_path, ONE_ARM, lengths)["write"]
    assert run_child(path, ONE_ARM, lengths, "write", last_write).returncode == -signal.SIGKILL
    jpath = journal.journal_path(str(path))
    with open(jpath, "ab") as f:  # a record torn by the crash: its page was never overwritten
        f.write(b"\x00\x10\x00\x00\x00\x00\x00\x00\x00\x10")
    assert_synthetic_intact(path, ONE_ARM, lengths[:2])
    committed = path.read_bytes()
    with open(jpath, "wb") as f:  # a header torn by the crash: nothing was modified yet
        f.write(b"DIPJR")
    assert_synthetic_intact(path, ONE_ARM, lengths[:2])
    assert path.read_bytes() == committed and not os.path.exists(jpath)
    with DatasetWriter(path, ONE_ARM, mode="a"):  # a live writer mid-commit: readers wait
        open(jpath, "wb").close()
        with pytest.raises(DatasetError, match="a writer is committing") as error:
            DatasetReader(path, wait_s=0.2)
        assert str(path) in str(error.value)
        os.unlink(jpath)
        assert DatasetReader(path).n_episodes == 2


def test_kill_at_random_moments_of_a_collection(tmp_path):
    lengths = [40] * 200
    spec = dataclasses.replace(ONE_ARM, image_shape=(64, 64))
    path = tmp_path / "random.h5"
    env = {**os.environ, "PYTHONPATH": REPO}
    spec_json = json.dumps(dataclasses.asdict(spec))
    rng = np.random.default_rng(0)
    committed = 0
    for attempt in range(4):
        child = subprocess.Popen([sys.executable, "-c", CHILD, str(path), spec_json,
                                  json.dumps(lengths), "", "0"], env=env,
                                 stdout=subprocess.PIPE, text=True)
        # Wait for a first commit of this run, then kill after a random delay.
        line = child.stdout.readline()
        assert line.startswith("committed"), line
        time.sleep(rng.uniform(0.0, 0.3))
        child.kill()
        child.wait()
        child.stdout.close()
        with DatasetReader(path, expected_spec=spec) as reader:
            assert reader.n_episodes > committed
            committed = reader.n_episodes
    assert_synthetic_intact(path, spec, lengths[:committed])


# Bad inputs ---------------------------------------------------------------------------------

def test_every_bad_input_names_the_file(tmp_path):
    good = tmp_path / "good.h5"
    make_synthetic_dataset(good, ONE_ARM, 2, 6)
    cases = {}

    cases["no such file"] = tmp_path / "absent.h5"
    text = tmp_path / "notes.h5"
    text.write_text("not hdf5 at all\n" * 10)
    cases["not an HDF5 file"] = text
    empty = tmp_path / "empty.h5"
    empty.write_bytes(b"")
    cases["not an HDF5 file "] = empty
    truncated = tmp_path / "truncated.h5"
    truncated.write_bytes(good.read_bytes()[: os.path.getsize(good) // 2])
    cases["truncated"] = truncated
    foreign = tmp_path / "robomimic.h5"
    with h5py.File(foreign, "w") as h5:
        h5.create_dataset("data/demo_0/actions", data=np.zeros((3, 7)))
    cases["foreign"] = foreign
    no_data = tmp_path / "other.h5"
    with h5py.File(no_data, "w") as h5:
        h5.create_dataset("x", data=[1, 2])
    cases["not a dipcom_drake.dataset file"] = no_data
    for name, edit in {
        "version": lambda h5: h5.attrs.__setitem__("format_version", 99),
        "missing key 'obs/r1.wrench'": lambda h5: h5.__delitem__("data/demo_1/obs/r1.wrench"),
        "shape": lambda h5: (h5.__delitem__("data/demo_0/actions"),
                             h5.create_dataset("data/demo_0/actions", data=np.zeros((6, 15)))),
        "missing attributes": lambda h5: h5["data/demo_0"].attrs.__delitem__("success"),
        "unexpected entry": lambda h5: h5.create_group("data/_tmp_demo"),
    }.items():
        edited = tmp_path / f"edited_{len(cases)}.h5"
        edited.write_bytes(good.read_bytes())
        with h5py.File(edited, "r+") as h5:
            edit(h5)
        cases[name] = edited
    for expected, path in cases.items():
        with pytest.raises(DatasetError, match=expected.strip()) as error:
            DatasetReader(path)
        assert str(path) in str(error.value), expected
        assert isinstance(error.value, ValueError)

    # a dataset for another task or with other dims
    for other, expected in ((dataclasses.replace(ONE_ARM, task="eraser"), "task"),
                            (dataclasses.replace(ONE_ARM, arms=("r1", "r2")), "arms"),
                            (dataclasses.replace(ONE_ARM, image_shape=(48, 64)), "image_shape")):
        with pytest.raises(DatasetError, match=expected) as error:
            DatasetReader(good, expected_spec=other)
        assert str(good) in str(error.value)
    with pytest.raises(DatasetError, match="dipcom_drake.dataset") as error:
        DatasetWriter(foreign, ONE_ARM, mode="a")
    assert str(foreign) in str(error.value)


def test_writer_refuses_paths_it_cannot_write(tmp_path):
    a_file = tmp_path / "file.txt"
    a_file.write_text("x")
    for path, expected in ((a_file / "data.h5", "not a folder"),
                           (tmp_path / "missing" / "data.h5", "does not exist"),
                           (tmp_path, "is a directory")):
        with pytest.raises(DatasetError, match=expected) as error:
            DatasetWriter(path, ONE_ARM)
        assert str(path) in str(error.value)
    if os.geteuid() != 0:  # root writes anywhere
        locked = tmp_path / "locked"
        locked.mkdir()
        locked.chmod(0o500)
        try:
            with pytest.raises(DatasetError, match="not writable"):
                DatasetWriter(locked / "data.h5", ONE_ARM)
        finally:
            locked.chmod(0o700)


# Sampler ----------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def small_dataset(tmp_path_factory):
    path = tmp_path_factory.mktemp("sampler") / "grinding.h5"
    make_synthetic_dataset(path, ONE_ARM, 3, [5, 4, 6], seed=3, failed=[1])
    return path


def test_sampler_windows_and_padding_at_both_edges(small_dataset):
    dataset = WindowDataset(small_dataset, To=3, Tp=4)
    assert dataset.episode_ids == [0, 2] and len(dataset) == 5 + 6
    with DatasetReader(small_dataset) as reader:
        lowdim = {k: reader.load_lowdim(k) for k in (0, 2)}
        frames = {k: reader.frames(k, "wrist_r1") for k in (0, 2)}
    expected = {  # sample index: (episode, t, observation steps, action steps, pad)
        0: (0, 0, [0, 0, 0], [0, 1, 2, 3], [0, 0, 0, 0]),
        1: (0, 1, [0, 0, 1], [1, 2, 3, 4], [0, 0, 0, 0]),
        2: (0, 2, [0, 1, 2], [2, 3, 4, 4], [0, 0, 0, 1]),
        4: (0, 4, [2, 3, 4], [4, 4, 4, 4], [0, 1, 1, 1]),
        5: (2, 0, [0, 0, 0], [0, 1, 2, 3], [0, 0, 0, 0]),
        10: (2, 5, [3, 4, 5], [5, 5, 5, 5], [0, 1, 1, 1]),
    }
    for index, (k, t, obs_steps, action_steps, pad) in expected.items():
        sample = dataset[index]
        assert dataset.locate(index) == (k, t)
        assert int(sample["episode_index"]) == k and int(sample["frame_index"]) == t
        assert sample["action_is_pad"].dtype == torch.bool
        assert sample["action_is_pad"].tolist() == [bool(p) for p in pad]
        prev_steps = np.maximum(np.array(obs_steps) - 1, 0)  # the action commanded before
        for key, source, steps in (("observation.state", "observation.state", obs_steps),
                                   ("observation.wrench", "observation.wrench", obs_steps),
                                   ("action", "action", action_steps),
                                   ("observation.prev_action", "action", prev_steps)):
            assert sample[key].dtype == torch.float32
            np.testing.assert_array_equal(sample[key].numpy(),
                                          lowdim[k][source][steps].astype(np.float32), err_msg=key)
        images = sample["observation.images.wrist_r1"]
        assert images.shape == (3, 3, 24, 32) and images.dtype == torch.float32
        np.testing.assert_array_equal(
            images.numpy(), frames[k][obs_steps].transpose(0, 3, 1, 2).astype(np.float32) / 255)
    assert sample["observation.state"].shape == (3, 10) and sample["action"].shape == (4, 16)
    assert dataset[-1]["frame_index"] == 5
    with pytest.raises(IndexError):
        dataset[11]


@pytest.mark.parametrize("in_memory", [True, False])
def test_get_batch_equals_collated_samples(small_dataset, in_memory):
    """One gather over the in-memory frames gives what per-sample reads + the DataLoader's
    collation give (images as uint8 there, float / 255 here), padding and edges included."""
    dataset = WindowDataset(small_dataset, To=3, Tp=4, in_memory=in_memory, image_size=(20, 28))
    indices = [10, 0, 4, 5, 2, 2, 7]
    batch = dataset.get_batch(indices)
    reference = torch.utils.data.default_collate([dataset[i] for i in indices])
    assert set(batch) == set(reference)
    for key, value in reference.items():
        got = batch[key]
        if key.startswith("observation.images."):
            assert got.dtype == (torch.uint8 if in_memory else torch.float32)
            got = got.float() / 255.0 if in_memory else got
            assert got.shape == (7, 3, 3, 20, 28)
        else:
            assert got.dtype == value.dtype, key
        torch.testing.assert_close(got, value, atol=0, rtol=0, msg=key)
    with pytest.raises(IndexError):
        dataset.get_batch([0, len(dataset)])
    if in_memory:
        with pytest.raises(TypeError, match="in_memory"):
            pickle.dumps(dataset)


def test_sampler_selection_resize_and_workers(small_dataset):
    assert WindowDataset(small_dataset, include_failed=True).episode_ids == [0, 1, 2]
    assert WindowDataset(small_dataset, episodes=[1, 2]).episode_ids == [2]
    with pytest.raises(DatasetError, match="no episodes \\[7\\]"):
        WindowDataset(small_dataset, episodes=[7])
    resized = WindowDataset(small_dataset, To=2, Tp=3, image_size=(12, 16))
    sample = resized[3]
    assert sample["observation.images.wrist_r1"].shape == (2, 3, 12, 16)
    assert 0 <= sample["observation.images.wrist_r1"].min() <= sample[
        "observation.images.wrist_r1"].max() <= 1
    resized[0]  # the parent opens its own handle; forked workers must open theirs
    batches = {}
    for workers in (0, 2):
        loader = torch.utils.data.DataLoader(resized, batch_size=4, num_workers=workers,
                                             multiprocessing_context="fork" if workers else None)
        batches[workers] = list(loader)
    assert len(batches[0]) == len(batches[2]) == 3
    for a, b in zip(batches[0], batches[2]):
        assert a.keys() == b.keys()
        for key in a:
            assert torch.equal(a[key], b[key]), key


# Statistics ---------------------------------------------------------------------------------

def test_stats_values_and_caching(tmp_path, monkeypatch):
    path = tmp_path / "grinding.h5"
    make_synthetic_dataset(path, ONE_ARM, 3, [5, 7, 6], failed=[1])
    with DatasetReader(path) as reader:
        lowdim = [reader.load_lowdim(k) for k in (0, 2)]
    computed = stats.compute_stats(path)
    for key in ("observation.state", "observation.wrench", "action"):
        x = np.concatenate([d[key] for d in lowdim])
        np.testing.assert_allclose(computed[key]["mean"], x.mean(0), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(computed[key]["std"], x.std(0), rtol=1e-9, atol=1e-12)
        np.testing.assert_array_equal(computed[key]["min"], x.min(0))
        np.testing.assert_array_equal(computed[key]["max"], x.max(0))
    assert computed["action"]["mean"].shape == (16,)
    # A training split's statistics: its episodes only (the validation episode left out).
    train_only = stats.compute_stats(path, episodes=[0])
    np.testing.assert_array_equal(train_only["action"]["max"], lowdim[0]["action"].max(0))
    np.testing.assert_allclose(train_only["action"]["mean"], lowdim[0]["action"].mean(0),
                               rtol=1e-12, atol=1e-12)

    loaded = stats.load_or_compute_stats(path)
    cache = stats.stats_path(path)
    assert os.path.exists(cache)
    assert json.load(open(cache))["dataset_hash"] == stats.dataset_hash(path)
    for key in computed:
        for name in stats.STAT_NAMES:
            np.testing.assert_array_equal(loaded[key][name], computed[key][name])

    def no_recompute(*args, **kwargs):
        raise AssertionError("recomputed")

    monkeypatch.setattr(stats, "compute_stats", no_recompute)
    stats.load_or_compute_stats(path)  # cache hit on the fingerprint
    os.utime(path, ns=(1, 1))
    stats.load_or_compute_stats(path)  # fingerprint changed, content hash the same
    monkeypatch.undo()

    old_hash = stats.dataset_hash(path)
    with DatasetWriter(path, ONE_ARM, mode="a") as writer:
        writer.write_episode(*synthetic_episode(ONE_ARM, 8, 0, 3))
    assert stats.dataset_hash(path) != old_hash
    updated = stats.load_or_compute_stats(path)
    assert not np.array_equal(updated["action"]["mean"], computed["action"]["mean"])
    assert json.load(open(cache))["dataset_hash"] == stats.dataset_hash(path)
    with_failed = stats.load_or_compute_stats(path, include_failed=True)
    assert json.load(open(cache))["include_failed"] is True
    assert not np.array_equal(with_failed["action"]["mean"], updated["action"]["mean"])


def test_content_hash_is_the_same_for_the_same_episodes_written_again(tmp_path):
    """A recollection (in one go, or resumed after an interruption) gives the same content
    hash, whatever the file's layout and HDF5's object times; one changed value changes it."""
    episodes = [synthetic_episode(ONE_ARM, 6 + k, 0, k) for k in range(3)]
    one_go, resumed = tmp_path / "one_go.h5", tmp_path / "resumed.h5"
    with DatasetWriter(one_go, ONE_ARM) as writer:
        for episode, attrs in episodes:
            writer.write_episode(episode, attrs)
    time.sleep(1.1)  # HDF5 records object times in seconds
    with DatasetWriter(resumed, ONE_ARM) as writer:
        writer.write_episode(*episodes[0])
    with DatasetWriter(resumed, ONE_ARM, mode="a") as writer:
        for episode, attrs in episodes[1:]:
            writer.write_episode(episode, attrs)
    digest = stats.content_hash(one_go)
    assert len(digest) == 32 and stats.content_hash(resumed) == digest
    with h5py.File(resumed, "r+") as f:
        f["data/demo_2/actions"][0, 0] += 1e-9
    assert stats.content_hash(resumed) != digest
    with h5py.File(one_go, "r+") as f:
        f["data/demo_1"].attrs["seed"] = 99
    assert stats.content_hash(one_go) != digest
    with pytest.raises(DatasetError, match="not_there.h5"):
        stats.content_hash(tmp_path / "not_there.h5")


# CLI ----------------------------------------------------------------------------------------------

def test_cli_info_plot_and_replay_hook(tmp_path, capsys, small_dataset):
    assert dataset_cli.main(["info", str(small_dataset)]) == 0
    out = capsys.readouterr().out
    assert "episodes  3 (2 successful, 1 failed)   steps 15 (0.5 s)" in out
    assert "observation.state 10   observation.wrench 6   action 16" in out
    assert "flags     failed_task: 1" in out and "r1.stiffness.rz" in out
    assert dataset_cli.main(["info", str(small_dataset), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["styles"] == {"0": 1, "1": 1, "2": 1} and summary["steps"] == 15
    assert summary["statistics"]["action"]["r1.pose.x"]["min"] > 0

    contact = tmp_path / "contact.h5"
    make_synthetic_dataset(contact, TWO_ARMS, 3, [8, 10, 9], contact_force=True)
    out_dir = tmp_path / "plots"
    assert dataset_cli.main(["plot", str(contact), "--out", str(out_dir)]) == 0
    written = sorted(os.listdir(out_dir))
    assert written == ["contact_force.png", "contact_frames_front.png",
                       "contact_frames_wrist_r1.png"]
    assert all((out_dir / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for name in written)
    from dipcom_drake.data import figures
    with DatasetReader(contact) as reader:
        assert figures.normal_force(reader, 0, "r2")[1] == "contact_normal_force"
        force, source = figures.normal_force(reader, 0, "r2", prefer_contact=False)
        wrench = reader.load_episode(0)["obs"]["r2.wrench"]
        np.testing.assert_array_equal(force, np.abs(wrench[:, 2]))

    capsys.readouterr()
    assert dataset_cli.main(["info", str(tmp_path / "absent.h5")]) == 2
    assert "absent.h5: no such file" in capsys.readouterr().err
    if importlib.util.find_spec("dipcom_drake.replay") is None:
        assert dataset_cli.main(["replay", str(small_dataset), "--episode", "0"]) == 3
        assert "dipcom_drake.replay" in capsys.readouterr().err
    assert dataset_cli.main(["replay", str(small_dataset), "--episode", "9"]) == 2


def test_cli_runs_as_a_module_without_pydrake(small_dataset):
    env = {**os.environ, "PYTHONPATH": REPO}
    code = ("import sys, runpy; sys.argv = ['dataset', 'info', sys.argv[1]]; "
            "import dipcom_drake.data, dipcom_drake.data.sampler, dipcom_drake.data.stats, "
            "dipcom_drake.data.figures, dipcom_drake.data.throughput; "
            "assert not any(m.startswith('pydrake') for m in sys.modules), 'pydrake imported'; "
            "runpy.run_module('dipcom_drake.dataset', run_name='__main__')")
    result = subprocess.run([sys.executable, "-c", code, str(small_dataset)], env=env,
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert "task      grinding" in result.stdout
    help_text = subprocess.run([sys.executable, "-m", "dipcom_drake.dataset", "plot", "--help"],
                               env=env, capture_output=True, text=True, cwd=REPO).stdout
    assert "--force-axis" in help_text and "--out" in help_text

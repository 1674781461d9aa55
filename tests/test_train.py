"""Tests of the training CLI (python -m dipcom_drake.train) on a tiny synthetic HDF5 dataset."""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("dipcom_drake.data.sampler", reason="dipcom_drake.data (sampler, writer) not available")

from dipcom_drake import train  # noqa: E402
from dipcom_drake.cli_checks import UsageError  # noqa: E402
from dipcom_drake.data.schema import DatasetSpec  # noqa: E402
from dipcom_drake.data.synthetic import make_synthetic_dataset  # noqa: E402
from dipcom_drake.policies import CheckpointMismatchError, load_policy  # noqa: E402
from dipcom_drake.policies.checkpoint import read_tensors  # noqa: E402


@pytest.fixture(autouse=True)
def one_thread():
    """Tiny models run best on one thread, and do not stall when other jobs share the cores."""
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    spec = DatasetSpec(task="test_task", arms=("r1",), cameras=("wrist",), image_shape=(32, 32))
    path = tmp_path_factory.mktemp("data") / "tiny.h5"
    return make_synthetic_dataset(path, spec, n_episodes=3, T=20, seed=0)


def _rows(out):
    with open(out / "loss.csv", newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize("policy", ["dipcom", "compact"])
def test_train_cli_writes_checkpoints_and_resumes(policy, dataset, tmp_path, capsys):
    out = tmp_path / "run"
    common = ["--policy", policy, "--dataset", str(dataset), "--out", str(out), "--preset", "tiny",
              "--batch", "4", "--save-every", "3", "--log-every", "2", "--val-batches", "2",
              "--device", "cpu", "--seed", "1", "--no-progress", "--threads", "1"]
    assert train.main(common + ["--steps", "6"]) == 0
    # Without the bar, one line per checkpoint says where training stands.
    lines = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("step ")]
    assert [ln.split(":")[0] for ln in lines] == ["step 3/6", "step 6/6"]
    assert "val loss" in lines[1] and lines[1].endswith(str(out / "checkpoints" / "step_000006"))
    assert os.readlink(out / "last") == os.path.join("checkpoints", "step_000006")
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["step_000003", "step_000006"]
    assert not (out / "checkpoints" / "step_000003" / "train_state").exists()  # only the newest keeps it
    assert (out / "last" / "train_state" / "optimizer.safetensors").is_file()
    assert (out / "loss.png").stat().st_size > 1000
    rows = _rows(out)
    assert [int(r["step"]) for r in rows] == [2, 3, 4, 6]
    assert all(float(r["train_loss"]) > 0 for r in rows)
    assert rows[1]["val_loss"] and rows[3]["val_loss"]  # validation at each checkpoint
    meta = json.loads((out / "last" / "train_meta.json").read_text())
    assert meta["step"] == 6 and meta["seed"] == 1 and meta["task"] == "test_task"
    assert meta["train_episodes"] == [0, 1] and meta["val_episodes"] == [2]
    assert len(meta["dataset_hash"]) == 32 and "torch" in meta["versions"]
    assert len(meta["dataset_content_hash"]) == 32 and meta["dataset_content_hash"] != meta["dataset_hash"]
    # Outside the project the dataset keeps its absolute path; inside it, a project-relative one.
    assert meta["dataset"] == str(Path(dataset).resolve())

    # --resume continues the step count, the optimizer state and the loss curve.
    assert train.main(common + ["--steps", "9", "--resume"]) == 0
    assert os.readlink(out / "last") == os.path.join("checkpoints", "step_000009")
    assert json.loads((out / "last" / "train_meta.json").read_text())["step"] == 9
    state = json.loads((out / "last" / "train_state" / "state.json").read_text())
    assert state["step"] == 9 and state["scheduler"]["last_epoch"] == 9
    opt = read_tensors(out / "last" / "train_state" / "optimizer.safetensors")
    assert float(opt["state.0.step"]) == 9.0
    assert [int(r["step"]) for r in _rows(out)] == [2, 3, 4, 6, 8, 9]

    # The checkpoint loads for its task and refuses another.
    p = load_policy(out / "last", expected_task="test_task")
    obs = {"observation.images.wrist": torch.rand(1, 2, 3, 32, 32),
           "observation.state": torch.zeros(1, 2, 10), "observation.wrench": torch.zeros(1, 2, 6)}
    assert p.predict_action_chunk(obs).shape == (1, 8, 16)
    with pytest.raises(CheckpointMismatchError, match="spec.task"):
        load_policy(out / "last", expected_task="grinding")


def test_resume_without_checkpoint_fails_clearly(dataset, tmp_path, capsys):
    assert train.main(["--policy", "dipcom", "--dataset", str(dataset), "--out",
                       str(tmp_path / "none"), "--preset", "tiny", "--resume",
                       "--no-progress"]) == 2
    assert "no checkpoint" in capsys.readouterr().err


def test_too_many_validation_episodes(dataset, tmp_path, capsys):
    assert train.main(["--policy", "compact", "--dataset", str(dataset), "--out",
                       str(tmp_path / "x"), "--preset", "tiny", "--val-episodes", "3",
                       "--no-progress"]) == 2
    assert "val-episodes" in capsys.readouterr().err


def test_failed_episodes_are_left_out_unless_included(tmp_path):
    spec = DatasetSpec(task="test_task", arms=("r1",), cameras=("wrist",), image_shape=(32, 32))
    path = make_synthetic_dataset(tmp_path / "flagged.h5", spec, n_episodes=4, T=20, seed=0,
                                  failed=[1])
    common = ["--policy", "compact", "--dataset", str(path), "--preset", "tiny", "--batch", "4",
              "--steps", "1", "--save-every", "1", "--device", "cpu", "--no-progress",
              "--threads", "1"]
    assert train.main(common + ["--out", str(tmp_path / "a")]) == 0
    meta = json.loads((tmp_path / "a" / "last" / "train_meta.json").read_text())
    assert meta["train_episodes"] == [0, 2] and meta["val_episodes"] == [3]
    assert meta["include_failed"] is False
    assert train.main(common + ["--out", str(tmp_path / "b"), "--include-failed"]) == 0
    meta = json.loads((tmp_path / "b" / "last" / "train_meta.json").read_text())
    assert meta["train_episodes"] == [0, 1, 2] and meta["include_failed"] is True


def test_init_from_another_task_only_when_asked(dataset, tmp_path, capsys):
    """A checkpoint of another task with the same arms, cameras and shapes fine-tunes on this
    task with --init-other-task (its weights copied, the new checkpoint names the dataset's
    task); without the flag it is refused, and a different spec is refused either way."""
    other = DatasetSpec(task="other_task", arms=("r1",), cameras=("wrist",), image_shape=(32, 32))
    source_data = make_synthetic_dataset(tmp_path / "other.h5", other, n_episodes=3, T=20, seed=1)
    common = ["--policy", "compact", "--preset", "tiny", "--batch", "4", "--val-batches", "1",
              "--device", "cpu", "--no-progress", "--threads", "1"]
    assert train.main(common + ["--dataset", str(source_data), "--out", str(tmp_path / "src"),
                                "--steps", "2"]) == 0
    source = tmp_path / "src" / "last"
    here = common + ["--dataset", str(dataset), "--steps", "1", "--init-from", str(source)]
    capsys.readouterr()
    assert train.main(here + ["--out", str(tmp_path / "refused")]) == 2
    err = capsys.readouterr().err
    assert "spec.task" in err and "'other_task'" in err and "--init-other-task" in err
    # One step at a negligible learning rate: the weights are the source's.
    assert train.main(here + ["--out", str(tmp_path / "ft"), "--init-other-task",
                              "--lr", "1e-12"]) == 0
    tuned, base = load_policy(tmp_path / "ft" / "last"), load_policy(source)
    assert tuned.spec.task == "test_task" and base.spec.task == "other_task"
    for (name, a), (_, b) in zip(tuned.state_dict().items(), base.state_dict().items()):
        if "normalizer" not in name:
            torch.testing.assert_close(a, b, atol=1e-6, rtol=0, msg=name)
    meta = json.loads((tmp_path / "ft" / "last" / "train_meta.json").read_text())
    assert meta["init_from"]["task"] == "other_task" and meta["init_from"]["step"] == 2
    # The flag does not loosen the rest of the spec, and it needs --init-from.
    two_cams = DatasetSpec(task="cams", arms=("r1",), cameras=("wrist", "front"), image_shape=(32, 32))
    cams = make_synthetic_dataset(tmp_path / "cams.h5", two_cams, n_episodes=3, T=20, seed=2)
    capsys.readouterr()
    assert train.main(common + ["--dataset", str(cams), "--steps", "1", "--init-from", str(source),
                                "--init-other-task", "--out", str(tmp_path / "c")]) == 2
    assert "spec.cameras" in capsys.readouterr().err
    assert train.main(common + ["--dataset", str(dataset), "--steps", "1", "--init-other-task",
                                "--out", str(tmp_path / "d")]) == 2
    assert "--init-other-task goes with --init-from" in capsys.readouterr().err

def test_every_flag_is_documented():
    parser = train.build_parser()
    for action in parser._actions:
        if action.option_strings and action.dest != "help":
            assert action.help, f"{action.option_strings} has no help text"
    text = parser.format_help()
    for flag in ("--policy", "--dataset", "--out", "--preset", "--steps", "--batch", "--device",
                 "--resume", "--seed", "--val-episodes", "--num-workers", "--lr", "--bf16"):
        assert flag in text


def test_lr_schedule():
    f = [train.lr_factor(s, warmup=10, total=110) for s in range(111)]
    assert f[0] == pytest.approx(0.1) and f[9] == pytest.approx(1.0)
    assert f[10] == pytest.approx(1.0) and f[60] == pytest.approx(0.5) and f[110] == pytest.approx(0.0)
    assert all(a >= b for a, b in zip(f[10:], f[11:]))


# ---------------------------------------------------------------------------------------------
# Offline check (python -m dipcom_drake.offline)


def test_offline_action_errors_by_hand():
    from dipcom_drake.offline import action_errors
    from dipcom_drake.policies.rotation import matrix_to_rotation_6d

    def action(x, yaw_deg, grip, kz):
        c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
        R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
        return np.concatenate([[x, 0.2, 0.1], matrix_to_rotation_6d(R), [grip], [300, 300, kz],
                               [100, 100, 100]])

    demo = np.stack([action(0.5, 0.0, 0.02, 300.0), action(0.5, 5.0, 0.02, 300.0)])
    pred = np.stack([action(0.503, 10.0, 0.025, 800.0), action(0.5, 5.0, 0.02, 300.0)])
    e = action_errors(pred, demo)
    np.testing.assert_allclose(e["position_mm"], [3.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(e["rotation_deg"], [10.0, 0.0], atol=1e-5)
    np.testing.assert_allclose(e["gripper_mm"], [5.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(e["stiffness_translation"], [500.0 / 3, 0.0], atol=1e-9)
    np.testing.assert_allclose(e["stiffness_rotation"], [0.0, 0.0], atol=1e-9)


def test_offline_step_sizes_by_hand():
    """Consecutive executed targets of one query: a fragmented chunk (a 30 mm jump every 4
    steps) shows in the p95; steps across two queries are left out."""
    from dipcom_drake.offline import step_sizes

    steps = np.arange(16)
    a = np.zeros((16, 16))
    a[:, 0] = 0.001 * steps  # 1 mm a step along x
    a[4:, 0] += 0.030  # a 30 mm jump between steps 3 and 4 (same query when replan = 8)
    a[8:, 1] += 0.5  # a jump between queries (steps 7 -> 8): not counted
    d = step_sizes(steps, a, replan=8)
    assert d.shape == (14,)  # 15 consecutive pairs minus the one across queries
    np.testing.assert_allclose(np.sort(d), [1.0] * 13 + [31.0], atol=1e-9)
    # two arms: each arm's steps, stacked
    two = np.concatenate([a, 2 * a], axis=1)
    np.testing.assert_allclose(np.sort(step_sizes(steps, two, replan=8))[-2:], [31.0, 62.0], atol=1e-9)


def test_offline_check_of_a_trained_checkpoint(dataset, tmp_path):
    from dipcom_drake import offline

    out = tmp_path / "run"
    assert train.main(["--policy", "dipcom", "--dataset", str(dataset), "--out", str(out),
                       "--preset", "tiny", "--batch", "4", "--steps", "4", "--device", "cpu",
                       "--no-progress", "--threads", "1"]) == 0
    report = offline.evaluate_offline(out / "last", dataset, out=tmp_path / "offline", progress=False)
    assert report["episodes"] == [2]  # the checkpoint's validation episode
    assert report["errors"]["position_mm"]["n"] == 20  # every step of the 20-step episode
    assert all(np.isfinite(e["mean"]) for e in report["errors"].values())
    assert (tmp_path / "offline" / "offline.png").stat().st_size > 10_000
    assert "position [mm]" in (tmp_path / "offline" / "offline.md").read_text()
    assert report["step_size"]["predicted_mm"]["n"] == report["step_size"]["demonstrated_mm"]["n"] > 0

    # A stand-in policy that returns the demonstrated actions has zero error everywhere.
    from dipcom_drake.data.sampler import WindowDataset

    data = WindowDataset(dataset, To=2, Tp=8, episodes=[2], in_memory=True)
    actions = data._flat["action"]

    class Oracle:
        name = "oracle"

        def predict_action_chunk(self, obs, **kwargs):
            rows = [int(np.argmin(np.abs(data._flat["observation.state"] - s[-1].numpy()).sum(1)))
                    for s in obs["observation.state"]]
            idx = np.minimum(np.array(rows)[:, None] + np.arange(8), len(actions) - 1)
            return torch.from_numpy(actions[idx])

    _, pred, demo = offline.executed_predictions(Oracle(), data, 0, replan=4)
    assert pred.shape == (20, 16)
    errors = offline.action_errors(pred, demo)
    assert max(float(v.max()) for v in errors.values()) < 1e-3
    with pytest.raises(UsageError, match="task"):
        other = make_synthetic_dataset(tmp_path / "other.h5", DatasetSpec(
            task="grinding", arms=("r1",), cameras=("wrist",), image_shape=(32, 32)), 1, 10)
        offline.evaluate_offline(out / "last", other, episodes=[0], progress=False)

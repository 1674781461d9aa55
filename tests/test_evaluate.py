"""Evaluate CLI: a tiny checkpoint on 2 short peg rollouts writes every file; bad input fails
before any simulation."""

import csv
import json

import numpy as np
import pytest

from dipcom_drake import evaluate
from dipcom_drake.results import paper_table
from dipcom_drake.scenario_load import load_scenario

IMAGE_SHAPE = (32, 32)  # the tiny policy's resolution: evaluate renders its camera at this size
CAMERA = "r1_wrist"


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory):
    """A tiny DIPCOM policy for peg (one 32x32 camera), trained 5 steps, saved to a directory."""
    import torch

    from dipcom_drake.data import DatasetSpec
    from dipcom_drake.data.sampler import WindowDataset
    from dipcom_drake.data.stats import load_or_compute_stats
    from dipcom_drake.data.synthetic import make_synthetic_dataset
    from dipcom_drake.policies import make_policy
    from dipcom_drake.policies.config import PolicySpec

    tmp = tmp_path_factory.mktemp("tiny_policy")
    arms = tuple(load_scenario("peg").active_arms)
    path = tmp / "peg.h5"
    make_synthetic_dataset(path, DatasetSpec(task="peg", arms=arms, cameras=(CAMERA,),
                                             image_shape=IMAGE_SHAPE), n_episodes=2, T=24, seed=0)
    n = len(arms)
    spec = PolicySpec(task="peg", arms=arms, cameras=(CAMERA,), image_shape=(3, *IMAGE_SHAPE),
                      state_dim=10 * n, wrench_dim=6 * n, action_dim=16 * n, To=2, Tp=8)
    torch.manual_seed(0)
    policy = make_policy("dipcom", spec, preset="tiny", stats=load_or_compute_stats(path))
    loader = torch.utils.data.DataLoader(WindowDataset(path, To=2, Tp=8), batch_size=8,
                                         shuffle=True)
    optimizer = torch.optim.AdamW(policy.parameters(), lr=1e-3)
    for _, batch in zip(range(5), loader):
        loss, _ = policy.compute_loss(batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    return policy.eval().save(tmp / "peg_tiny")


def test_evaluate_two_rollouts_writes_every_file(tiny_checkpoint, tmp_path):
    out = tmp_path / "eval"
    code = evaluate.main(["--task", "peg", "--policies", str(tiny_checkpoint), "--demos",
                          "--rollouts", "2", "--duration", "1", "--workers", "1",
                          "--video-camera", CAMERA, "--out", str(out), "--no-progress"])
    assert code == 0
    for name in ("results.json", "results.csv", "results.md", "force_profile.png", "forces.npz",
                 "scenario.yaml", "rollout.html", "videos/peg_tiny.mp4", "videos/scripted.mp4"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name

    results = json.loads((out / "results.json").read_text())
    for key in ("task", "primary_metric", "rollouts", "seed", "duration_s", "command", "machine",
                "policies", "paper", "files"):
        assert key in results, key
    assert results["task"] == "peg" and results["rollouts"] == 2
    assert results["command"].startswith("python -m dipcom_drake.evaluate --task peg")
    assert list(results["policies"]) == ["scripted", "peg_tiny"]
    tiny = results["policies"]["peg_tiny"]
    assert tiny["family"] == "dipcom" and tiny["paper"] == {"success": 100.0}
    summary = tiny["summary"]
    for key in ("metrics", "success_rate_percent", "force", "controller_events",
                "median_policy_latency_ms", "real_time_factor"):
        assert key in summary, key
    assert summary["rollouts"] == 2 and summary["success_rate_percent"] in (0.0, 50.0, 100.0)
    assert summary["median_policy_latency_ms"] > 0  # the policy was really queried
    assert "r1.contact_normal_force" in summary["force"]
    assert [r["seed"] for r in tiny["rollouts"]] == [results["seed"], results["seed"] + 1]
    assert results["policies"]["scripted"]["summary"]["median_policy_latency_ms"] is None

    with open(out / "results.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 4 and {r["policy"] for r in rows} == {"scripted", "peg_tiny"}
    forces = np.load(out / "forces.npz")
    assert forces["peg_tiny/0/r1.contact_normal_force"].shape == (30,)  # 1 s at 30 Hz
    # Tool paths: both arms' tcp paths of every rollout, their spread across the 2 rollouts.
    paths = np.load(out / "paths.npz")
    assert paths["scripted/1/r2"].shape == (30, 3)
    from dipcom_drake.toolpaths import path_spread

    spread = results["policies"]["scripted"]["summary"]["paths"]["spread_mm"]
    assert spread["r1"] == pytest.approx(
        1000 * path_spread([paths["scripted/0/r1"], paths["scripted/1/r1"]]), rel=1e-5)
    assert spread["r1"] > 0  # two seeds start from different randomized poses
    assert (out / "paths.png").stat().st_size > 10_000

    md = (out / "results.md").read_text()
    # The protocol: the default seeds are the selection split's, with intervals in the report.
    assert results["seed"] == 2000 and results["split"] == "selection 2000-2001"
    assert summary["success_ci95_percent"] is not None
    assert "## Intervals" in md and "Wilson 95 %" in md
    assert results["diversity"]["peg_tiny"].keys() == {"r1", "r2"}
    assert "| Method | n | success rate | paper: success rate |" in md
    assert "| peg_tiny (DIPCOM) | 2 |" in md and "| 100.0% |" in md
    assert "Demonstrations (scripted)" in md and "median latency" in md
    assert "## Tool paths" in md and "path spread [mm]" in md
    assert results["command"] in md and "Drake 1.51.1" in md
    # Provenance: the report names the checkpoint file and its hash.
    from dipcom_drake.policy_runner import checkpoint_hash
    assert tiny["checkpoint_sha256"] == checkpoint_hash(tiny_checkpoint)
    assert results["policies"]["scripted"]["checkpoint_sha256"] is None
    assert f"sha256 `{tiny['checkpoint_sha256']}`" in md


def test_faults_run_next_to_the_clean_condition_on_the_same_seeds(tiny_checkpoint, tmp_path):
    out = tmp_path / "eval"
    code = evaluate.main(["--task", "peg", "--policies", str(tiny_checkpoint), "--rollouts", "1",
                          "--duration", "0.5", "--faults", "noise=2,bias=5,drop=0.1,delay=0.1",
                          "--no-video", "--no-html", "--out", str(out), "--no-progress"])
    assert code == 0
    results = json.loads((out / "results.json").read_text())
    assert list(results["policies"]) == ["peg_tiny", "peg_tiny@faults1"]
    clean, faulted = results["policies"]["peg_tiny"], results["policies"]["peg_tiny@faults1"]
    assert clean["faults"] is None and faulted["faults"] == "noise=2,bias=5,drop=0.1,delay=0.1"
    assert [r["seed"] for r in clean["rollouts"]] == [r["seed"] for r in faulted["rollouts"]]
    # The faulted wrench really differs: the bias shifts the recorded force of the policy's
    # input, so the two rollouts do not coincide.
    assert clean["rollouts"][0]["metrics"] != faulted["rollouts"][0]["metrics"] or \
        clean["summary"]["force"] != faulted["summary"]["force"]
    md = (out / "results.md").read_text()
    assert "## Under faults" in md
    assert "| peg_tiny (DIPCOM) | `noise=2,bias=5,drop=0.1,delay=0.1` |" in md


def test_without_a_progress_bar_each_finished_rollout_prints_a_line(tiny_checkpoint, tmp_path, capsys):
    code = evaluate.main(["--task", "peg", "--policies", f"scripted,{tiny_checkpoint}", "--rollouts", "1",
                          "--duration", "0.5", "--no-video", "--no-html", "--out", str(tmp_path / "eval"),
                          "--no-progress"])
    assert code == 0
    lines = [l for l in capsys.readouterr().err.splitlines() if l.startswith("rollout ")]
    assert [l.split(":")[0] for l in lines] == ["rollout 1/2", "rollout 2/2"]
    assert sorted(l.split(": ")[1].split(" #")[0] for l in lines) == ["peg_tiny", "scripted"]
    assert all("success=" in l for l in lines)


def test_a_named_deployment_mode_runs_beside_the_policy_as_trained(tiny_checkpoint, tmp_path):
    out = tmp_path / "eval"
    code = evaluate.main(["--task", "peg", "--policies",
                          f"{tiny_checkpoint},{tiny_checkpoint}:init_noise_scale=0,"
                          f"{tiny_checkpoint}:warm_start=0.5:best_of=2,"
                          f"{tiny_checkpoint}:max_approach_speed=0.02",
                          "--rollouts", "1", "--duration", "0.3", "--split", "test", "--no-video",
                          "--no-html", "--out", str(out), "--no-progress"])
    assert code == 0
    results = json.loads((out / "results.json").read_text())
    assert list(results["policies"]) == ["peg_tiny", "peg_tiny:init_noise_scale=0.0",
                                         "peg_tiny:warm_start=0.5:best_of=2",
                                         "peg_tiny:max_approach_speed=0.02"]
    assert results["seed"] == 5000 and results["split"] == "test 5000"
    zero = results["policies"]["peg_tiny:init_noise_scale=0.0"]
    assert zero["display"].endswith("deployed with init_noise_scale=0.0")
    ran = (out / results["files"]["scenarios"]["peg_tiny:init_noise_scale=0.0"]).read_text()
    assert "init_noise_scale: 0.0" in ran
    assert "init_noise_scale: 1.0" in (out / results["files"]["scenarios"]["peg_tiny"]).read_text()
    plan = (out / results["files"]["scenarios"]["peg_tiny:warm_start=0.5:best_of=2"]).read_text()
    assert "warm_start: 0.5" in plan and "best_of: 2" in plan
    assert "warm_start: 0.0" in ran and "best_of: 1" in ran
    # A safety-layer setting goes to the scenario's safety section, not the driver.
    import yaml
    slow = yaml.safe_load((out / results["files"]["scenarios"]["peg_tiny:max_approach_speed=0.02"]).read_text())
    assert slow["safety"]["max_approach_speed"] == 0.02 and "max_approach_speed" not in slow["driver"]
    assert yaml.safe_load(ran)["safety"]["max_approach_speed"] == float("inf")


@pytest.mark.parametrize("mode, message", [
    ("warm_start=2", "driver.warm_start must be in [0, 1)"),
    ("max_approach_speed=-1", "safety.max_approach_speed must be > 0"),
    ("best_of=0", "driver.best_of must be >= 1")])
def test_a_deployment_value_out_of_range_is_refused_before_any_rollout(mode, message, tiny_checkpoint,
                                                                        tmp_path, capsys):
    code = evaluate.main(["--task", "peg", "--policies", f"{tiny_checkpoint}:{mode}",
                          "--out", str(tmp_path / "eval"), "--no-progress"])
    assert code == 2
    err = capsys.readouterr().err
    assert message in err and "its deployment settings" in err
    assert not (tmp_path / "eval").exists()


@pytest.mark.parametrize("argv, message", [
    (["--task", "peg", "--policies", "nonsense"], "unknown policy 'nonsense'"),
    (["--task", "peg", "--policies", "/no/such/checkpoint"], "no such checkpoint directory"),
    (["--task", "peg", "--policies", "dipcom"], "no shipped checkpoint"),
    (["--task", "pegs"], "unknown task 'pegs'"),
    (["--task", "peg", "--all-tasks"], "exactly one of"),
    (["--task", "peg", "--policies", "scripted", "--faults", "nois=2"], "--faults 'nois=2'"),
    (["--task", "peg", "--policies", "scripted", "--no-clean"], "--no-clean needs"),
    (["--task", "peg", "--policies", "scripted", "--seed", "3", "--split", "test"], "give one"),
    (["--task", "peg", "--policies", "scripted", "--split", "test", "--rollouts", "1001"],
     "do not fit"),
    (["--task", "peg", "--policies", "scripted:init_noise_scale=0"], "learned policies only"),
    (["--task", "peg", "--policies", "dipcom:temperature=0"], "'temperature=0' is not KEY=VALUE"),
])
def test_bad_input_fails_fast_with_a_clear_message(argv, message, tmp_path, capsys, monkeypatch):
    import dipcom_drake.policy_runner as policy_runner

    # "no shipped checkpoint": every task ships one, so the shipped folder is an empty one here.
    (tmp_path / "no_policies").mkdir()
    monkeypatch.setattr(policy_runner, "SHIPPED_POLICIES_DIR", tmp_path / "no_policies")
    code = evaluate.main(argv + ["--out", str(tmp_path / "eval"), "--no-progress"])
    assert code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "eval").exists()  # refused before any rollout ran (no timing check:
    # a wall-clock bound fails on a loaded machine and says nothing a missing folder does not)


def test_checkpoint_of_another_task_is_refused(tiny_checkpoint, tmp_path, capsys):
    code = evaluate.main(["--task", "grinding", "--policies", str(tiny_checkpoint),
                          "--out", str(tmp_path / "eval")])
    assert code == 2
    err = capsys.readouterr().err
    assert "cannot run task 'grinding'" in err and "peg" in err
    assert not (tmp_path / "eval").exists()


def test_paper_table_of_every_task_lists_the_paper_numbers():
    def entry(label, family, **summary):
        base = {"rollouts": 3, "metrics": {}, "success_rate_percent": None}
        base.update(summary)
        return {"label": label, "family": family, "display": evaluate.DISPLAY_NAMES[family],
                "summary": base}

    grinding = paper_table("grinding", [
        entry("scripted", "scripted", metrics={"percent_fine": {"mean": 70.0, "sd": 5.0}}),
        entry("dipcom", "dipcom", metrics={"percent_fine": {"mean": 50.0, "sd": 10.0}}),
        entry("compact", "compact", metrics={"percent_fine": {"mean": 10.0, "sd": 1.0}})])
    assert "| Demonstrations (scripted) | 3 | 70.00% | 5.00% | 76.67% | 8.40% |" in grinding
    assert "| DIPCOM | 3 | 50.00% | 10.00% | 55.88% | 13.54% |" in grinding
    assert "| Comp-ACT | 3 | 10.00% | 1.00% | 9.96% | 1.39% |" in grinding
    eraser = paper_table("eraser", [entry("dipcom", "dipcom", success_rate_percent=50.0,
                                                   metrics={"percent_erased": {"mean": 70.0,
                                                                               "sd": 20.0}})])
    assert "| DIPCOM | 3 | 70.00% (20.00%) | 50.0% | 77.32% (19.48%) | 52.3% |" in eraser
    cuboid = paper_table("peg_cuboid", [entry("compact", "compact",
                                                       success_rate_percent=100.0)])
    assert "| Comp-ACT | 3 | 100.0% | 95.0% |" in cuboid


def test_checkpoint_hash_follows_the_files_that_make_the_policy(tiny_checkpoint, tmp_path):
    import shutil
    from dipcom_drake.policy_runner import checkpoint_hash
    copy = tmp_path / "copy"
    shutil.copytree(tiny_checkpoint, copy)
    assert checkpoint_hash(copy) == checkpoint_hash(tiny_checkpoint)
    assert len(checkpoint_hash(copy)) == 64
    (copy / "README.md").write_text("a card does not change the policy")
    assert checkpoint_hash(copy) == checkpoint_hash(tiny_checkpoint)
    config = json.loads((copy / "config.json").read_text())
    config["config"]["num_inference_steps"] = 3
    (copy / "config.json").write_text(json.dumps(config))
    assert checkpoint_hash(copy) != checkpoint_hash(tiny_checkpoint)
    (copy / "normalizer.safetensors").unlink()
    with pytest.raises(FileNotFoundError, match="normalizer.safetensors"):
        checkpoint_hash(copy)

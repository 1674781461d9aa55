"""Every entry point refuses a bad flag, file or path before any work: exit code 2, one line
naming the culprit, no traceback, nothing written (docs/errors.md lists the cases).

The cases call each command's ``main(argv)`` in this process (an argparse refusal is the
SystemExit(2) a user sees); two run as ``python -m`` subprocesses to check the exit code a
shell sees. The bad datasets and checkpoints are made here: a dataset of data.synthetic
with a NaN or an inf written into one row, a truncated file, copies of a shipped checkpoint
with a NaN weight, a truncated weight file or a config field removed.
"""

from __future__ import annotations

import importlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from dipcom_drake.data.schema import DatasetSpec
from dipcom_drake.data.synthetic import make_synthetic_dataset

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "models" / "policies"
UNWRITABLE = "/proc/nope"  # a folder nobody can create


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """{name: path} of the good and broken inputs."""
    folder = tmp_path_factory.mktemp("inputs")
    # The cameras and image size of the shipped grinding checkpoints (offline reads them).
    spec = DatasetSpec(task="grinding", arms=("r1",), cameras=("r1_wrist",), image_shape=(96, 96))
    good = make_synthetic_dataset(folder / "good.h5", spec, n_episodes=3, T=30, seed=0)
    other = DatasetSpec(task="grinding", arms=("r1",), cameras=("wrist",), image_shape=(32, 32))
    out = {"good": good, "other_cameras": make_synthetic_dataset(folder / "other_cameras.h5",
                                                                 other, n_episodes=1, T=10)}
    for name, key, value in (("nan_actions", "actions", np.nan),
                             ("inf_wrench", "obs/r1.wrench", np.inf)):
        path = folder / f"{name}.h5"
        shutil.copy(good, path)
        with h5py.File(path, "r+") as f:
            data = f[f"data/demo_1/{key}"]
            array = data[()]
            array[5, 0] = value
            data[...] = array
        out[name] = str(path)
    content = Path(good).read_bytes()
    (folder / "truncated.h5").write_bytes(content[:len(content) // 2])
    out["truncated"] = str(folder / "truncated.h5")
    source = SHIPPED / "grinding_compact"
    for name in ("nan_ckpt", "nofield_ckpt", "trunc_ckpt"):
        shutil.copytree(source, folder / name, ignore=shutil.ignore_patterns("train_state"))
        out[name] = str(folder / name)
    from safetensors.torch import load_file, save_file

    weights = load_file(str(folder / "nan_ckpt" / "model.safetensors"))
    first = next(iter(weights))
    weights[first] = weights[first].clone()
    weights[first].view(-1)[0] = float("nan")
    save_file(weights, str(folder / "nan_ckpt" / "model.safetensors"))
    config = json.loads((folder / "nofield_ckpt" / "config.json").read_text())
    del config["config"]["kl_weight"]
    (folder / "nofield_ckpt" / "config.json").write_text(json.dumps(config))
    model = (folder / "trunc_ckpt" / "model.safetensors").read_bytes()
    (folder / "trunc_ckpt" / "model.safetensors").write_bytes(model[:len(model) // 3])
    out["missing"] = str(folder / "missing.h5")
    out["missing_ckpt"] = str(folder / "missing_ckpt")
    return out


def run_main(module: str, argv: list[str]) -> int:
    """The exit code of ``python -m dipcom_drake.<module> argv``, run in this process."""
    main = importlib.import_module(f"dipcom_drake.{module}").main
    try:
        return main(argv)
    except SystemExit as e:  # argparse's parser.error
        return e.code


SIM = ["--no-meshcat", "--no-cameras", "--policy", "scripted"]
TRAIN = ["--policy", "compact", "--preset", "tiny", "--no-progress", "--include-failed",
         "--val-episodes", "0", "--steps", "2", "--dataset", "{good}"]
OFFLINE = ["--checkpoint", str(SHIPPED / "grinding_compact"), "--dataset", "{good}",
           "--episodes", "0", "--no-progress", "--out", "{OUT}"]
EVAL = ["--task", "peg", "--policies", "hold", "--rollouts", "1", "--no-video", "--no-html"]


def _train(*extra, dataset="{good}", out="{OUT}"):
    argv = [a if a != "{good}" else dataset for a in TRAIN]
    return ["--out", out, *argv, *extra]


def _offline(*extra, checkpoint=None, dataset="{good}"):
    argv = list(OFFLINE)
    if checkpoint is not None:
        argv[1] = checkpoint
    argv[3] = dataset
    return [*argv, *extra]


# (id, module, argv, text the one-line message must contain). {OUT}: the case's output path
# (must not exist afterwards), {name}: an input of the `files` fixture.
CASES = [
    # simulate
    ("simulate duration too short", "simulate", [*SIM, "--duration", "0.001", "--json", "{OUT}"],
     "--duration 0.001"),
    ("simulate duration huge", "simulate", [*SIM, "--duration", "1e308", "--json", "{OUT}"],
     "--duration 1e+308"),
    ("simulate duration nan", "simulate", [*SIM, "--duration", "nan"], "--duration nan"),
    ("simulate duration negative", "simulate", [*SIM, "--duration", "-1"], "--duration -1"),
    ("simulate seed negative", "simulate", [*SIM, "--seed", "-1", "--json", "{OUT}"], "--seed -1"),
    ("simulate seed too big", "simulate", [*SIM, "--seed", str(2**64), "--json", "{OUT}"],
     f"--seed {2**64}"),
    ("simulate override not YAML", "simulate", [*SIM, "--override", "controller: {period"],
     "--override"),
    ("simulate override typo", "simulate", [*SIM, "--override", "controler: {period: 0.002}"],
     "controler"),
    ("simulate json unwritable", "simulate", [*SIM, "--json", f"{UNWRITABLE}/x.json"],
     f"--json {UNWRITABLE}/x.json"),
    ("simulate log unwritable", "simulate", [*SIM, "--log", f"{UNWRITABLE}/x.npz"],
     f"--log {UNWRITABLE}/x.npz"),
    ("simulate video unwritable", "simulate",
     ["--no-meshcat", "--policy", "scripted", "--video", f"{UNWRITABLE}/x.mp4"],
     f"--video {UNWRITABLE}/x.mp4"),
    ("simulate policy unknown", "simulate", ["--no-meshcat", "--policy", "nonsense"],
     "--policy nonsense"),
    ("simulate faults unknown", "simulate", [*SIM, "--faults", "nosie=2"], "nosie"),
    ("simulate task unknown", "simulate", ["--task", "pge", *SIM], "pge"),
    ("simulate NaN checkpoint", "simulate", ["--task", "grinding", "--no-meshcat",
                                             "--policy", "{nan_ckpt}", "--json", "{OUT}"],
     "non-finite"),
    ("simulate checkpoint field missing", "simulate",
     ["--task", "grinding", "--no-meshcat", "--policy", "{nofield_ckpt}", "--json", "{OUT}"],
     "config.kl_weight"),
    ("simulate truncated checkpoint", "simulate",
     ["--task", "grinding", "--no-meshcat", "--policy", "{trunc_ckpt}"], "model.safetensors"),
    ("simulate wrong-task checkpoint", "simulate",
     ["--task", "peg", "--no-meshcat", "--policy", str(SHIPPED / "grinding_compact")],
     "grinding"),
    ("simulate delay longer than the episode", "simulate",
     ["--task", "grinding", "--no-meshcat", "--policy", "compact", "--duration", "0.5",
      "--faults", "delay=5", "--json", "{OUT}"], "--faults delay=5"),
    # collect
    ("collect duration too short", "collect",
     ["--task", "peg", "--episodes", "1", "--no-images", "--duration", "0.001", "--out", "{OUT}"],
     "--duration 0.001"),
    ("collect seed negative", "collect",
     ["--task", "peg", "--episodes", "1", "--no-images", "--seed", "-1", "--out", "{OUT}"],
     "--seed -1"),
    ("collect out unwritable", "collect",
     ["--task", "peg", "--episodes", "1", "--no-images", "--out", f"{UNWRITABLE}/c.h5"],
     UNWRITABLE),
    ("collect episodes negative", "collect",
     ["--task", "peg", "--episodes", "-1", "--out", "{OUT}"], "--episodes"),
    # dataset
    ("dataset info NaN action", "dataset", ["info", "{nan_actions}"],
     "episode 1 key actions row 5"),
    ("dataset info inf wrench", "dataset", ["info", "{inf_wrench}"],
     "episode 1 key r1.wrench row 5"),
    ("dataset info truncated", "dataset", ["info", "{truncated}"], "truncated"),
    ("dataset info missing", "dataset", ["info", "{missing}"], "missing.h5"),
    ("dataset plot out unwritable", "dataset", ["plot", "{good}", "--out", UNWRITABLE],
     f"--out {UNWRITABLE}"),
    ("dataset plot no frames", "dataset", ["plot", "{good}", "--out", "{OUT}",
                                           "--frame-episodes", "0"], "--frame-episodes 0"),
    ("dataset replay missing episode", "dataset", ["replay", "{good}", "--episode", "9"],
     "no episode 9"),
    ("dataset replay out unwritable", "dataset",
     ["replay", "{good}", "--episode", "0", "--out", UNWRITABLE], f"--out {UNWRITABLE}"),
    # replay
    ("replay NaN action", "replay", ["{nan_actions}", "--episode", "1", "--out", "{OUT}"],
     "episode 1 key actions row 5"),
    ("replay out unwritable", "replay",
     ["{good}", "--episode", "0", "--out", f"{UNWRITABLE}/r.json"], f"--out {UNWRITABLE}/r.json"),
    ("replay missing episode", "replay", ["{good}", "--episode", "9"], "no episode 9"),
    # teleop (refused before Meshcat starts)
    ("teleop duration limit negative", "teleop",
     ["--task", "peg", "--out", "{OUT}", "--duration-limit", "-1"], "--duration-limit -1"),
    ("teleop duration limit nan", "teleop",
     ["--task", "peg", "--out", "{OUT}", "--duration-limit", "nan"], "--duration-limit nan"),
    ("teleop seed negative", "teleop", ["--task", "peg", "--out", "{OUT}", "--seed", "-1"],
     "--seed -1"),
    ("teleop out unwritable", "teleop", ["--task", "peg", "--out", f"{UNWRITABLE}/t.h5"],
     f"--out {UNWRITABLE}/t.h5"),
    # train
    ("train NaN action", "train", _train(dataset="{nan_actions}"), "episode 1 key actions row 5"),
    ("train inf wrench", "train", _train(dataset="{inf_wrench}"), "episode 1 key r1.wrench row 5"),
    ("train unknown --set key", "train", _train("--set", "noise_draw=2"), "noise_draw"),
    ("train --set value refused", "train", _train("--set", "Ta=500"), "--set Ta=500"),
    ("train lr nan", "train", _train("--lr", "nan"), "--lr nan"),
    ("train lr zero", "train", _train("--lr", "0"), "--lr 0"),
    ("train batch zero", "train", _train("--batch", "0"), "--batch 0"),
    ("train device unknown", "train", _train("--device", "foo"), "--device foo"),
    ("train seed negative", "train", _train("--seed", "-1"), "--seed -1"),
    ("train dataset missing", "train", _train(dataset="{missing}"), "--dataset"),
    ("train dataset truncated", "train", _train(dataset="{truncated}"), "truncated"),
    ("train init-from missing", "train", _train("--init-from", "{missing_ckpt}"),
     "--init-from"),
    ("train init-from truncated", "train", _train("--init-from", "{trunc_ckpt}"),
     "model.safetensors"),
    ("train init-from NaN weights", "train", _train("--init-from", "{nan_ckpt}"), "non-finite"),
    ("train init-from another task", "train",
     _train("--init-from", str(SHIPPED / "peg_compact")), "spec.task"),
    ("train out unwritable", "train", _train(out=f"{UNWRITABLE}/t"), f"--out {UNWRITABLE}/t"),
    ("train steps zero", "train", _train("--steps", "0"), "--steps 0"),
    ("train save-every zero", "train", _train("--save-every", "0"), "--save-every 0"),
    ("train val-every zero", "train", _train("--val-every", "0"), "--val-every 0"),
    ("train log-every zero", "train", _train("--log-every", "0"), "--log-every 0"),
    ("train val-episodes too many", "train", _train("--val-episodes", "3"), "--val-episodes 3"),
    ("train resume without checkpoint", "train", _train("--resume"), "no checkpoint"),
    # offline
    ("offline episode missing", "offline", _offline("--episodes", "7"), "no episodes [7]"),
    ("offline episodes not integers", "offline", _offline("--episodes", "a,b"), "--episodes a,b"),
    ("offline replan zero", "offline", _offline("--replan-steps", "0"), "--replan-steps 0"),
    ("offline replan negative", "offline", _offline("--replan-steps", "-1"), "--replan-steps -1"),
    ("offline replan above Tp", "offline", _offline("--replan-steps", "99"), "--replan-steps 99"),
    ("offline checkpoint missing", "offline", _offline(checkpoint="{missing_ckpt}"),
     "--checkpoint"),
    ("offline NaN checkpoint", "offline", _offline(checkpoint="{nan_ckpt}"), "non-finite"),
    ("offline dataset missing", "offline", _offline(dataset="{missing}"), "--dataset"),
    ("offline NaN dataset", "offline", _offline(dataset="{nan_actions}", ) + ["--episodes", "1"],
     "episode 1 key actions row 5"),
    ("offline other task", "offline", _offline(checkpoint=str(SHIPPED / "peg_compact")), "peg"),
    ("offline cameras not the checkpoint's", "offline", _offline(dataset="{other_cameras}"),
     "cameras ['r1_wrist']"),
    ("offline out unwritable", "offline", _offline("--out", UNWRITABLE), f"--out {UNWRITABLE}"),
    # evaluate
    ("evaluate seed negative", "evaluate", [*EVAL, "--seed", "-1", "--out", "{OUT}"], "--seed -1"),
    ("evaluate out unwritable", "evaluate", [*EVAL, "--out", UNWRITABLE], f"--out {UNWRITABLE}"),
    ("evaluate duration too short", "evaluate", [*EVAL, "--duration", "0.001", "--out", "{OUT}"],
     "--duration 0.001"),
    ("evaluate device unknown", "evaluate", [*EVAL, "--device", "foo", "--out", "{OUT}"],
     "--device foo"),
    ("evaluate delay longer than the episode", "evaluate",
     [*EVAL, "--duration", "0.5", "--faults", "delay=5", "--out", "{OUT}"], "--faults delay=5"),
    ("evaluate policy unknown", "evaluate",
     ["--task", "peg", "--policies", "nonsense", "--out", "{OUT}"], "nonsense"),
    # benchmark
    ("benchmark out unwritable", "benchmark", ["data", "--out", f"{UNWRITABLE}/b"],
     f"--out {UNWRITABLE}/b"),
    ("benchmark section unknown", "benchmark", ["nonsense", "--out", "{OUT}"], "nonsense"),
    ("benchmark device unknown", "benchmark", ["policy", "--device", "gpu", "--out", "{OUT}"],
     "--device gpu"),
]


@pytest.mark.parametrize("name, module, argv, culprit", CASES, ids=[c[0] for c in CASES])
def test_bad_input_is_refused_before_any_work(name, module, argv, culprit, files, tmp_path,
                                              capsys):
    out = tmp_path / "out"
    for key, value in {"OUT": out, **files}.items():
        argv = [a.replace(f"{{{key}}}", str(value)) for a in argv]
    code = run_main(module, argv)
    captured = capsys.readouterr()
    err = captured.err
    assert code == 2, (code, err)
    assert culprit in err, err
    assert "Traceback" not in err + captured.out
    errors = [line for line in err.splitlines() if "error:" in line]
    assert len(errors) == 1, err  # one line names the culprit
    assert not out.exists(), sorted(out.rglob("*")) if out.is_dir() else out
    leftovers = [p for p in tmp_path.rglob("*")]
    assert not leftovers, leftovers  # nothing trained, saved or collected


@pytest.mark.parametrize("module, argv, culprit", [
    ("train", ["--policy", "compact", "--dataset", "x.h5", "--out", "o", "--steps", "0"],
     "--steps 0"),
    ("simulate", ["--no-meshcat", "--policy", "scripted", "--seed", "-1"], "--seed -1"),
])
def test_the_shell_sees_exit_code_2(module, argv, culprit, tmp_path):
    result = subprocess.run([sys.executable, "-m", f"dipcom_drake.{module}", *argv],
                            cwd=tmp_path, capture_output=True, text=True, timeout=300,
                            env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert result.returncode == 2, result.stderr
    assert culprit in result.stderr and "Traceback" not in result.stderr
    assert not list(tmp_path.iterdir())


# Not refusals: runs that are reported.

def test_safety_layer_off_is_said_in_the_summary_and_the_events(tmp_path, capsys):
    from dipcom_drake import simulate

    out = tmp_path / "run.json"
    assert simulate.main(["--task", "grinding", "--policy", "compact", "--no-meshcat",
                          "--no-safety", "--duration", "0.2", "--faults", "drop=1.0",
                          "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "safety layer OFF" in text
    record = json.loads(out.read_text())
    events = record["controller_events"]
    assert events["safety_layer_off"] == 1
    assert events["faults.frames_dropped"] >= 1  # every frame after the first dropped


def test_safety_layer_off_warns_in_results_md():
    from dipcom_drake.results import safety_off_lines

    policies = [{"display": "DIPCOM", "summary": {"controller_events": {"safety_layer_off": 3}}},
                {"display": "Comp-ACT", "summary": {"controller_events": {}}}]
    lines = safety_off_lines(policies)
    assert "safety layer OFF" in lines[0] and "DIPCOM (3 rollouts)" in lines[0]
    assert "Comp-ACT" not in lines[0]
    assert safety_off_lines(policies[1:]) == []


def test_safety_layer_off_only_for_learned_or_custom_drivers():
    from dipcom_drake.episode_log import safety_layer_off
    from dipcom_drake.scenario_load import load_scenario

    scenario = load_scenario("peg")
    for kind, enabled, off in (("policy", False, True), ("custom", False, True),
                               ("policy", True, False), ("scripted", False, False),
                               ("hold", False, False)):
        scenario.driver.kind, scenario.safety.enabled = kind, enabled
        assert safety_layer_off(scenario) is off, (kind, enabled)


def test_benchmark_sections_say_whether_the_safety_layer_ran():
    from dipcom_drake import benchmark

    row = {"task": "peg", "policy": "dipcom", "preset": "tiny", "cameras": 1, "arms": 2, "To": 2,
           "Tp": 8, "Ta": 4, "ddim_steps": 2, "sim_s": 0.2, "torch_threads": 1,
           "real_time_factor": {"median": 1.0, "min": 1.0, "max": 1.0}, "chunk_latency_ms": None}
    report = {"command": "x", "quick": True, "reps": 1, "machine": {},
              "sections": {"closed-loop": {"safety_layer": "off", "rows": [row]}}}
    assert "safety layer OFF" in benchmark.markdown(report)


def test_a_non_finite_loss_stops_training_and_saves_nothing(files, tmp_path, monkeypatch, capsys):
    from dipcom_drake import train

    real = torch.nn.utils.clip_grad_norm_

    def nan_norm(parameters, max_norm, *args, **kwargs):
        real(parameters, max_norm, *args, **kwargs)
        return torch.tensor(float("nan"))

    monkeypatch.setattr(torch.nn.utils, "clip_grad_norm_", nan_norm)
    out = tmp_path / "run"
    argv = [a if a != "{good}" else files["good"] for a in TRAIN]
    assert train.main([*argv, "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "step 1: loss" in err and "gradient norm nan" in err and "Traceback" not in err
    assert not (out / "checkpoints").exists() and not (out / "last").exists()


def test_non_finite_weights_are_neither_written_nor_read(tmp_path):
    from dipcom_drake.policies.checkpoint import CheckpointError, read_tensors, write_tensors

    with pytest.raises(CheckpointError, match=r"non-finite values in \['w'\]"):
        write_tensors(tmp_path / "m.safetensors", {"w": torch.tensor([1.0, float("inf")])})
    assert not list(tmp_path.iterdir())
    from safetensors.torch import save_file

    save_file({"w": torch.tensor([float("nan")])}, str(tmp_path / "m.safetensors"))
    with pytest.raises(CheckpointError, match="refusing to load"):
        read_tensors(tmp_path / "m.safetensors")


def test_a_migrated_config_field_is_applied_and_said_once(files, tmp_path, capsys):
    from dipcom_drake.policies import load_policy

    legacy = tmp_path / "legacy"
    shutil.copytree(files["nofield_ckpt"], legacy)
    config = json.loads((SHIPPED / "grinding_compact" / "config.json").read_text())
    del config["config"]["relative_positions"]
    (legacy / "config.json").write_text(json.dumps(config))
    assert load_policy(legacy).config.relative_positions is False
    load_policy(legacy)
    err = capsys.readouterr().err
    assert err.count("predates config field(s) relative_positions") == 1, err


def test_every_shipped_checkpoint_loads():
    from dipcom_drake.policies import load_policy

    for config in sorted(SHIPPED.glob("*/config.json")):
        load_policy(config.parent)


def test_a_collect_whose_first_episode_fails_leaves_no_file(tmp_path, monkeypatch, capsys):
    from dipcom_drake import collect

    def broken(job):
        raise RuntimeError("simulated failure")

    monkeypatch.setattr(collect, "run_job", broken)
    out = tmp_path / "peg.h5"
    argv = ["--task", "peg", "--episodes", "1", "--no-images", "--out", str(out)]
    assert collect.main(argv) == 2
    assert not list(tmp_path.iterdir())  # no .h5, no .lock: a rerun is not refused
    assert collect.main(argv) == 2
    assert "exists" not in capsys.readouterr().err


def test_replay_reports_the_actions_it_skipped():
    from dipcom_drake.replay import format_report

    report = {"path": "d.h5", "episode": 0, "task": "peg", "style": 0, "seed": 0, "steps": 30,
              "wall_time_s": 1.0, "tracking_error": {}, "primary_metric": "success",
              "recorded": {"success": True, "metrics": {}},
              "replayed": {"success": True, "metrics": {}}, "actions_skipped": 2}
    assert "actions skipped  2 of 30" in format_report(report)

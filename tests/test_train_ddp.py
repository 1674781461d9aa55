"""Multi-process training: torchrun with 2 CPU ranks (gloo) on a tiny synthetic dataset.

tests/ddp_probe.py runs dipcom_drake.train.main under torchrun and records per rank the samples
of each batch and the weights at the end; the checkpoint is the one training writes.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import pytest
import torch

from dipcom_drake import train
from dipcom_drake.data.schema import DatasetSpec
from dipcom_drake.data.synthetic import make_synthetic_dataset
from dipcom_drake.policies import load_policy
from dipcom_drake.policies.checkpoint import read_tensors

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PROBE = os.path.join(REPO, "tests", "ddp_probe.py")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    spec = DatasetSpec(task="test_task", arms=("r1",), cameras=("wrist",), image_shape=(32, 32))
    path = tmp_path_factory.mktemp("data") / "tiny.h5"
    return make_synthetic_dataset(path, spec, n_episodes=3, T=20, seed=0)


def train_args(dataset, out) -> list[str]:
    return ["--policy", "dipcom", "--preset", "tiny", "--device", "cpu", "--dataset", str(dataset),
            "--out", str(out), "--steps", "2", "--batch", "8", "--save-every", "2",
            "--log-every", "1", "--val-batches", "1", "--seed", "3", "--threads", "1",
            "--no-progress"]


def test_torchrun_two_ranks_split_the_data_agree_on_the_weights_and_save_one_checkpoint(
        dataset, tmp_path):
    torchrun = shutil.which("torchrun", path=os.path.dirname(sys.executable))
    assert torchrun, "torchrun is installed with torch"
    records, out = tmp_path / "ranks", tmp_path / "ddp"
    records.mkdir()
    env = dict(os.environ, OMP_NUM_THREADS="1", GLOO_SOCKET_IFNAME="lo",
               PYTHONPATH=os.pathsep.join([REPO] + [p for p in os.environ.get(
                   "PYTHONPATH", "").split(os.pathsep) if p]))
    run = subprocess.run([torchrun, "--standalone", "--nproc-per-node", "2", PROBE, str(records),
                          *train_args(dataset, out)],
                         cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]

    ranks = [json.loads((records / f"rank{r}.json").read_text()) for r in (0, 1)]
    assert [r["world_size"] for r in ranks] == [2, 2]
    for step in range(2):  # each rank trained on its own half of every global batch
        a, b = (set(map(tuple, r["batches"][step])) for r in ranks)
        assert len(a) == len(b) == 4  # batch 8 over 2 ranks
        assert not a & b, f"step {step}: both ranks drew {a & b}"
    # DDP started both ranks from rank 0's weights (the ranks seed differently) and averaged
    # the gradients, so the weights agree after the steps; they are the checkpoint's.
    w0, w1 = (read_tensors(records / f"rank{r}.safetensors") for r in (0, 1))
    assert w0.keys() == w1.keys() and w0
    for key in w0:
        torch.testing.assert_close(w0[key], w1[key], rtol=0, atol=0, msg=key)
    saved = read_tensors(out / "last" / "train_state" / "model.safetensors")
    for key in saved:
        torch.testing.assert_close(saved[key], w0[key], rtol=0, atol=0, msg=key)
    ema = read_tensors(out / "last" / "model.safetensors")  # the EMA weights, for inference
    assert ema.keys() == saved.keys()

    # The checkpoint is laid out and loads like a single-process one.
    single = tmp_path / "single"
    assert train.main(train_args(dataset, single)) == 0
    files = sorted(p.relative_to(out / "last").as_posix() for p in (out / "last").rglob("*"))
    assert files == sorted(p.relative_to(single / "last").as_posix()
                           for p in (single / "last").rglob("*"))
    meta = json.loads((out / "last" / "train_meta.json").read_text())
    assert meta["world_size"] == 2 and meta["step"] == 2 and meta["batch_size"] == 8
    assert json.loads((single / "last" / "train_meta.json").read_text())["world_size"] == 1
    obs = {"observation.images.wrist": torch.rand(1, 2, 3, 32, 32),
           "observation.state": torch.zeros(1, 2, 10), "observation.wrench": torch.zeros(1, 2, 6)}
    for directory in (out, single):
        policy = load_policy(directory / "last", expected_task="test_task")
        assert policy.predict_action_chunk(obs).shape == (1, 8, 16)

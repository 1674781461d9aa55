"""Every shipped checkpoint under models/policies/ loads for its task, its weights are the ones
recorded in models/policies/SHA256SUMS, and its metadata names its dataset relative to the
project."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest

from dipcom_drake.policies import load_policy

POLICIES = Path(__file__).resolve().parent.parent / "models" / "policies"
CHECKPOINTS = sorted(p.parent for p in POLICIES.glob("*/config.json"))
CANDIDATES = sorted(p.parent for p in (POLICIES.parent / "candidates").glob("*/config.json"))


def recorded_hashes() -> dict[str, str]:
    lines = (POLICIES / "SHA256SUMS").read_text().splitlines()
    return {name: digest for digest, name in (line.split() for line in lines if line.strip())}


def test_every_task_ships_both_policies():
    names = {p.name for p in CHECKPOINTS}
    for task in ("grinding", "eraser", "peg", "peg_cuboid"):
        assert {f"{task}_dipcom", f"{task}_compact"} <= names


@pytest.mark.parametrize("checkpoint", CHECKPOINTS, ids=[p.name for p in CHECKPOINTS])
def test_shipped_weights_are_the_recorded_ones(checkpoint: Path):
    hashes = recorded_hashes()
    for name in ("model.safetensors", "normalizer.safetensors"):
        digest = hashlib.sha256((checkpoint / name).read_bytes()).hexdigest()
        assert digest == hashes[f"{checkpoint.name}/{name}"], f"{checkpoint.name}/{name} changed"


@pytest.mark.parametrize("checkpoint", CHECKPOINTS, ids=[p.name for p in CHECKPOINTS])
def test_shipped_checkpoint_loads_for_its_task(checkpoint: Path):
    task = json.loads((checkpoint / "config.json").read_text())["task"]
    assert checkpoint.name.startswith(task + "_")
    policy = load_policy(checkpoint, expected_task=task)
    assert policy.spec.arms and policy.horizons.Ta >= 1


@pytest.mark.parametrize("checkpoint", CHECKPOINTS, ids=[p.name for p in CHECKPOINTS])
def test_shipped_metadata_names_the_dataset_relative_to_the_project(checkpoint: Path):
    meta = json.loads((checkpoint / "train_meta.json").read_text())
    dataset = meta["dataset"]
    assert not Path(dataset).is_absolute() and dataset.startswith("outputs/data/"), dataset
    assert len(meta["dataset_hash"]) == 32


@pytest.mark.parametrize("checkpoint", CANDIDATES, ids=[p.name for p in CANDIDATES])
def test_candidate_checkpoint_loads_and_names_its_dataset_relative(checkpoint: Path):
    """models/candidates/: checkpoints on their way to being shipped load the same way."""
    task = json.loads((checkpoint / "config.json").read_text())["task"]
    assert checkpoint.name.startswith(task + "_")
    assert load_policy(checkpoint, expected_task=task).horizons.Ta >= 1
    dataset = json.loads((checkpoint / "train_meta.json").read_text())["dataset"]
    assert not Path(dataset).is_absolute() and dataset.startswith("outputs/data/"), dataset


CARDS = sorted(POLICIES.glob("*/README.md")) + [POLICIES.parent / "candidates" / "README.md"]


@pytest.mark.parametrize("card", CARDS, ids=[p.parent.name for p in CARDS])
def test_every_model_card_names_the_three_seed_ranges(card: Path):
    """Train, selection and test seeds of the protocol (splits.SPLITS), as the card must say."""
    from dipcom_drake.splits import SPLITS

    text = " ".join(card.read_text().split())
    for name in ("train", "selection", "test"):
        r = SPLITS[name]
        assert f"{r.first}-{r.last}" in text, f"{card}: the {name} range {r.first}-{r.last} is not named"

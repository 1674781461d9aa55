"""Checkpoint directory layout and strict reading/writing (safetensors + JSON, never pickle).

    <dir>/
      model.safetensors       weights (the EMA weights when training used EMA)
      normalizer.safetensors  statistics "<key>/<min|max|mean|std>" (float32)
      config.json             {"format", "format_version", "policy", "preset", "task",
                               "config": {...}, "spec": {...}, "versions": {...}}
      train_meta.json         optional, written by train.py: dataset hash, steps, seed, versions
      train_state/            optional, written by train.py for --resume (see train.py)
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file

MODEL_FILE = "model.safetensors"
NORMALIZER_FILE = "normalizer.safetensors"
CONFIG_FILE = "config.json"
TRAIN_META_FILE = "train_meta.json"
REQUIRED_FILES = (MODEL_FILE, NORMALIZER_FILE, CONFIG_FILE)
FORMAT = "dipcom_drake.policy"
FORMAT_VERSION = 1
_FILE_MODE = 0o644  # mkstemp makes 0600 files; checkpoints are meant to be shared


class CheckpointError(RuntimeError):
    """A checkpoint is missing, malformed, or does not fit (the message names file and field)."""


class CheckpointMismatchError(CheckpointError):
    """A checkpoint was made for another task, spec or policy."""


def versions() -> dict[str, str]:
    from importlib import metadata

    import dipcom_drake

    # The project's own version from the package itself: an editable install's metadata keeps
    # the version it was installed at.
    out = {"torch": torch.__version__, "dipcom_drake": dipcom_drake.__version__}
    for pkg in ("torchvision", "diffusers", "safetensors", "numpy"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def write_json(path: Path, obj) -> None:
    """Write JSON atomically (temporary file in the same folder, then rename)."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(obj, f, indent=2, sort_keys=False)
            f.write("\n")
        os.chmod(tmp, _FILE_MODE)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def read_json(path: Path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: file missing")
    try:
        with open(path) as f:
            return json.load(f)
    except json.JSONDecodeError as e:
        raise CheckpointError(f"{path}: not valid JSON ({e})") from e


def non_finite_tensors(tensors: dict[str, torch.Tensor]) -> list[str]:
    """The names of the floating-point tensors in `tensors` holding a NaN or an infinity."""
    return [k for k, v in tensors.items()
            if v.is_floating_point() and v.numel() and not bool(torch.isfinite(v).all())]


def write_tensors(path: Path, tensors: dict[str, torch.Tensor], metadata: dict[str, str] | None = None) -> None:
    """Write safetensors atomically; a tensor with a NaN or an infinity is refused (nothing
    is written)."""
    path = Path(path)
    clean = {k: v.detach().to("cpu").contiguous() for k, v in tensors.items()}
    bad = non_finite_tensors(clean)
    if bad:
        raise CheckpointError(f"{path}: not written: non-finite values in {bad[:8]}"
                              f"{' ...' if len(bad) > 8 else ''}")
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        save_file(clean, tmp, metadata=metadata)
        os.chmod(tmp, _FILE_MODE)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def read_tensors(path: Path) -> dict[str, torch.Tensor]:
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: file missing")
    try:
        tensors = load_file(str(path))
    except Exception as e:  # safetensors raises its own error types
        raise CheckpointError(f"{path}: cannot read safetensors ({e})") from e
    bad = non_finite_tensors(tensors)
    if bad:
        raise CheckpointError(f"{path}: non-finite values in {bad[:8]}"
                              f"{' ...' if len(bad) > 8 else ''}; refusing to load it")
    return tensors


def check_checkpoint_dir(directory: Path) -> Path:
    directory = Path(directory)
    if not directory.is_dir():
        raise CheckpointError(f"{directory}: no such checkpoint directory")
    missing = [f for f in REQUIRED_FILES if not (directory / f).is_file()]
    if missing:
        raise CheckpointError(
            f"{directory}: missing {', '.join(missing)} (a policy checkpoint holds {', '.join(REQUIRED_FILES)})"
        )
    return directory


def load_state_dict_strict(module: torch.nn.Module, path: Path) -> None:
    """Load safetensors into a module; every missing, unexpected or misshapen key is an error."""
    state = read_tensors(path)
    own = module.state_dict()
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    if missing or unexpected:
        raise CheckpointError(
            f"{path}: weights do not fit the model built from config.json: "
            f"missing {missing[:8]}{' ...' if len(missing) > 8 else ''}, "
            f"unexpected {unexpected[:8]}{' ...' if len(unexpected) > 8 else ''}"
        )
    bad = [f"{k}: file {tuple(state[k].shape)} vs model {tuple(own[k].shape)}"
           for k in own if tuple(own[k].shape) != tuple(state[k].shape)]
    if bad:
        raise CheckpointError(f"{path}: tensor shapes differ from the model: {bad[:8]}")
    module.load_state_dict(state, strict=True)

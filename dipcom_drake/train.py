"""Train a DIPCOM or Comp-ACT policy on a demonstration dataset.

    python -m dipcom_drake.train --policy dipcom --dataset outputs/grinding.h5 --out outputs/train/grinding_dipcom
    python -m dipcom_drake.train --policy dipcom --dataset outputs/grinding.h5 --out outputs/train/grinding_dipcom --resume --steps 20000
    torchrun --nproc-per-node 4 -m dipcom_drake.train --policy dipcom --preset paper --device cuda ...

What it writes under --out DIR (only rank 0 writes):

    DIR/checkpoints/step_000500/   a policy checkpoint: model.safetensors (EMA weights),
                                   normalizer.safetensors, config.json, train_meta.json
    DIR/checkpoints/step_001000/   ... the newest one also holds train_state/ for --resume:
                                   model.safetensors (raw weights), optimizer.safetensors,
                                   state.json (step, optimizer groups, LR scheduler, EMA step)
    DIR/last -> checkpoints/step_001000    symlink, replaced atomically after each save
    DIR/loss.csv, DIR/loss.png     training and validation loss curve

Checkpoints are written to a temporary folder and renamed into place, so a crash never leaves
a half-written checkpoint. The last K episode ids (--val-episodes) are held out for
validation. On --resume the config comes from DIR/last; data order and augmentation are
reseeded from (seed, step), so a resumed run is reproducible but not bit-identical to an
uninterrupted one. AdamW, linear warm-up then cosine decay to 0, gradient-norm clipping, EMA.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import random
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from torch.utils.data import BatchSampler, DataLoader, DistributedSampler, RandomSampler, Subset

from dipcom_drake import cli_checks
from dipcom_drake.data.schema import DatasetError
from dipcom_drake.policies import POLICY_REGISTRY, PRESETS, PolicySpec, TorchPolicy, make_config
from dipcom_drake.policies import checkpoint as ckpt
from dipcom_drake.policies.base import saved_config_dict
from dipcom_drake.policies.ema import EMA
from dipcom_drake.scenario import project_path

TRAIN_STATE_DIR = "train_state"
LOSS_CSV = "loss.csv"
LOSS_PNG = "loss.png"
CSV_FIELDS = ("step", "lr", "train_loss", "val_loss", "grad_norm", "samples_per_s")


# ---------------------------------------------------------------------------------------------
# Command line


def build_parser() -> argparse.ArgumentParser:
    learned = sorted(n for n, c in POLICY_REGISTRY.items() if issubclass(c, TorchPolicy))
    ap = argparse.ArgumentParser(prog="python -m dipcom_drake.train", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--policy", required=True, choices=learned, help="policy to train (registry name)")
    ap.add_argument("--dataset", required=True, type=Path, help="HDF5 dataset file (dipcom_drake.data format)")
    ap.add_argument("--out", required=True, type=Path, help="output directory (checkpoints, loss curve)")
    ap.add_argument("--preset", default="cpu", choices=sorted(PRESETS["dipcom"]),
                    help="config preset: tiny (tests), cpu (2 cores, ~1 h), paper (GPU) [cpu]")
    ap.add_argument("--steps", type=int, default=None, help="total optimizer steps [preset's train_steps]")
    ap.add_argument("--batch", type=int, default=None, help="batch size summed over DDP ranks [preset's]")
    ap.add_argument("--lr", type=float, default=None, help="AdamW peak learning rate [preset's]")
    ap.add_argument("--weight-decay", type=float, default=None, help="AdamW weight decay [preset's]")
    ap.add_argument("--warmup-steps", type=int, default=None, help="linear LR warm-up steps [preset's]")
    ap.add_argument("--grad-clip", type=float, default=None, help="gradient-norm clip, 0 disables [preset's]")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                    help="override a config field (VALUE parsed as JSON, else a string), e.g. "
                         "--set num_inference_steps=16 --set crop_shape=[60,60]; repeatable")
    ap.add_argument("--device", default=None,
                    help="torch device: cpu | cuda | cuda:N [cuda if available, else cpu]")
    ap.add_argument("--seed", type=int, default=0, help="seed of weights, data order and augmentation [0]")
    ap.add_argument("--val-episodes", type=int, default=1, help="hold out the last K episode ids [1]")
    ap.add_argument("--include-failed", action="store_true",
                    help="also train on episodes flagged failed_task (e.g. grinding "
                         "demonstrations below the 70%% fine mark: complete demonstrations of "
                         "the behaviour, not broken ones) [off]")
    ap.add_argument("--val-batches", type=int, default=10, help="batches per validation [10]")
    ap.add_argument("--val-every", type=int, default=None, help="validate every N steps [= --save-every]")
    ap.add_argument("--save-every", type=int, default=None, help="checkpoint every N steps [steps / 10]")
    ap.add_argument("--log-every", type=int, default=10, help="loss.csv row every N steps [10]")
    ap.add_argument("--data", choices=("memory", "lazy"), default="memory",
                    help="memory: decode every frame once into uint8 arrays and gather each batch "
                         "in one index (fast; about H*W*3 bytes per frame and camera); lazy: read "
                         "each sample's frames from the HDF5 file through a DataLoader (for "
                         "datasets larger than memory) [memory]")
    ap.add_argument("--num-workers", type=int, default=0,
                    help="DataLoader worker processes per rank, with --data lazy [0]")
    ap.add_argument("--threads", type=int, default=None, help="torch.set_num_threads [torch's default]; on a shared "
                    "machine use 1, or set OMP_WAIT_POLICY=PASSIVE, to avoid OpenMP spin-wait stalls")
    ap.add_argument("--bf16", action="store_true",
                    help="bfloat16 autocast for forward and loss (about 1.5x on CPUs with "
                         "avx512_bf16 or AMX, and on GPUs; see benchmark train)")
    ap.add_argument("--resume", action="store_true", help="continue from DIR/last (config, weights, optimizer)")
    ap.add_argument("--init-from", type=Path, default=None, metavar="CHECKPOINT",
                    help="fine-tune: start from this policy checkpoint's config (then --set and the "
                         "flags) and its weights, with a fresh optimizer and LR schedule over "
                         "--steps. A state token widened by a new input (--set "
                         "use_contact_clock=true) keeps its weights, zero on the new columns, so "
                         "the first step computes what the checkpoint did. On --resume the run's "
                         "own checkpoint is used instead")
    ap.add_argument("--init-other-task", action="store_true",
                    help="with --init-from: accept a checkpoint of another task whose arms, "
                         "cameras and shapes are the dataset's (transfer, for example a round-peg "
                         "policy fine-tuned on the cuboid peg); the new checkpoint names the "
                         "dataset's task, train_meta.json the source's. Without it a checkpoint "
                         "of another task is refused")
    ap.add_argument("--no-progress", action="store_true", help="no tqdm progress bar")
    return ap


def check_args(args) -> None:
    """Refuses a bad flag, file or path before any work (cli_checks.UsageError, exit code 2)."""
    c = cli_checks
    for flag in ("steps", "batch", "save_every", "val_every", "log_every", "val_batches",
                 "threads"):
        c.integer(f"--{flag.replace('_', '-')}", getattr(args, flag), low=1)
    for flag in ("warmup_steps", "val_episodes", "num_workers"):
        c.integer(f"--{flag.replace('_', '-')}", getattr(args, flag), low=0)
    c.number("--lr", args.lr, 0.0, low_open=True)
    c.number("--weight-decay", args.weight_decay, 0.0)
    c.number("--grad-clip", args.grad_clip, 0.0)
    c.seed("--seed", args.seed)
    c.torch_device("--device", args.device)
    c.input_file("--dataset", args.dataset)
    c.input_dir("--init-from", args.init_from)
    c.output_dir("--out", args.out)
    from dipcom_drake.data.reader import DatasetReader

    with DatasetReader(args.dataset) as reader:  # a truncated or foreign file fails here
        task = reader.spec.task
    if args.init_from is not None and not args.resume:
        # The whole checkpoint, read and checked (weights finite, its task the dataset's).
        try:
            source = TorchPolicy.load(args.init_from)
        except ckpt.CheckpointError as e:
            c.refuse("--init-from", args.init_from, str(e))
        if source.spec.task != task and not args.init_other_task:
            c.refuse("--init-from", args.init_from,
                     f"{Path(args.init_from) / ckpt.CONFIG_FILE}: field 'spec.task' is "
                     f"{source.spec.task!r}, expected task {task!r} (--init-other-task "
                     "fine-tunes it on this task)")
    elif args.init_other_task:
        raise cli_checks.UsageError("--init-other-task goes with --init-from on a fine-tune's "
                                    "first run (--resume continues from the run's own checkpoint)")


class TrainingDiverged(RuntimeError):
    """A non-finite loss or gradient: training stops before the optimizer step (exit code 1)."""


def parse_overrides(items: list[str]) -> dict:
    out = {}
    for item in items:
        if "=" not in item:
            raise cli_checks.UsageError(f"--set expects KEY=VALUE, got {item!r}")
        key, value = item.split("=", 1)
        try:
            out[key.strip()] = json.loads(value)
        except json.JSONDecodeError:
            out[key.strip()] = value
    return out


# ---------------------------------------------------------------------------------------------
# Optimizer, schedule, train state (safetensors + JSON, no pickle)


def make_optimizer(policy: TorchPolicy, cfg) -> torch.optim.Optimizer:
    """AdamW; no weight decay on biases, norms and embeddings (parameters with dim < 2)."""
    groups: dict[tuple[bool, bool], list] = {}
    for name, p in policy.named_parameters():
        if p.requires_grad:
            is_backbone = ".image_encoders." in f".{name}" and cfg.lr_backbone is not None
            groups.setdefault((is_backbone, p.dim() >= 2), []).append(p)
    param_groups = []
    for (is_backbone, decay), params in sorted(groups.items()):
        param_groups.append({"params": params, "lr": cfg.lr_backbone if is_backbone else cfg.lr,
                             "weight_decay": cfg.weight_decay if decay else 0.0})
    return torch.optim.AdamW(param_groups, lr=cfg.lr, betas=tuple(cfg.betas))


def lr_factor(step: int, warmup: int, total: int) -> float:
    """Linear warm-up from 0 over ``warmup`` steps, then cosine decay to 0 at ``total``."""
    if step < warmup:
        return (step + 1) / warmup
    progress = min(1.0, (step - warmup) / max(1, total - warmup))
    return 0.5 * (1.0 + math.cos(math.pi * progress))


def optimizer_state(opt: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict]:
    sd = opt.state_dict()
    tensors, scalars = {}, {}
    for pid, state in sd["state"].items():
        for k, v in state.items():
            if torch.is_tensor(v):
                tensors[f"state.{pid}.{k}"] = v
            else:
                scalars.setdefault(str(pid), {})[k] = v
    return tensors, {"param_groups": sd["param_groups"], "state_scalars": scalars}


def load_optimizer_state(opt: torch.optim.Optimizer, tensors: dict[str, torch.Tensor], meta: dict) -> None:
    state: dict[int, dict] = {}
    for name, t in tensors.items():
        _, pid, k = name.split(".", 2)
        state.setdefault(int(pid), {})[k] = t
    for pid, d in meta["state_scalars"].items():
        state.setdefault(int(pid), {}).update(d)
    groups = [dict(g, betas=tuple(g["betas"])) if "betas" in g else dict(g) for g in meta["param_groups"]]
    opt.load_state_dict({"state": state, "param_groups": groups})


def scheduler_state(sched) -> dict:
    return {k: v for k, v in sched.state_dict().items() if k != "lr_lambdas"}


# ---------------------------------------------------------------------------------------------
# Checkpoints


def save_checkpoint(out: Path, step: int, inference_policy: TorchPolicy, raw_policy: TorchPolicy,
                    opt, sched, ema: EMA | None, train_meta: dict) -> Path:
    """Write checkpoints/step_<step> atomically, point DIR/last at it, drop older train states."""
    root = out / "checkpoints"
    root.mkdir(parents=True, exist_ok=True)
    final = root / f"step_{step:06d}"
    tmp = root / f".tmp_step_{step:06d}"
    if tmp.exists():
        shutil.rmtree(tmp)
    inference_policy.save(tmp, train_meta=train_meta)
    state_dir = tmp / TRAIN_STATE_DIR
    state_dir.mkdir()
    ckpt.write_tensors(state_dir / ckpt.MODEL_FILE, raw_policy.state_dict())
    opt_tensors, opt_meta = optimizer_state(opt)
    ckpt.write_tensors(state_dir / "optimizer.safetensors", opt_tensors)
    ckpt.write_json(state_dir / "state.json", {
        "step": step, "optimizer": opt_meta, "scheduler": scheduler_state(sched),
        "ema_step": None if ema is None else ema.step,
    })
    if final.exists():
        shutil.rmtree(final)
    os.replace(tmp, final)
    link_tmp = out / ".last.tmp"
    if link_tmp.is_symlink() or link_tmp.exists():
        link_tmp.unlink()
    os.symlink(Path("checkpoints") / final.name, link_tmp)
    os.replace(link_tmp, out / "last")
    for other in root.glob("step_*"):
        if other != final and (other / TRAIN_STATE_DIR).exists():
            shutil.rmtree(other / TRAIN_STATE_DIR)
    return final


def read_resume_state(last: Path):
    if not (last.exists() and (last / TRAIN_STATE_DIR / "state.json").is_file()):
        raise cli_checks.UsageError(f"--resume: no checkpoint with {TRAIN_STATE_DIR}/ at {last}")
    state = ckpt.read_json(last / TRAIN_STATE_DIR / "state.json")
    return state


# ---------------------------------------------------------------------------------------------
# Loss curve


def read_curve(path: Path, up_to_step: int | None = None) -> list[dict]:
    if not path.is_file():
        return []
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    return [r for r in rows if up_to_step is None or int(r["step"]) <= up_to_step]


def write_curve(out: Path, rows: list[dict]) -> None:
    tmp = out / f".{LOSS_CSV}.tmp"
    with open(tmp, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=CSV_FIELDS)
        writer.writeheader()
        writer.writerows(rows)
    os.replace(tmp, out / LOSS_CSV)
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return
    fig, ax = plt.subplots(figsize=(6, 4), dpi=100)
    for key, label in (("train_loss", "train"), ("val_loss", "validation (inference weights)")):
        pts = [(int(r["step"]), float(r[key])) for r in rows if r.get(key) not in (None, "")]
        if pts:
            ax.plot(*zip(*pts), marker="o" if key == "val_loss" else None, label=label)
    ax.set_xlabel("step")
    ax.set_ylabel("loss")
    if any(float(r["train_loss"]) > 0 for r in rows if r.get("train_loss")):
        ax.set_yscale("log")
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / f".{LOSS_PNG}.tmp.png")
    plt.close(fig)
    os.replace(out / f".{LOSS_PNG}.tmp.png", out / LOSS_PNG)


# ---------------------------------------------------------------------------------------------
# Data


def load_data(args, cfg):
    from dipcom_drake.data.reader import DatasetReader, wrench_tared
    from dipcom_drake.data.sampler import WindowDataset
    from dipcom_drake.data.stats import compute_stats, dataset_hash, load_or_compute_stats

    with DatasetReader(args.dataset) as reader:
        ids = reader.select(include_failed=args.include_failed)
    k = args.val_episodes
    if k < 0 or (k > 0 and len(ids) <= k):
        raise cli_checks.UsageError(f"--val-episodes {k}: the dataset has {len(ids)} usable episode(s); "
                                    f"need more than {k} (use --val-episodes 0 to train on all)")
    train_ids, val_ids = (ids[:-k], ids[-k:]) if k else (ids, [])
    h = cfg.horizons
    inc = args.include_failed
    in_memory = args.data == "memory"
    train_ds = WindowDataset(args.dataset, To=h.To, Tp=h.Tp, episodes=train_ids,
                             include_failed=inc, in_memory=in_memory,
                             progress=in_memory and not args.no_progress)
    val_ds = WindowDataset(args.dataset, To=h.To, Tp=h.Tp, episodes=val_ids,
                           include_failed=inc) if val_ids else None
    # The normalizer sees the training episodes only (with no split: the cached whole-file stats).
    stats = compute_stats(args.dataset, episodes=train_ids) if val_ids \
        else load_or_compute_stats(args.dataset, include_failed=inc)
    spec = PolicySpec.from_dataset_spec(train_ds.spec, To=h.To, Tp=h.Tp)
    # The policy runs with the F/T convention of its demonstrations.
    cfg.wrench_tare = wrench_tared(args.dataset, train_ids + val_ids)
    return train_ds, val_ds, stats, spec, dataset_hash(args.dataset), train_ids, val_ids


def infinite_batches(loader: DataLoader, sampler, epoch: int):
    while True:
        if isinstance(sampler, DistributedSampler):
            sampler.set_epoch(epoch)
        yield from loader
        epoch += 1


def infinite_gathered_batches(dataset, sampler, batch_size: int, drop_last: bool, epoch: int):
    """Batches of an in-memory WindowDataset, one ``get_batch`` gather each (no DataLoader)."""
    while True:
        if isinstance(sampler, DistributedSampler):
            sampler.set_epoch(epoch)
        for indices in BatchSampler(sampler, batch_size, drop_last):
            yield dataset.get_batch(indices)
        epoch += 1


def seed_everything(*parts: int) -> int:
    seed = int(np.random.SeedSequence(list(parts)).generate_state(1)[0])
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)
    return seed


# ---------------------------------------------------------------------------------------------
# Training


@torch.no_grad()
def validate(policy: TorchPolicy, batches: list[dict], seed: int, bf16: bool) -> float:
    policy.eval()
    g = torch.Generator(device=policy.device).manual_seed(seed)
    losses = []
    for batch in batches:
        with torch.autocast(device_type=policy.device.type, dtype=torch.bfloat16, enabled=bf16):
            loss, _ = policy.compute_loss(batch, generator=g)
        losses.append(float(loss))
    return float(np.mean(losses))


def to_device(batch: dict, device: torch.device) -> dict:
    return {k: v.to(device, non_blocking=True) for k, v in batch.items()}


@dataclass(frozen=True)
class Ranks:
    """Where this process trains: its DDP rank among `world` (1 and rank 0 without torchrun)."""

    distributed: bool
    rank: int
    world: int
    device: torch.device

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def setup_ranks(args) -> Ranks:
    """The device, and the DDP process group under torchrun (WORLD_SIZE > 1)."""
    distributed = int(os.environ.get("WORLD_SIZE", "1")) > 1
    device = torch.device(args.device or ("cuda" if torch.cuda.is_available() else "cpu"))
    rank, world, local_rank = 0, 1, 0
    if distributed:
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
        rank, world = dist.get_rank(), dist.get_world_size()
        local_rank = int(os.environ.get("LOCAL_RANK", rank))
        if device.type == "cuda":
            device = torch.device("cuda", local_rank)
            torch.cuda.set_device(device)
    return Ranks(distributed=distributed, rank=rank, world=world, device=device)


def resolve_config(args, last: Path, is_main: bool):
    """(config, preset, resume state): from the checkpoint `last` on --resume, else the preset
    with the flags and --set overrides."""
    if not args.resume:
        overrides = parse_overrides(args.overrides)
        for flag, field in (("lr", "lr"), ("weight_decay", "weight_decay"), ("warmup_steps", "warmup_steps"),
                            ("grad_clip", "grad_clip_norm"), ("batch", "batch_size")):
            if getattr(args, flag) is not None:
                overrides[field] = getattr(args, flag)
        if args.init_from is not None:
            meta = read_init_checkpoint(args)
            config_class = POLICY_REGISTRY[args.policy].config_class
            saved = saved_config_dict(meta["config"], config_class,
                                      where=str(Path(args.init_from) / ckpt.CONFIG_FILE))
            base = config_class.from_dict(saved)
            return base.with_overrides(**overrides), meta.get("preset"), None
        return make_config(args.policy, args.preset, **overrides), args.preset, None
    resume_state = read_resume_state(last)
    meta = ckpt.read_json(last / ckpt.CONFIG_FILE)
    if meta["policy"] != args.policy:
        raise cli_checks.UsageError(f"--resume: {last / ckpt.CONFIG_FILE} holds policy {meta['policy']!r}, not {args.policy!r}")
    # A run started before a config field keeps its value, as its checkpoints load.
    config_class = POLICY_REGISTRY[args.policy].config_class
    cfg = config_class.from_dict(saved_config_dict(meta["config"], config_class,
                                                   where=str(last / ckpt.CONFIG_FILE)))
    ignored = [f for f in ("lr", "weight_decay", "warmup_steps", "grad_clip", "batch")
               if getattr(args, f) is not None] + (["--set"] if args.overrides else [])
    if ignored and is_main:
        print(f"--resume: the config comes from {last}; ignoring {ignored}", file=sys.stderr)
    return cfg, meta.get("preset"), resume_state


def read_init_checkpoint(args) -> dict:
    """The config.json of --init-from, checked: a checkpoint of the same policy."""
    directory = ckpt.check_checkpoint_dir(args.init_from)
    meta = ckpt.read_json(directory / ckpt.CONFIG_FILE)
    if meta.get("policy") != args.policy:
        raise cli_checks.UsageError(f"--init-from: {directory / ckpt.CONFIG_FILE} holds policy "
                                    f"{meta.get('policy')!r}, not {args.policy!r}")
    return meta


def read_train_meta(directory: Path) -> dict:
    """A checkpoint's train_meta.json, or {} when it has none."""
    path = Path(directory) / ckpt.TRAIN_META_FILE
    return ckpt.read_json(path) if path.is_file() else {}


def init_weights_from(policy: TorchPolicy, state: dict, path: Path) -> list[str]:
    """Copy the weights `state` (the state dict of the checkpoint at `path`, named in errors)
    into `policy`; return the names of the tensors that were widened. Every tensor must exist
    with the same shape, except a 2-D weight of the new model with more input columns (a state
    token reading a new input): its first columns are copied and the new ones set to 0, so the
    model computes what the checkpoint did. Anything else is an error that names the tensor."""
    own = policy.state_dict()
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    if missing or unexpected:
        raise cli_checks.UsageError(f"--init-from {path}: weights do not fit the new model: missing "
                                    f"{missing[:8]}, unexpected {unexpected[:8]}")
    widened, bad = [], []
    with torch.no_grad():
        for key, target in own.items():
            source = state[key]
            if tuple(source.shape) == tuple(target.shape):
                target.copy_(source)
            elif (source.dim() == target.dim() == 2 and source.shape[0] == target.shape[0]
                  and source.shape[1] < target.shape[1]):
                target.zero_()
                target[:, :source.shape[1]] = source
                widened.append(key)
            else:
                bad.append(f"{key}: checkpoint {tuple(source.shape)} vs model {tuple(target.shape)}")
    if bad:
        raise cli_checks.UsageError(f"--init-from {path}: tensor shapes differ: {bad[:8]}")
    return widened


def build_training(args, cfg, preset, spec, stats, ranks: Ranks, resume_state, last: Path,
                   total_steps: int):
    """(policy, EMA or None, optimizer, LR scheduler, the module to call: DDP-wrapped or the
    policy), restored from `last` on --resume."""
    policy = POLICY_REGISTRY[args.policy](cfg, spec, stats, preset=preset)
    if resume_state is not None:
        TorchPolicy.load(last, expected_spec=spec)  # checks task and spec, with clear errors
        ckpt.load_state_dict_strict(policy, last / TRAIN_STATE_DIR / ckpt.MODEL_FILE)
    elif args.init_from is not None:
        expected = spec.to_dict()
        if args.init_other_task:  # everything but the task name must still match
            del expected["task"]
        source = TorchPolicy.load(args.init_from, expected_spec=expected)  # as --resume checks
        widened = init_weights_from(policy, source.state_dict(), args.init_from)
        if ranks.is_main:
            print(f"--init-from {args.init_from}: weights copied"
                  + (f"; widened with zero columns: {widened}" if widened else ""), file=sys.stderr)
    policy.to(ranks.device)
    ema = None
    if cfg.ema_decay is not None:
        ema = EMA(policy, cfg.ema_decay)
        if resume_state is not None:
            ckpt.load_state_dict_strict(ema.module, last / ckpt.MODEL_FILE)
            ema.step = int(resume_state["ema_step"] or 0)
    opt = make_optimizer(policy, cfg)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: lr_factor(s, cfg.warmup_steps, total_steps))
    if resume_state is not None:
        load_optimizer_state(opt, ckpt.read_tensors(last / TRAIN_STATE_DIR / "optimizer.safetensors"),
                             resume_state["optimizer"])
        sched.load_state_dict({**resume_state["scheduler"], "lr_lambdas": [None] * len(opt.param_groups)})
    model = policy
    if ranks.distributed:
        model = torch.nn.parallel.DistributedDataParallel(
            policy, device_ids=[ranks.device.index] if ranks.device.type == "cuda" else None)
    return policy, ema, opt, sched, model


def make_batches(args, train_ds, val_ds, per_rank_batch: int, ranks: Ranks, start_step: int):
    """(an endless iterator of training batches, reseeded from (seed, step), and the fixed
    validation batches on the device, rank 0 only)."""
    device = ranks.device
    g = torch.Generator().manual_seed(int(np.random.SeedSequence([args.seed, start_step, 1]).generate_state(1)[0]))
    if ranks.distributed:
        sampler = DistributedSampler(train_ds, num_replicas=ranks.world, rank=ranks.rank, shuffle=True,
                                     seed=args.seed + start_step, drop_last=True)
    else:
        sampler = RandomSampler(train_ds, generator=g)
    drop_last = len(train_ds) >= per_rank_batch * ranks.world
    if train_ds.in_memory:
        batches = infinite_gathered_batches(train_ds, sampler, per_rank_batch, drop_last, start_step)
    else:
        loader = DataLoader(train_ds, batch_size=per_rank_batch, sampler=sampler,
                            num_workers=args.num_workers, drop_last=drop_last,
                            pin_memory=device.type == "cuda", persistent_workers=args.num_workers > 0)
        batches = infinite_batches(loader, sampler, epoch=start_step)
    val_batches = []
    if val_ds is not None and ranks.is_main:
        n = min(len(val_ds), args.val_batches * per_rank_batch)
        idx = np.linspace(0, len(val_ds) - 1, n).round().astype(int).tolist()
        val_loader = DataLoader(Subset(val_ds, idx), batch_size=per_rank_batch, shuffle=False)
        val_batches = [to_device(b, device) for b in val_loader]
        val_ds.close()
    return batches, val_batches


@dataclass
class Schedule:
    """The step range of a run and how often it logs, validates and saves."""

    start_step: int
    total_steps: int
    save_every: int
    val_every: int
    log_every: int


def run_steps(args, cfg, ranks: Ranks, schedule: Schedule, policy, model, ema, opt, sched,
              batches, val_batches, rows: list[dict], train_meta) -> int:
    """The training loop from schedule.start_step to total_steps: a step per batch, and on rank
    0 the loss-curve rows, validation and checkpoints (``train_meta(step, train, val)`` gives a
    checkpoint's train_meta.json). Returns the last step."""
    out, device, is_main = args.out, ranks.device, ranks.is_main
    total_steps = schedule.total_steps
    progress = None
    if is_main and not args.no_progress:
        from tqdm import tqdm

        from dipcom_drake.progress import redraw_interval

        progress = tqdm(total=total_steps, initial=schedule.start_step, desc=f"train {args.policy}",
                        dynamic_ncols=True, mininterval=redraw_interval(sys.stderr))
    window_losses, window_norms, window_time = [], [], 0.0
    train_loss = val_loss = None
    step = schedule.start_step
    policy.train()
    while step < total_steps:
        t_step = time.perf_counter()
        batch = to_device(next(batches), device)
        with torch.autocast(device_type=device.type, dtype=torch.bfloat16, enabled=args.bf16):
            loss, info = model(batch)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        if cfg.grad_clip_norm > 0:
            norm = torch.nn.utils.clip_grad_norm_(policy.parameters(), cfg.grad_clip_norm)
        else:
            norm = torch.nn.utils.clip_grad_norm_(policy.parameters(), float("inf"))
        if not (math.isfinite(info["loss"]) and math.isfinite(float(norm))):
            kept = (out / "last").resolve() if (out / "last").exists() else "none"
            raise TrainingDiverged(f"step {step + 1}: loss {info['loss']}, gradient norm "
                                   f"{float(norm)}: training stopped before the optimizer step; "
                                   f"nothing of this step is saved (last checkpoint: {kept})")
        opt.step()
        sched.step()
        if ema is not None:
            ema.update(policy)
        step += 1
        window_time += time.perf_counter() - t_step  # data + training, without validation and saving
        window_losses.append(info["loss"])
        window_norms.append(float(norm))
        if progress is not None:
            progress.update(1)
            progress.set_postfix(loss=f"{info['loss']:.4f}", lr=f"{sched.get_last_lr()[0]:.2e}")
        if not is_main:
            continue
        inference_policy = ema.module if ema is not None else policy
        do_val = bool(val_batches) and (step % schedule.val_every == 0 or step == total_steps)
        if do_val:
            val_loss = validate(inference_policy, val_batches, seed=args.seed, bf16=args.bf16)
            policy.train()
        if step % schedule.log_every == 0 or do_val or step == total_steps:
            train_loss = float(np.mean(window_losses))
            rows.append({"step": step, "lr": f"{sched.get_last_lr()[0]:.6g}", "train_loss": f"{train_loss:.6g}",
                         "val_loss": f"{val_loss:.6g}" if do_val else "",
                         "grad_norm": f"{np.mean(window_norms):.4g}",
                         "samples_per_s": f"{len(window_losses) * cfg.batch_size / max(window_time, 1e-9):.1f}"})
            window_losses, window_norms, window_time = [], [], 0.0
        if step % schedule.save_every == 0 or step == total_steps:
            saved = save_checkpoint(out, step, inference_policy, policy, opt, sched, ema,
                                    train_meta(step, train_loss, val_loss))
            write_curve(out, rows)
            policy.train()
            if progress is None:  # without the bar, a line per checkpoint (logs of background runs)
                print(status_line(step, total_steps, rows, saved), flush=True)
    if progress is not None:
        progress.close()
    return step


def status_line(step: int, total_steps: int, rows: list[dict], where: Path) -> str:
    """One line for the checkpoint saved at `where`: the step, and the losses and speed of its
    loss.csv row."""
    row = rows[-1] if rows and int(rows[-1]["step"]) == step else None
    if row is None:
        return f"step {step}/{total_steps}: checkpoint {where}"
    val = f", val loss {row['val_loss']}" if row["val_loss"] else ""
    return (f"step {step}/{total_steps}: train loss {row['train_loss']}{val}, "
            f"{row['samples_per_s']} samples/s; checkpoint {where}")


@cli_checks.refusals(DatasetError, ckpt.CheckpointError)
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    check_args(args)
    try:
        return train(args)
    except TrainingDiverged as e:
        print(f"error: {e}", file=sys.stderr)
        return 1


def train(args) -> int:
    ranks = setup_ranks(args)
    is_main, world = ranks.is_main, ranks.world
    if args.threads:
        torch.set_num_threads(args.threads)
    out: Path = args.out
    last = out / "last"
    try:
        cfg, preset, resume_state = resolve_config(args, last, is_main)
    except (TypeError, ValueError) as e:  # an unknown --set key, a value the config refuses
        if isinstance(e, cli_checks.UsageError):
            raise
        flags = " ".join([f"--set {o}" for o in args.overrides]) or "the flags"
        raise cli_checks.UsageError(f"{flags}: {e}") from None
    total_steps = args.steps if args.steps is not None else cfg.train_steps
    save_every = args.save_every if args.save_every is not None else max(1, total_steps // 10)
    if cfg.batch_size % world:
        raise cli_checks.UsageError(f"batch size {cfg.batch_size} is not divisible by {world} DDP ranks")
    per_rank_batch = cfg.batch_size // world

    train_ds, val_ds, stats, spec, data_hash, train_ids, val_ids = load_data(args, cfg)
    # What the file holds, independent of its layout: the same collection run again gives the
    # same digest where the byte hash differs (dipcom_drake.data.stats.content_hash). It reads
    # every array once, so only the rank that writes train_meta.json computes it.
    from dipcom_drake.data.stats import content_hash
    data_content_hash = content_hash(args.dataset) if is_main else None

    def other_dataset(meta: dict) -> str | None:
        """How `meta`'s dataset differs from this one (content hash where it has one), or None."""
        saved = meta.get("dataset_content_hash")
        if saved is not None:
            return None if saved == data_content_hash else f"content hash {saved} vs {data_content_hash}"
        if meta.get("dataset_hash") in (None, data_hash):
            return None
        return f"hash {meta.get('dataset_hash')} vs {data_hash}"

    init_from = None  # where a fine-tune started (train_meta's "init_from")
    if resume_state is not None:
        saved_meta = read_train_meta(last)
        differs = other_dataset(saved_meta) if is_main else None
        if differs:
            print(f"warning: --resume with a different dataset ({differs}; "
                  f"{last / ckpt.TRAIN_META_FILE})", file=sys.stderr)
        init_from = saved_meta.get("init_from")  # a resumed fine-tune keeps its record
    elif args.init_from is not None:
        init_meta = read_train_meta(args.init_from)
        init_from = {"checkpoint": project_path(args.init_from), "step": init_meta.get("step"),
                     "task": ckpt.read_json(Path(args.init_from) / ckpt.CONFIG_FILE)["spec"]["task"],
                     "dataset_hash": init_meta.get("dataset_hash"),
                     "dataset_content_hash": init_meta.get("dataset_content_hash")}
        differs = other_dataset(init_meta) if is_main else None
        if differs:
            print(f"warning: --init-from a checkpoint trained on another dataset ({differs})",
                  file=sys.stderr)
    start_step = resume_state["step"] if resume_state else 0
    schedule = Schedule(start_step=start_step, total_steps=total_steps, save_every=save_every,
                        val_every=args.val_every if args.val_every is not None else save_every,
                        log_every=args.log_every)
    seed_everything(args.seed, start_step, ranks.rank)
    policy, ema, opt, sched, model = build_training(args, cfg, preset, spec, stats, ranks,
                                                    resume_state, last, total_steps)
    batches, val_batches = make_batches(args, train_ds, val_ds, per_rank_batch, ranks, start_step)

    if is_main:
        out.mkdir(parents=True, exist_ok=True)
        n_params = sum(p.numel() for p in policy.parameters())
        print(f"{args.policy}/{preset}: {n_params / 1e6:.2f} M parameters on {ranks.device} x{world}; "
              f"{len(train_ds)} training windows from episodes {train_ids[0]}..{train_ids[-1]}, "
              f"{0 if val_ds is None else len(val_ds)} validation windows from {val_ids}; "
              f"steps {start_step}..{total_steps}, batch {cfg.batch_size}", file=sys.stderr)
    rows = read_curve(out / LOSS_CSV, up_to_step=start_step) if is_main and args.resume else []

    def train_meta(step, train_loss, val_loss):
        return {
            "policy": args.policy, "preset": preset, "task": spec.task,
            "dataset": project_path(args.dataset), "dataset_hash": data_hash,
            "dataset_content_hash": data_content_hash,
            "train_episodes": train_ids, "val_episodes": val_ids,
            "include_failed": bool(args.include_failed),
            "step": step, "total_steps": total_steps, "seed": args.seed, "batch_size": cfg.batch_size,
            "world_size": world, "device": str(ranks.device), "bf16": args.bf16, "data": args.data,
            "ema_decay": cfg.ema_decay, "train_loss": train_loss, "val_loss": val_loss,
            "init_from": init_from,
            "time": time.strftime("%Y-%m-%dT%H:%M:%S"), "versions": ckpt.versions(),
        }

    step = run_steps(args, cfg, ranks, schedule, policy, model, ema, opt, sched, batches,
                     val_batches, rows, train_meta)
    train_ds.close()
    if ranks.distributed:
        dist.barrier()
        dist.destroy_process_group()
    if is_main:
        print(f"done: step {step}, checkpoint {(out / 'last').resolve()}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())

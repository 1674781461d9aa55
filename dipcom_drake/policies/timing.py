"""Micro-benchmarks of the learned policies: chunk latency and training samples/s.

    from dipcom_drake.policies.timing import benchmark_policy
    benchmark_policy("dipcom", "cpu")  # -> BenchResult(latency_median_ms=..., ...)

    python -m dipcom_drake.policies.timing --policy dipcom compact --preset cpu

Synthetic inputs (random images and vectors, unit statistics) with the shapes of a spec; the
numbers depend only on shapes. Latency is one ``predict_action_chunk`` for a batch of one
(To observations in, Tp actions out), median and 95th percentile over repetitions after a
warm-up. Throughput is optimizer steps (forward, backward, AdamW) on a fixed batch.

Measured on 2 shared cores (see the policies' commit notes): channels_last and torch.compile
change little (compile: about -10 % DIPCOM latency after 5-40 s of compiling), so both stay
off by default (``TorchPolicy.set_channels_last``, ``TorchPolicy.compile_for_inference``).
Threads matter most: when another process competes for a core, torch's 2 OpenMP threads
spin-wait and a chunk can take 10x longer; ``--threads 1`` (``torch.set_num_threads(1)``) or
the environment variable ``OMP_WAIT_POLICY=PASSIVE`` keep latency steady.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import numpy as np
import torch

from dipcom_drake.policies import make_policy
from dipcom_drake.policies.base import TorchPolicy
from dipcom_drake.policies.config import PolicySpec


@dataclasses.dataclass
class BenchResult:
    policy: str
    preset: str
    num_inference_steps: int | None  # DDIM steps (DIPCOM), None for Comp-ACT
    parameters: int  # trainable parameters
    latency_median_ms: float  # one chunk, batch 1
    latency_p95_ms: float
    train_samples_per_s: float | None  # None when not measured
    train_batch_size: int
    num_threads: int
    channels_last: bool
    compiled: bool
    device: str
    spec: dict


def synthetic_spec(To: int = 2, Tp: int = 48, n_arms: int = 1, n_cameras: int = 1,
                   image_hw: tuple[int, int] = (96, 96), task: str = "bench") -> PolicySpec:
    arms = ("r1", "r2", "r3", "r4")[:n_arms]
    cameras = tuple(f"cam{i}" for i in range(n_cameras))
    return PolicySpec.make(task=task, arms=arms, cameras=cameras, image_shape=(3, *image_hw), To=To, Tp=Tp)


def unit_stats(spec: PolicySpec) -> dict[str, dict[str, np.ndarray]]:
    """Statistics that map [-1, 1] onto itself (benchmarks and tests)."""
    def one(d):
        return {"min": -np.ones(d, np.float32), "max": np.ones(d, np.float32),
                "mean": np.zeros(d, np.float32), "std": np.ones(d, np.float32)}
    return {"observation.state": one(spec.state_dim), "observation.wrench": one(spec.wrench_dim),
            "action": one(spec.action_dim)}


def synthetic_batch(spec: PolicySpec, batch_size: int, seed: int = 0, device="cpu") -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    b, To, Tp = batch_size, spec.To, spec.Tp
    batch = {k: torch.rand(b, To, *spec.image_shape, generator=g) for k in spec.image_keys}
    batch["observation.state"] = torch.rand(b, To, spec.state_dim, generator=g) * 2 - 1
    batch["observation.wrench"] = torch.rand(b, To, spec.wrench_dim, generator=g) * 2 - 1
    batch["action"] = torch.rand(b, Tp, spec.action_dim, generator=g) * 2 - 1
    batch["action_is_pad"] = torch.zeros(b, Tp, dtype=torch.bool)
    return {k: v.to(device) for k, v in batch.items()}


def measure_chunk_latency(policy: TorchPolicy, obs: dict, reps: int = 50, warmup: int = 5,
                          **predict_kwargs) -> tuple[float, float]:
    """(median, p95) milliseconds of ``predict_action_chunk(obs)``."""
    policy.eval()
    for _ in range(warmup):
        policy.predict_action_chunk(obs, **predict_kwargs)
    times = []
    for _ in range(reps):
        if obs_device_is_cuda(obs):
            torch.cuda.synchronize()
        t0 = time.perf_counter()
        policy.predict_action_chunk(obs, **predict_kwargs)
        if obs_device_is_cuda(obs):
            torch.cuda.synchronize()
        times.append(time.perf_counter() - t0)
    t = np.asarray(times) * 1e3
    return float(np.median(t)), float(np.percentile(t, 95))


def obs_device_is_cuda(obs: dict) -> bool:
    return any(isinstance(v, torch.Tensor) and v.is_cuda for v in obs.values())


def measure_train_throughput(policy: TorchPolicy, batch: dict, steps: int = 10, warmup: int = 2,
                             lr: float = 1e-4, bf16: bool = False) -> float:
    """Training samples per second (forward + backward + AdamW step) on a fixed batch."""
    policy.train()
    opt = torch.optim.AdamW([p for p in policy.parameters() if p.requires_grad], lr=lr)
    device_type = policy.device.type
    n = next(iter(batch.values())).shape[0]

    def step():
        with torch.autocast(device_type=device_type, dtype=torch.bfloat16, enabled=bf16):
            loss, _ = policy.compute_loss(batch)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    for _ in range(warmup):
        step()
    if device_type == "cuda":
        torch.cuda.synchronize()
    t0 = time.perf_counter()
    for _ in range(steps):
        step()
    if device_type == "cuda":
        torch.cuda.synchronize()
    policy.eval()
    return steps * n / (time.perf_counter() - t0)


def benchmark_policy(name: str, preset: str = "cpu", *, num_inference_steps: int | None = None,
                     spec: PolicySpec | None = None, reps: int = 50, warmup: int = 5,
                     train_steps: int = 10, train_batch_size: int | None = None,
                     num_threads: int | None = None, channels_last: bool = False,
                     compile: bool = False, device: str = "cpu", seed: int = 0, **overrides) -> BenchResult:
    """Build ``name``/``preset`` on synthetic inputs; measure chunk latency and training speed.

    ``train_steps=0`` skips the training measurement. ``num_threads`` sets
    ``torch.set_num_threads`` for the duration of the call.
    """
    old_threads = torch.get_num_threads()
    if num_threads:
        torch.set_num_threads(num_threads)
    try:
        torch.manual_seed(seed)
        from dipcom_drake.policies import make_config

        cfg = make_config(name, preset, **overrides)
        spec = spec or synthetic_spec(To=cfg.horizons.To, Tp=cfg.horizons.Tp)
        policy = make_policy(name, spec, preset, unit_stats(spec), **overrides).to(device)
        if channels_last:
            policy.set_channels_last()
        n_params = sum(p.numel() for p in policy.parameters() if p.requires_grad)
        samples = None
        bs = train_batch_size or cfg.batch_size
        if train_steps > 0:
            batch = synthetic_batch(spec, bs, seed=seed, device=device)
            samples = measure_train_throughput(policy, batch, steps=train_steps)
        if compile:
            policy.compile_for_inference()
        obs = synthetic_batch(spec, 1, seed=seed + 1, device=device)
        obs = {k: v for k, v in obs.items() if k.startswith("observation.")}
        kwargs = {}
        steps = None
        if name == "dipcom":
            steps = num_inference_steps or cfg.num_inference_steps
            kwargs["num_inference_steps"] = steps
        median, p95 = measure_chunk_latency(policy, obs, reps=reps, warmup=warmup, **kwargs)
        return BenchResult(
            policy=name, preset=preset, num_inference_steps=steps, parameters=n_params,
            latency_median_ms=median, latency_p95_ms=p95, train_samples_per_s=samples,
            train_batch_size=bs, num_threads=torch.get_num_threads(), channels_last=channels_last,
            compiled=compile, device=str(device), spec=spec.to_dict(),
        )
    finally:
        torch.set_num_threads(old_threads)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--policy", nargs="+", default=["dipcom", "compact"], help="policies to measure")
    ap.add_argument("--preset", default="cpu", help="preset of every policy (tiny | cpu | paper)")
    ap.add_argument("--steps", type=int, default=None, help="DDIM steps per chunk (DIPCOM); default: config")
    ap.add_argument("--reps", type=int, default=50, help="timed chunk repetitions")
    ap.add_argument("--train-steps", type=int, default=10, help="timed training steps (0: skip)")
    ap.add_argument("--batch", type=int, default=None, help="training batch size; default: preset")
    ap.add_argument("--threads", type=int, default=None, help="torch.set_num_threads; default: torch's")
    ap.add_argument("--channels-last", action="store_true", help="channels_last image encoders")
    ap.add_argument("--compile", action="store_true", help="torch.compile tokenizer/encoder/decoder")
    ap.add_argument("--image-size", type=int, nargs=2, default=(96, 96), metavar=("H", "W"), help="camera image size")
    ap.add_argument("--cameras", type=int, default=1, help="number of cameras")
    ap.add_argument("--arms", type=int, default=1, help="number of arms")
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu", help="torch device")
    args = ap.parse_args(argv)
    from dipcom_drake.policies import make_config

    for name in args.policy:
        cfg = make_config(name, args.preset)
        spec = synthetic_spec(To=cfg.horizons.To, Tp=cfg.horizons.Tp, n_arms=args.arms,
                              n_cameras=args.cameras, image_hw=tuple(args.image_size))
        r = benchmark_policy(name, args.preset, num_inference_steps=args.steps, spec=spec, reps=args.reps,
                             train_steps=args.train_steps, train_batch_size=args.batch,
                             num_threads=args.threads, channels_last=args.channels_last,
                             compile=args.compile, device=args.device)
        print(json.dumps(dataclasses.asdict(r)))


if __name__ == "__main__":
    main()

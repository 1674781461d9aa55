"""The sections of the learning stack: policy chunk latency, training samples/s (every preset,
and the training pipelines side by side) and the dataset sampler's windows/s."""

from __future__ import annotations

import os
import tempfile
import time

import numpy as np

from dipcom_drake.benchmark.sizes import Sizes, progress_bar, summary_stats


def _latency_spec():
    from dipcom_drake.policies.timing import synthetic_spec

    return synthetic_spec(To=2, Tp=48, n_arms=1, n_cameras=1, image_hw=(96, 96))


def bench_policy(sizes: Sizes, reps: int, device: str = "cpu") -> dict:
    from dipcom_drake.policies.timing import benchmark_policy

    jobs = [("dipcom", s) for s in sizes.ddim_steps] + [("compact", None)]
    rows = []
    for name, steps in progress_bar(jobs, "policy"):
        r = benchmark_policy(name, "cpu", num_inference_steps=steps, spec=_latency_spec(),
                             reps=sizes.chunks_per_rep * reps, warmup=sizes.warmup_chunks,
                             train_steps=0, device=device)
        rows.append({"policy": name, "preset": "cpu", "ddim_steps": r.num_inference_steps,
                     "parameters": r.parameters, "chunks": sizes.chunks_per_rep * reps,
                     "latency_median_ms": r.latency_median_ms, "latency_p95_ms": r.latency_p95_ms,
                     "threads": r.num_threads, "device": r.device})
    return {"rows": rows, "spec": {"cameras": 1, "image": [96, 96], "To": 2, "Tp": 48,
                                   "arms": 1}}


def bench_train(sizes: Sizes, reps: int, device: str = "cpu") -> dict:
    import torch

    from dipcom_drake.policies import PRESETS, make_config, make_policy
    from dipcom_drake.policies.timing import (
        measure_train_throughput, synthetic_batch, synthetic_spec, unit_stats,
    )

    jobs = [(name, preset) for name in ("dipcom", "compact")
            for preset in (sizes.train_presets or tuple(PRESETS[name]))]
    rows = []
    for name, preset in progress_bar(jobs, "train"):
        cfg = make_config(name, preset)
        spec = synthetic_spec(To=cfg.horizons.To, Tp=cfg.horizons.Tp)
        torch.manual_seed(0)
        policy = make_policy(name, spec, preset, unit_stats(spec)).to(device)
        batch_size = sizes.train_batch_size or cfg.batch_size
        batch = synthetic_batch(spec, batch_size, device=device)
        rates = [measure_train_throughput(policy, batch, steps=sizes.train_steps,
                                          warmup=1 if rep == 0 else 0) for rep in range(reps)]
        rows.append({"policy": name, "preset": preset, "batch_size": batch_size,
                     "parameters": sum(p.numel() for p in policy.parameters() if p.requires_grad),
                     "steps_per_rep": sizes.train_steps, "samples_per_s": summary_stats(rates),
                     "device": device, "threads": torch.get_num_threads()})
    return {"rows": rows, "pipelines": bench_train_pipeline(sizes, reps, device)}


# Training pipelines timed side by side: (name, data, bf16, config overrides). The first is the
# version 0.1.1 pipeline: per-sample HDF5 reads through a DataLoader, fp32, Mish in the small CNN,
# one noise draw per window.
PIPELINES = (
    ("version 0.1.1: lazy reads, fp32", "lazy", False, {"small_cnn_activation": "mish", "noise_draws": 1}),
    ("in-memory batches, fp32", "memory", False, {"small_cnn_activation": "mish", "noise_draws": 1}),
    ("in-memory, bf16", "memory", True, {"small_cnn_activation": "mish", "noise_draws": 1}),
    ("in-memory, bf16, SiLU", "memory", True, {"small_cnn_activation": "silu", "noise_draws": 1}),
    ("in-memory, bf16, SiLU, 4 noise draws", "memory", True,
     {"small_cnn_activation": "silu", "noise_draws": 4}),
)


def bench_train_pipeline(sizes: Sizes, reps: int, device: str = "cpu") -> dict:
    """Whole DIPCOM training steps (next batch + forward + backward + AdamW) at the `cpu` preset
    on a grinding-shaped synthetic dataset (1 arm, 1 camera 96x96), every pipeline of PIPELINES
    in turn within each repetition, so that machine noise hits them alike."""
    import torch
    from torch.utils.data import BatchSampler, DataLoader, RandomSampler

    from dipcom_drake.data.sampler import WindowDataset
    from dipcom_drake.data.schema import DatasetSpec
    from dipcom_drake.data.stats import load_or_compute_stats
    from dipcom_drake.data.synthetic import make_synthetic_dataset
    from dipcom_drake.policies import PolicySpec, make_config, make_policy

    preset = "cpu" if not sizes.train_presets or "cpu" in sizes.train_presets else sizes.train_presets[0]
    cfg = make_config("dipcom", preset)
    batch_size = sizes.train_batch_size or cfg.batch_size
    spec = DatasetSpec(task="grinding", arms=("r1",), cameras=("wrist_r1",), image_shape=(96, 96))
    steps = max(2, 4 * sizes.train_steps)
    n_episodes, n_steps = max(1, sizes.data_episodes // 2), 2 * sizes.data_steps
    device_type = torch.device(device).type
    with tempfile.TemporaryDirectory() as folder:
        path = make_synthetic_dataset(os.path.join(folder, "grinding.h5"), spec, n_episodes,
                                      n_steps, seed=0)
        stats = load_or_compute_stats(path)
        h = cfg.horizons
        datasets = {"lazy": WindowDataset(path, To=h.To, Tp=h.Tp),
                    "memory": WindowDataset(path, To=h.To, Tp=h.Tp, in_memory=True)}
        policy_spec = PolicySpec.from_dataset_spec(datasets["lazy"].spec, To=h.To, Tp=h.Tp)

        def endless(data):
            generator = torch.Generator().manual_seed(0)
            while True:
                sampler = RandomSampler(datasets[data], generator=generator)
                if data == "lazy":
                    yield from DataLoader(datasets[data], batch_size=batch_size, sampler=sampler,
                                          drop_last=True)
                else:
                    for idx in BatchSampler(sampler, batch_size, drop_last=True):
                        yield datasets[data].get_batch(idx)

        runs = []
        for name, data, bf16, overrides in PIPELINES:
            torch.manual_seed(0)
            policy = make_policy("dipcom", policy_spec, preset, stats, **overrides).to(device).train()
            runs.append({"name": name, "data": data, "bf16": bf16, "overrides": overrides,
                         "policy": policy, "opt": torch.optim.AdamW(policy.parameters(), lr=cfg.lr),
                         "batches": endless(data), "rates": []})

        def train_steps(run, n):
            policy, opt = run["policy"], run["opt"]
            t0 = time.perf_counter()
            for _ in range(n):
                batch = {k: v.to(device) for k, v in next(run["batches"]).items()}
                with torch.autocast(device_type=device_type, dtype=torch.bfloat16, enabled=run["bf16"]):
                    loss, _ = policy.compute_loss(batch)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
            return time.perf_counter() - t0

        for run in progress_bar(runs, "train pipelines (warm-up)"):
            train_steps(run, 2)
        for _ in progress_bar(range(reps), "train pipelines"):
            for run in runs:
                run["rates"].append(steps * batch_size / train_steps(run, steps))
        for dataset in datasets.values():
            dataset.close()
    base = float(np.median(runs[0]["rates"]))
    rows = []
    for run in runs:
        draws = run["overrides"].get("noise_draws", 1)
        windows = summary_stats(run["rates"])
        rows.append({"pipeline": run["name"], "preset": preset, "batch_size": batch_size,
                     "data": run["data"], "bf16": run["bf16"], "overrides": run["overrides"],
                     "steps_per_rep": steps, "windows_per_s": windows,
                     "denoising_samples_per_s": summary_stats(np.asarray(run["rates"]) * draws),
                     "speedup_windows": windows["median"] / base,
                     "speedup_denoising_samples": windows["median"] * draws / base,
                     "threads": torch.get_num_threads(), "device": device})
    return {"rows": rows, "dataset": f"synthetic grinding-shaped, {n_episodes} x {n_steps} steps, "
                                     "1 camera 96x96"}


def bench_data(sizes: Sizes, reps: int) -> dict:
    from dipcom_drake.data.throughput import benchmark_sampler
    from dipcom_drake.data.schema import DatasetSpec
    from dipcom_drake.data.synthetic import make_synthetic_dataset

    spec = DatasetSpec(task="bench", arms=("r1",), cameras=("cam0",), image_shape=(96, 96))
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        path = make_synthetic_dataset(os.path.join(folder, "bench.h5"), spec,
                                      sizes.data_episodes, sizes.data_steps, seed=0)
        for workers in progress_bar(sizes.data_workers, "data"):
            rates = [benchmark_sampler(path, To=2, Tp=48, batch_size=sizes.data_batch_size,
                                       num_workers=workers, n_batches=sizes.data_batches,
                                       seed=rep)["windows_per_s"] for rep in range(reps)]
            rows.append({"dataset": f"synthetic {sizes.data_episodes} x {sizes.data_steps} steps,"
                                    " 1 arm, 1 camera 96x96",
                         "num_workers": workers, "batch_size": sizes.data_batch_size,
                         "batches": sizes.data_batches, "To": 2, "Tp": 48,
                         "windows_per_s": summary_stats(rates)})
    return {"rows": rows}

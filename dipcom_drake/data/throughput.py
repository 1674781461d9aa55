"""Throughput of the training sampler and of image compression choices.

    python -m dipcom_drake.data.throughput --synthetic --workers 0 2       # a made-up dataset
    python -m dipcom_drake.data.throughput outputs/grinding.h5 --workers 2 --batch-size 64

A small CNN policy trains at about 150-200 samples/s on 2 cores; the sampler must beat that.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

import numpy as np
import torch

from dipcom_drake.data.reader import DatasetReader
from dipcom_drake.data.sampler import WindowDataset
from dipcom_drake.data.schema import DatasetSpec
from dipcom_drake.data.synthetic import make_synthetic_dataset


def benchmark_sampler(path: str | os.PathLike, To: int = 2, Tp: int = 48, batch_size: int = 64,
                      num_workers: int = 0, n_batches: int = 30, image_size=None,
                      seed: int = 0) -> dict:
    """Windows/s of a shuffled DataLoader over WindowDataset (after one warm-up batch)."""
    dataset = WindowDataset(path, To=To, Tp=Tp, image_size=image_size)
    generator = torch.Generator().manual_seed(seed)
    loader = torch.utils.data.DataLoader(
        dataset, batch_size=batch_size, shuffle=True, num_workers=num_workers, drop_last=True,
        generator=generator, persistent_workers=False,
        multiprocessing_context="fork" if num_workers > 0 else None)
    iterator = iter(loader)
    next(iterator)  # warm-up: worker start, first file opens
    start = time.perf_counter()
    n = 0
    for _ in range(n_batches):
        try:
            batch = next(iterator)
        except StopIteration:
            iterator = iter(loader)
            batch = next(iterator)
        n += len(batch["action"])
    seconds = time.perf_counter() - start
    del iterator
    return {"windows_per_s": n / seconds, "windows": n, "seconds": seconds,
            "batch_size": batch_size, "num_workers": num_workers, "To": To, "Tp": Tp,
            "cameras": list(dataset.spec.cameras), "image_size": list(dataset.image_size)}


def benchmark_frame_reads(path: str | os.PathLike, n_reads: int = 2000, seed: int = 0) -> dict:
    """Random single-frame reads per second (decompression included), one process."""
    rng = np.random.default_rng(seed)
    with DatasetReader(path) as reader:
        camera = reader.spec.cameras[0]
        datasets = [reader.dataset(k, f"obs/{reader.spec.image_key(camera)}")
                    for k in reader.episode_ids]
        picks = [(int(rng.integers(len(datasets))), None) for _ in range(n_reads)]
        picks = [(d, int(rng.integers(len(datasets[d])))) for d, _ in picks]
        start = time.perf_counter()
        for d, t in picks:
            datasets[d][t]
        seconds = time.perf_counter() - start
    return {"frames_per_s": n_reads / seconds, "file_mb": os.path.getsize(path) / 1e6}


def compare_compression(spec: DatasetSpec, n_episodes: int = 4, T: int = 300,
                        folder: str | None = None) -> dict[str, dict]:
    """File size, write time and random frame-read speed for lzf, gzip and none."""
    results = {}
    with tempfile.TemporaryDirectory(dir=folder) as tmp:
        for compression in ("lzf", "gzip", "none"):
            path = os.path.join(tmp, f"{compression}.h5")
            start = time.perf_counter()
            make_synthetic_dataset(path, spec, n_episodes, T, seed=0, compression=compression)
            results[compression] = {"write_s": time.perf_counter() - start,
                                    **benchmark_frame_reads(path)}
    return results


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m dipcom_drake.data.throughput",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("path", nargs="?", help="dataset to read (omit with --synthetic)")
    parser.add_argument("--synthetic", action="store_true",
                        help="benchmark a synthetic dataset written to a temporary folder")
    parser.add_argument("--arms", type=int, default=1, choices=(1, 2),
                        help="synthetic: number of arms (1: grinding/eraser, 2: peg tasks)")
    parser.add_argument("--cameras", type=int, default=1,
                        help="synthetic: number of cameras")
    parser.add_argument("--image-shape", type=int, nargs=2, default=(96, 96), metavar=("H", "W"),
                        help="synthetic: stored image height and width")
    parser.add_argument("--episodes", type=int, default=6, help="synthetic: episodes")
    parser.add_argument("--steps", type=int, default=600, help="synthetic: steps per episode")
    parser.add_argument("--image-size", type=int, nargs=2, default=None, metavar=("H", "W"),
                        help="resize frames to this size in the sampler")
    parser.add_argument("--To", type=int, default=2, help="observation steps per window")
    parser.add_argument("--Tp", type=int, default=48, help="action steps per window")
    parser.add_argument("--batch-size", type=int, default=64, help="DataLoader batch size")
    parser.add_argument("--batches", type=int, default=30, help="timed batches per run")
    parser.add_argument("--workers", type=int, nargs="+", default=[0, 2],
                        help="DataLoader num_workers values to time")
    parser.add_argument("--compression", action="store_true",
                        help="also compare lzf / gzip / no compression on synthetic data")
    args = parser.parse_args(argv)
    if (args.path is None) == (not args.synthetic):
        parser.error("give a dataset path or --synthetic (not both)")
    spec = DatasetSpec(task="bench", arms=("r1", "r2")[:args.arms],
                       cameras=tuple(f"cam{i}" for i in range(args.cameras)),
                       image_shape=tuple(args.image_shape))
    with tempfile.TemporaryDirectory() as tmp:
        path = args.path
        if args.synthetic:
            path = make_synthetic_dataset(os.path.join(tmp, "bench.h5"), spec, args.episodes,
                                          args.steps, seed=0)
        with DatasetReader(path) as reader:
            print(f"dataset {path}: {reader.n_episodes} episodes, {reader.n_steps} steps, "
                  f"cameras {reader.spec.cameras} {reader.spec.image_shape}, "
                  f"{os.path.getsize(path) / 1e6:.1f} MB")
        for workers in args.workers:
            result = benchmark_sampler(path, To=args.To, Tp=args.Tp, batch_size=args.batch_size,
                                       num_workers=workers, n_batches=args.batches,
                                       image_size=args.image_size)
            print(f"num_workers={workers}: {result['windows_per_s']:.0f} windows/s "
                  f"({result['windows']} windows in {result['seconds']:.2f} s, "
                  f"batch {args.batch_size}, To {args.To}, Tp {args.Tp}, "
                  f"images {result['image_size']})")
    if args.compression:
        for name, result in compare_compression(spec).items():
            print(f"compression {name:5s}: {result['file_mb']:.1f} MB, write "
                  f"{result['write_s']:.2f} s, {result['frames_per_s']:.0f} random frames/s")


if __name__ == "__main__":
    main()

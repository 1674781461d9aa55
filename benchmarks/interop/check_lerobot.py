"""Reads an exported LeRobot folder with LeRobot's own LeRobotDataset and compares every frame
with the HDF5 file it was exported from.

Runs in a virtual environment with lerobot (run_lerobot_check.sh makes it), not in the
project's: it imports lerobot, torch, numpy and h5py only, never dipcom_drake.

    python check_lerobot.py DATASET.h5 EXPORT_DIR [--out results.json] [--video-backend pyav]

Checks, for every frame of every episode: observation.state, observation.wrench, action and
the contact forces as LeRobotDataset hands them out (float32 tensors) equal to the float32 of
the HDF5's values, and as LeRobot's table stores them (float64) equal to the HDF5's; timestamp, frame_index, episode_index,
index and the task string, and each camera's decoded frame within the video codec's error of
the HDF5 image. Exit status 0 when all hold.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

import h5py
import numpy as np

os.environ.setdefault("HF_HUB_OFFLINE", "1")

# A decoded frame must be within this of the original (uint8 levels): mean absolute error and
# the 99th percentile of the absolute error over its pixels (H.264 is lossy: single pixels at
# sharp edges differ more).
MAX_MEAN_ABS_ERROR = 3.0
MAX_P99_ABS_ERROR = 16.0


def h5_episode(h5: h5py.File, k: int, arms, cameras):
    group = h5[f"data/demo_{k}"]
    obs = group["obs"]
    state = np.concatenate([np.concatenate([obs[f"{a}.pose"][:], obs[f"{a}.gripper_width"][:]],
                                           axis=1) for a in arms], axis=1)
    wrench = np.concatenate([obs[f"{a}.wrench"][:] for a in arms], axis=1)
    out = {"observation.state": state, "observation.wrench": wrench,
           "action": group["actions"][:], "timestamps": group["timestamps"][:]}
    for a in arms:
        if f"{a}.contact_normal_force" in obs:
            out[f"observation.{a}.contact_normal_force"] = obs[f"{a}.contact_normal_force"][:]
    for c in cameras:
        out[f"observation.images.{c}"] = obs[f"{c}.rgb"][:]
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("h5", help="the HDF5 dataset that was exported")
    p.add_argument("root", help="the exported LeRobot folder")
    p.add_argument("--out", default=None, help="write the results as JSON here")
    p.add_argument("--video-backend", default="pyav",
                   help="LeRobotDataset's video_backend (default pyav; torchcodec needs FFmpeg's "
                        "shared libraries on the machine)")
    args = p.parse_args(argv)

    import lerobot
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    start = time.perf_counter()
    with open(os.path.join(args.root, "meta", "dipcom_drake.json")) as f:
        meta = json.load(f)
    arms, cameras = meta["arms"], meta["cameras"]
    dataset = LeRobotDataset(repo_id="local/" + os.path.basename(os.path.normpath(args.root)),
                             root=args.root, video_backend=args.video_backend)
    # LeRobot's own arrow table of the frames (what __getitem__ converts to torch).
    raw = dataset.hf_dataset.data
    problems, image_errors, frames = [], {c: [] for c in cameras}, 0
    with h5py.File(args.h5, "r") as h5:
        episodes = sorted(int(name.split("_")[1]) for name in h5["data"])
        if dataset.num_episodes != len(episodes):
            problems.append(f"{dataset.num_episodes} episodes, HDF5 has {len(episodes)}")
        index = 0
        for n, k in enumerate(episodes):
            ref = h5_episode(h5, k, arms, cameras)
            length = len(ref["action"])
            for t in range(length):
                item = dataset[index]
                lowdim = [key for key in ref if key.startswith(("observation.state",
                                                                "observation.wrench", "action"))
                          or key.endswith("contact_normal_force")]
                for key in lowdim:
                    # LeRobot hands out float32 tensors: the float32 of the stored float64.
                    got = item[key].numpy()
                    if not np.array_equal(got, np.asarray(ref[key][t], np.float32)):
                        problems.append(f"episode {n} frame {t}: {key} differs")
                    # The stored value itself, in LeRobot's table, is the HDF5's float64.
                    stored = np.asarray(raw[key][index].as_py(), np.float64)
                    if not np.array_equal(stored, ref[key][t]):
                        problems.append(f"episode {n} frame {t}: stored {key} differs")
                checks = {"frame_index": t, "episode_index": n, "index": index}
                for key, want in checks.items():
                    if int(item[key]) != want:
                        problems.append(f"episode {n} frame {t}: {key} {int(item[key])} != {want}")
                if abs(float(item["timestamp"]) - ref["timestamps"][t]) > 1e-5:
                    problems.append(f"episode {n} frame {t}: timestamp {float(item['timestamp'])}"
                                    f" != {ref['timestamps'][t]}")
                if not item.get("task"):
                    problems.append(f"episode {n} frame {t}: no task string")
                for c in cameras:
                    key = f"observation.images.{c}"
                    # LeRobot gives (3, H, W) float in [0, 1].
                    got = np.round(item[key].numpy().transpose(1, 2, 0) * 255.0)
                    error = np.abs(got - ref[key][t].astype(np.float64))
                    image_errors[c].append((float(error.mean()),
                                            float(np.percentile(error, 99)), float(error.max())))
                index += 1
                frames += 1
        if len(dataset) != index:
            problems.append(f"LeRobotDataset has {len(dataset)} frames, HDF5 {index}")
    images = {}
    for c, errors in image_errors.items():
        e = np.asarray(errors)
        images[c] = {"mean_abs_error_mean": float(e[:, 0].mean()),
                     "mean_abs_error_max": float(e[:, 0].max()),
                     "p99_abs_error_max": float(e[:, 1].max()), "abs_error_max": float(e[:, 2].max())}
        if e[:, 0].max() > MAX_MEAN_ABS_ERROR or e[:, 1].max() > MAX_P99_ABS_ERROR:
            problems.append(f"camera {c}: decoded frames too far from the HDF5's {images[c]}")
    result = {
        "ok": not problems, "frames_checked": frames, "episodes": dataset.num_episodes,
        "fps": dataset.fps, "features": sorted(dataset.features),
        "meta_stats_keys": sorted(dataset.meta.stats) if dataset.meta.stats else [],
        "task": dataset.meta.tasks.index[0], "images": images,
        "image_tolerance": {"mean_abs_error": MAX_MEAN_ABS_ERROR,
                            "p99_abs_error": MAX_P99_ABS_ERROR},
        "problems": problems[:50], "problem_count": len(problems),
        "versions": {"lerobot": getattr(lerobot, "__version__", "?"), "torch": torch.__version__,
                     "python": platform.python_version()},
        "video_backend": args.video_backend, "wall_time_s": time.perf_counter() - start,
    }
    text = json.dumps(result, indent=1)
    print(text)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text + "\n")
    return 0 if result["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())

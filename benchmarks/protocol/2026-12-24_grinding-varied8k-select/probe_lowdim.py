"""How much of the demonstrated grinding target the low-dimensional observation predicts.

    python benchmarks/protocol/2026-12-24_grinding-varied8k-select/probe_lowdim.py outputs/data/grinding40v.h5

For every pressed step (contact normal force > 5 N) of the demonstrations, the target
``lead`` steps ahead relative to the current tcp position is fitted by least squares on a
quadratic expansion of the tcp velocity (two frames, as the policy sees them) and the F/T
force, over episodes 0-37, and scored on the held-out episodes 38-39 (mean error in mm),
beside the error of the mean alone and of the same fit given the true circle centre (the
mean pressed tcp position of the episode: what the wrist image has to supply).
"""

import sys

import h5py
import numpy as np


def features(f, k, lead):
    g = f["data"][f"demo_{k}"]
    p = g["obs/r1.pose"][:, :2]
    w = g["obs/r1.wrench"][:]
    a = g["actions"][:, :2]
    fn = g["obs/r1.contact_normal_force"][:]
    idx = np.arange(1, len(p) - lead)
    idx = idx[fn[idx] > 5.0]
    centre = p[idx].mean(0)
    v = (p[idx] - p[idx - 1]) * 30.0
    lowdim = np.c_[v, w[idx, :3], np.ones(len(idx))]
    oracle = np.c_[lowdim, p[idx] - centre]
    return lowdim, oracle, a[idx + lead] - p[idx]


def quadratic(x):
    return np.c_[x, np.einsum("ni,nj->nij", x[:, :-1], x[:, :-1]).reshape(len(x), -1)]


def main(path):
    with h5py.File(path, "r") as f:
        for lead in (0, 12, 23):
            train = [features(f, k, lead) for k in range(38)]
            held = [features(f, k, lead) for k in (38, 39)]
            for j, name in ((0, "velocity + force"), (1, "+ true centre")):
                x = np.vstack([t[j] for t in train])
                y = np.vstack([t[2] for t in train])
                w, *_ = np.linalg.lstsq(quadratic(x), y, rcond=None)
                xt = np.vstack([t[j] for t in held])
                yt = np.vstack([t[2] for t in held])
                err = np.linalg.norm(quadratic(xt) @ w - yt, axis=1).mean() * 1000
                base = np.linalg.norm(yt - y.mean(0), axis=1).mean() * 1000
                print(f"lead {lead:2d} steps  {name:18s} {err:5.1f} mm   (the mean alone {base:5.1f} mm)")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "outputs/data/grinding40v.h5")

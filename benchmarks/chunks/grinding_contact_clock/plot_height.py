"""Pestle height over one rollout per policy (the paper's "Position Z" figure of grinding).

    python benchmarks/chunks/grinding_contact_clock/plot_height.py OUT.png LABEL=EVAL_DIR[:POLICY[:ROLLOUT]] ...

Each EVAL_DIR is an `evaluate --out` folder (its paths.npz holds the tcp path of every
rollout); POLICY defaults to the folder's only policy, ROLLOUT to 0. The tcp height is drawn
relative to its lowest point of the rollout (pressed in the powder), with the contact force
below it.
"""
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

out, specs = sys.argv[1], sys.argv[2:]
fig, axes = plt.subplots(len(specs), 1, figsize=(10, 1.9 * len(specs)), sharex=True)
axes = np.atleast_1d(axes)
for ax, spec in zip(axes, specs):
    label, rest = spec.split("=", 1)
    parts = rest.split(":")
    folder = parts[0]
    paths = np.load(f"{folder}/paths.npz")
    forces = np.load(f"{folder}/forces.npz")
    policies = sorted({k.split("/")[0] for k in paths.files})
    policy = parts[1] if len(parts) > 1 and parts[1] else policies[0]
    rollout = parts[2] if len(parts) > 2 else "0"
    p = paths[f"{policy}/{rollout}/r1"]
    f = forces[f"{policy}/{rollout}/r1.contact_normal_force"]
    t = np.arange(len(p)) / 30.0
    ax.plot(t, 1000 * (p[:, 2] - p[:, 2].min()), color="tab:blue", lw=1.0)
    ax.set_ylabel("tcp z [mm]", color="tab:blue")
    ax2 = ax.twinx()
    ax2.fill_between(t, 0, f, color="tab:red", alpha=0.25, lw=0)
    ax2.set_ylabel("force [N]", color="tab:red")
    ax2.set_ylim(0, 60)
    ax.set_title(label, fontsize=9, loc="left")
axes[-1].set_xlabel("time [s]")
fig.tight_layout()
fig.savefig(out, dpi=110)
print("wrote", out)

"""Probe: how a grinding checkpoint's chunk reacts to the contact clock on a held-out press.

    python benchmarks/chunks/grinding_contact_clock/clock_probe.py CHECKPOINT

Needs outputs/data/grinding_heldout.h5 (python -m dipcom_drake.collect --task grinding
--episodes 2 --seed 5000 --workers 2 --out outputs/data/grinding_heldout.h5). For three steps
of episode 0 about 4 s into a press, the chunk is predicted (zero start noise) with the clock
set to 0.5-15 s; printed: the chunk's last target height above the current tcp and its z
stiffness at the executed horizon. A policy that reads the clock lifts (+90 mm, 800 N/m) for
long presses; one that does not prints the same numbers in every column.
"""
import sys, numpy as np, torch
torch.set_num_threads(1)
from dipcom_drake.policies import load_policy
from dipcom_drake.data.sampler import WindowDataset
ck = sys.argv[1]
p = load_policy(ck).eval()
ds = WindowDataset("outputs/data/grinding_heldout.h5", To=2, Tp=48)
clock = ds._clock[0]
tc = clock[:, 0]
# pick steps in mid-press where clock ~ 4 s
idx = [i for i in range(1, len(tc)) if 3.9 < tc[i] < 4.05][:3]
for i in idx:
    b = ds.get_batch([ds.sample_index(0, i)])
    obs = {k: v for k, v in b.items() if k.startswith("observation.")}
    z_now = float(b["observation.state"][0, -1, 2])
    row = []
    for c in [0.5, 4.0, 7.0, 8.5, 10.0, 12.0, 15.0]:
        o = dict(obs); cc = obs["observation.contact_clock"].clone(); cc[..., 0] = torch.tensor([c - 1/30, c]); o["observation.contact_clock"] = cc
        a = p.predict_action_chunk(o, noise=torch.zeros(1, 48, 16)).numpy()[0]
        row.append(f"c={c:4.1f}: dz_end={1000*(a[-1,2]-z_now):6.1f}mm kz={a[24,12]:5.0f}")
    print(i, " | ".join(row))

"""What a DIPCOM checkpoint's chunks look like, and how much they depend on the observation.

    python benchmarks/chunks/diagnose.py --checkpoint models/policies/grinding_dipcom \
        --dataset outputs/data/grinding_heldout.h5

On held-out demonstration windows (episode 0, every 60th step from step 300), it prints:
1. step sizes of the sampled chunks, within a decoder token and across token boundaries
   (mm per action step; a demonstration's are alike), the error per token and the spread of
   6 samples per token;
2. the denoiser's clean-chunk prediction at the first DDIM step (t = N - 1, pure-noise input)
   against the demonstrated chunk, per action kind (x-y, z, stiffness), with the window's own
   encoded observation and with another window's: where the two MSEs are equal and near the
   kind's variance, the policy has not learned to read that kind from its observation;
3. a ridge probe of the first action's x-y from the encoded observation (is it there to read?).
Torch and numpy only; about a minute on 2 CPU cores.
"""
import argparse

import numpy as np
import torch

from dipcom_drake.data.sampler import WindowDataset
from dipcom_drake.policies import load_policy

ap = argparse.ArgumentParser()
ap.add_argument("--checkpoint", required=True)
ap.add_argument("--dataset", required=True)
args = ap.parse_args()
torch.set_num_threads(1)
pol = load_policy(args.checkpoint)
h, k = pol.horizons, pol.config.actions_per_token
data = WindowDataset(args.dataset, To=h.To, Tp=h.Tp, episodes=[0], include_failed=True, in_memory=True)
t = np.arange(300, data.episode_lengths[0] - 60, 60)[:24]
batch = data.get_batch(data.sample_index(0, t))
obs = {key: v for key, v in batch.items() if key.startswith("observation.")}
demo = batch["action"].numpy()[..., :3]


def steps(a):
    d = np.linalg.norm(np.diff(a, axis=1), axis=-1) * 1000
    i = np.arange(d.shape[1])
    return d[:, i % k != k - 1].mean(), d[:, i % k == k - 1].mean()


print("1. chunks (%d windows, %d actions per token)" % (len(t), k))
print("   demonstrated: %.2f mm/step within a token, %.2f across token boundaries" % steps(demo))
samples = np.stack([pol.predict_action_chunk(obs, generator=torch.Generator().manual_seed(s)).numpy()[..., :3]
                    for s in range(6)])
print("   predicted:    %.2f mm/step within a token, %.2f across token boundaries" % steps(samples[0]))
err = np.linalg.norm(samples[0] - demo, axis=-1).reshape(len(t), -1, k).mean((0, 2)) * 1000
spread = (np.linalg.norm(samples - samples.mean(0), axis=-1).mean((0, 1)) * 1000).reshape(-1, k).mean(1)
print("   error per token [mm]:        ", np.round(err, 1))
print("   spread of 6 samples [mm]:    ", np.round(spread, 1))

print("2. clean-chunk prediction at t = N - 1, own vs another window's observation (normalized MSE)")
m = pol.model
with torch.no_grad():
    o = pol.prepare_observation(obs)
    mem = m.encode(o)
    B = mem.shape[0]
    # (the denoiser's target: with relative_positions, positions relative to the tcp)
    a0 = pol.prepare_batch({**obs, "action": batch["action"],
                            "action_is_pad": torch.zeros(B, h.Tp, dtype=torch.bool)})["action"]
    n = torch.full((B,), pol.config.num_train_timesteps - 1)
    xt = pol.noise_scheduler.add_noise(a0, torch.randn(a0.shape, generator=torch.Generator().manual_seed(1)), n)
    own, other = m.denoise(xt, n, mem), m.denoise(xt, n, mem.roll(7, 0))
    for name, sl in (("x-y", slice(0, 2)), ("z", slice(2, 3)), ("stiffness", slice(10, 16))):
        e, es = ((own - a0) ** 2)[..., sl].mean().item(), ((other - a0) ** 2)[..., sl].mean().item()
        e0 = ((own - a0) ** 2)[:, :k, sl].mean().item()
        print(f"   {name:9s}: own {e:.4f} (first token {e0:.4f}), another window's {es:.4f}, "
              f"variance {a0[..., sl].var().item():.4f}")

print("3. ridge probe of the first action's x-y from the encoded observation (held-out half)")
data2 = WindowDataset(args.dataset, To=h.To, Tp=h.Tp, episodes=[0, 1], include_failed=True, in_memory=True)
idx = np.concatenate([data2.sample_index(e, np.arange(100, data2.episode_lengths[e] - 60, 5)) for e in (0, 1)])
b2 = data2.get_batch(idx)
with torch.no_grad():
    o2 = pol.prepare_observation({key: v for key, v in b2.items() if key.startswith("observation.")})
    mem2 = m.encode(o2).numpy().reshape(len(idx), -1)
y = pol.normalizer.normalize("action", b2["action"]).numpy()[:, 0, :2]  # absolute x-y
for name, F in (("normalized state", o2["observation.state"].numpy().reshape(len(idx), -1)), ("encoder memory", mem2)):
    F = np.c_[F, np.ones(len(idx))]
    tr = np.arange(len(idx)) % 2 == 0
    w = np.linalg.solve(F[tr].T @ F[tr] + 0.1 * np.eye(F.shape[1]), F[tr].T @ y[tr])
    r = y[~tr] - F[~tr] @ w
    print(f"   from the {name}: R2 {1 - r.var(0).sum() / y[~tr].var(0).sum():.3f}")

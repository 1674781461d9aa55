"""One full-length scripted episode of a task (seed 0), its frames rendered inline and then in a
FrameRenderer's worker: the two records and their frames compared. Prints the real-time factor
of each run and a JSON summary (the `frames/` files here):

    python benchmarks/realtime/2026-12-17_frame-worker/compare_frames.py peg > benchmarks/realtime/2026-12-17_frame-worker/frames/full_peg.txt
"""
import json
import sys

import numpy as np

from dipcom_drake.scenario_load import load_scenario
from dipcom_drake.rollout import run_episode
task = sys.argv[1]
logs = []
for mode in ("inline", "worker"):
    sc = load_scenario(task); sc.driver.kind = "scripted"
    logs.append(run_episode(sc, seed=0, render=mode))
    print(task, mode, "wall", round(logs[-1].wall_time, 2), "rtf", round(logs[-1].duration / logs[-1].wall_time, 3), flush=True)
a, b = logs
out = {"task": task, "steps": len(a.times)}
non_image = [k for k in a.obs if not k.endswith(".rgb")]
out["non_image_obs_identical"] = all(np.array_equal(a.obs[k], b.obs[k]) for k in non_image)
out["actions_identical"] = bool(np.array_equal(a.actions, b.actions))
out["signals_identical"] = all(np.array_equal(a.signals[k], b.signals[k], equal_nan=True) for k in a.signals)
out["metrics_inline"] = a.metrics; out["metrics_worker"] = b.metrics
out["events_identical"] = a.events == b.events
for k in a.obs:
    if k.endswith(".rgb"):
        d = (a.obs[k] != b.obs[k]).any(axis=-1)
        per = d.sum(axis=(1, 2))
        out[k] = {"frames": int(len(per)), "frames_differing": int((per > 0).sum()), "pixels_differing": int(per.sum()), "max_pixels_in_a_frame": int(per.max())}
print(json.dumps(out, indent=1, default=str))

"""Probe: contact faces and wall time per simulated second over a scripted peg episode.

    python benchmarks/realtime/2026-12-17_round-hole-floor/probe_faces.py --task peg --duration 8

No cameras (the demonstrator does not read them). Prints, per 0.5 s window, the mean number of
hydroelastic contact faces (all pairs) and the wall and CPU seconds per simulated second.
"""
import argparse
import time

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.common import RandomGenerator

from dipcom_drake.cell import build_cell, expert_action_source
from dipcom_drake.scenario_load import load_scenario

p = argparse.ArgumentParser()
p.add_argument("--task", default="peg")
p.add_argument("--duration", type=float, default=8.0)
p.add_argument("--seed", type=int, default=0)
a = p.parse_args()
scenario = load_scenario(a.task)
cell = build_cell(scenario, cameras=False,
                  action_source=expert_action_source(scenario, style=0, seed=a.seed))
plant = cell.info.plant
sim = Simulator(cell.diagram)
ctx = sim.get_mutable_context()
cell.diagram.SetRandomContext(ctx, RandomGenerator(a.seed))
sim.Initialize()
pc = plant.GetMyContextFromRoot(ctx)
t, window = 0.0, 0.5
rows = []
while t < a.duration - 1e-9:
    w0, c0 = time.perf_counter(), time.process_time()
    sim.AdvanceTo(t + window)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    res = plant.get_contact_results_output_port().Eval(pc)
    n = sum(res.hydroelastic_contact_info(i).contact_surface().num_faces()
            for i in range(res.num_hydroelastic_contacts()))
    t += window
    rows.append((t, n, wall / window, cpu / window))
    print(f"t {t:4.1f}  faces {n:4d}  wall/sim {wall / window:5.2f}  cpu/sim {cpu / window:5.2f}", flush=True)
r = np.array(rows)
print(f"total wall/sim {r[:, 2].mean():.2f}  cpu/sim {r[:, 3].mean():.2f}  (faces mean {r[:, 1].mean():.0f}); "
      f"after 5 s: cpu/sim {r[r[:, 0] > 5, 3].mean():.2f}, before 4.5 s: {r[r[:, 0] <= 4.5, 3].mean():.2f}")

"""How the eraser's tool lands on the paper, from evaluate's paths.npz and forces.npz.

    python benchmarks/protocol/2026-12-25_eraser-varied-failures/landings.py

A landing: the normal contact force rises above CONTACT_N after at least OFF_S without
contact. For each: the tcp's downward speed over the three samples before it, and the peak
normal force in the PEAK_S after it. Per policy: landings per rollout, speed and peak force
(median, p90, max), how many peaks exceed 25 N (the load at which the sheet can tear on an
edge, tasks/pencil.py), and for the pages whose paper tore, when the rollout's largest force
came and how long after touching down.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from dipcom_drake.toolpaths import landing_onsets, landing_speeds

ROOT = Path(__file__).resolve().parents[3]
CONTACT_N, OFF_S, PEAK_S, TEAR_N = 0.5, 0.2, 0.2, 25.0
RECORDS = {
    "2026-12-24_eraser-demonstrator-varied-select": ["scripted"],
    "2026-12-24_eraser-varied-test": ["eraser_varied_dipcom", "eraser_varied_compact"],
}


def main() -> None:
    for record, policies in RECORDS.items():
        folder = ROOT / "benchmarks" / "protocol" / record
        forces, paths = np.load(folder / "forces.npz"), np.load(folder / "paths.npz")
        with open(folder / "results.csv", newline="") as f:
            rows = list(csv.DictReader(f))
        print(f"## {record}")
        for policy in policies:
            mine = [r for r in rows if r["policy"] == policy]
            speeds, peaks, torn = [], [], []
            for r in mine:
                i = int(r["rollout"])
                force = forces[f"{policy}/{i}/r1.contact_normal_force"]
                z = paths[f"{policy}/{i}/r1"][:, 2]
                rate = len(force) / float(r["sim_time_s"])
                dt, peak = 1.0 / rate, max(1, round(PEAK_S * rate))
                on = force > CONTACT_N
                speeds.extend(landing_speeds(on, z, rate, min_off=OFF_S))
                peaks.extend(force[k:k + peak].max() for k in landing_onsets(on, rate, min_off=OFF_S))
                if float(r["paper_damaged"]) > 0:
                    k = int(np.argmax(force))
                    before = np.nonzero(~on[:k])[0]
                    torn.append((int(r["seed"]), force[k], k * dt, (k - before[-1]) * dt if len(before) else np.nan))
            s, p = 1000 * np.array(speeds), np.array(peaks)
            print(f"{policy}: {len(s) / len(mine):.1f} landings per rollout ({len(s)} in {len(mine)});"
                  f" speed median {np.median(s):.1f}, p90 {np.percentile(s, 90):.1f}, max {s.max():.1f} mm/s;"
                  f" peak force median {np.median(p):.1f}, p90 {np.percentile(p, 90):.1f}, max {p.max():.1f} N;"
                  f" {int((p > TEAR_N).sum())} peaks above {TEAR_N:.0f} N")
            for seed, fmax, t, since in torn:
                print(f"    torn page, seed {seed}: largest force {fmax:.1f} N at {t:.2f} s, {since:.2f} s after touching down")


if __name__ == "__main__":
    main()

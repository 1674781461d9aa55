"""Where the eraser policies press, against where the word is, from evaluate's paths.npz.

    python benchmarks/protocol/2026-12-25_eraser-varied-failures/word_offset.py

For each rollout of the two eraser records below: the word's centre in the world (the
episode's scene, drawn from its seed as the rollout drew it), the arm's start, and the mean
tcp x-y while the tool is low on the paper (tcp z below CONTACT_Z). Prints per record and
policy how far the pressing centre moved from the start towards the word, per world axis:
the slope of (contact - start) on (word - start), 1 = it goes to the word, 0 = it keeps its
start; and per rollout the miss (contact - word) with the % erased.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from dipcom_drake.scenario_load import load_scenario
from dipcom_drake.tasks import TASKS
from dipcom_drake.tasks.eraser import paper_frame
from dipcom_drake.tasks.pencil import PencilParams

ROOT = Path(__file__).resolve().parents[3]
CONTACT_Z = 0.026  # m; the tcp sits about 2.2 cm above the table while the eraser presses
RECORDS = {
    "2026-12-24_eraser-demonstrator-varied-select": (2000, 10, ["scripted"]),
    "2026-12-24_eraser-varied-select": (2000, 10, ["e60v_dipcom_8000:replan_steps=42",
                                                   "e60v_compact_8000:replan_steps=42"]),
    "2026-12-24_eraser-varied-test": (5000, 30, ["eraser_varied_dipcom", "eraser_varied_compact"]),
}


def word_center(scenario) -> np.ndarray:
    """The word's centre on the table (world x-y) for a drawn scenario."""
    p = PencilParams.from_params(scenario.task_config.params)
    return (paper_frame(scenario) @ np.array([p.text_center_x, p.text_center_y, 0.0]))[:2]


def main() -> None:
    base = load_scenario("eraser")
    for record, (first_seed, n, policies) in RECORDS.items():
        folder = ROOT / "benchmarks" / "protocol" / record
        paths = np.load(folder / "paths.npz")
        with open(folder / "results.csv", newline="") as f:
            erased = {(r["policy"], int(r["seed"])): float(r["percent_erased"]) for r in csv.DictReader(f)}
        print(f"## {record} (seeds {first_seed}-{first_seed + n - 1})")
        for policy in policies:
            to_word, moved, rows = [], [], []
            for i in range(n):
                seed = first_seed + i
                scenario = TASKS["eraser"].randomize(base, seed)
                word = word_center(scenario)
                path = paths[f"{policy}/{i}/r1"]
                low = path[path[:, 2] < CONTACT_Z]
                if not len(low):
                    continue
                contact, start = low[:, :2].mean(axis=0), path[0, :2]
                to_word.append(word - start)
                moved.append(contact - start)
                rows.append((seed, scenario.task_config.text, contact - word, erased[(policy, seed)]))
            a, b = np.array(to_word), np.array(moved)
            slope = [np.polyfit(a[:, k], b[:, k], 1)[0] for k in (0, 1)]
            corr = [np.corrcoef(a[:, k], b[:, k])[0, 1] for k in (0, 1)]
            miss_y = np.array([r[2][1] for r in rows])
            pct = np.array([r[3] for r in rows])
            print(f"{policy}: slope x {slope[0]:.2f} (r {corr[0]:.2f}), y {slope[1]:.2f} (r {corr[1]:.2f});"
                  f" |miss y| mean {1000 * np.abs(miss_y).mean():.1f} mm;"
                  f" r(|miss y|, % erased) {np.corrcoef(np.abs(miss_y), pct)[0, 1]:.2f}")
            for seed, text, miss, pct_i in rows:
                print(f"    {seed} {text:<5} miss x {1000 * miss[0]:+6.1f} mm, y {1000 * miss[1]:+6.1f} mm,"
                      f" {pct_i:5.1f} % erased")


if __name__ == "__main__":
    main()

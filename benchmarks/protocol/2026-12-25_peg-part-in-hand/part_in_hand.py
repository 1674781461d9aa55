"""Do the peg policies find a hole that moved in R2's hand? From evaluate's results.csv.

    python benchmarks/protocol/2026-12-25_peg-part-in-hand/part_in_hand.py RECORD [RECORD ...]

RECORD: a folder with an evaluate results.csv of a peg task (round or cuboid: the task named
in its rows). For each rollout the
scene is drawn from its seed as the rollout drew it, and the mating part's slide along R2's
fingers (``InsertionVariation.part_in_hand``, +-15 mm: seen only in the images; R2's pose,
which the policies read, does not show it) is set against the rollout's success and final
lateral error (peg tip off the hole axis). Per policy: success and median error in three
bands of |slide|, and the least-squares slope of the error on |slide| (1: the peg goes where
the hole would be with the part in its nominal place; 0: the slide makes no difference).
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import numpy as np

from dipcom_drake.scenario_load import load_scenario
from dipcom_drake.tasks import TASKS

BANDS_MM = ((0.0, 5.0), (5.0, 10.0), (10.0, 15.0 + 1e-9))
WIDE_BAND_MM = (15.0 + 1e-9, np.inf)  # only on the wider split (slides up to 22.5 mm); shown where present
SLIDE_AXIS = 2  # the slide along the fingers is the grasp offset's z (the tcp frame)
PEG_TASKS = ("peg", "peg_cuboid")  # both mount the mating part the same way in R2's hand


def slide_mm(base, seed: int) -> float:
    """The part's slide in R2's hand for this seed's scene [mm], signed."""
    nominal = base.objects["hole_block"].grasp_position[SLIDE_AXIS]
    drawn = TASKS[base.task].randomize(base, seed).objects["hole_block"].grasp_position[SLIDE_AXIS]
    return 1000.0 * (drawn - nominal)


def report(folder: Path) -> None:
    with open(folder / "results.csv", newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["task"] in PEG_TASKS]
    tasks = sorted({r["task"] for r in rows})
    if len(tasks) != 1:
        raise SystemExit(f"{folder / 'results.csv'}: expected rows of one peg task, found {tasks}")
    base = load_scenario(tasks[0])
    seeds = sorted({int(r["seed"]) for r in rows})
    print(f"## {folder.name} (seeds {seeds[0]}-{seeds[-1]})")
    slides = {s: abs(slide_mm(base, s)) for s in seeds}
    for policy in dict.fromkeys(r["policy"] for r in rows):
        mine = [r for r in rows if r["policy"] == policy]
        s = np.array([slides[int(r["seed"])] for r in mine])
        ok = np.array([float(r["success"]) for r in mine])
        err = np.array([float(r["final_lateral_error_mm"]) for r in mine])
        bands = []
        wide = (s >= WIDE_BAND_MM[0]).any()
        for lo, hi in BANDS_MM + ((WIDE_BAND_MM,) if wide else ()):
            m = (s >= lo) & (s < hi)
            med = f"{np.median(err[m]):.1f}" if m.any() else "-"
            name = f"{lo:.0f}-{hi:.0f} mm" if np.isfinite(hi) else f"> {lo:.0f} mm"
            bands.append(f"|slide| {name}: {ok[m].sum():.0f}/{m.sum()}, error {med} mm")
        slope = np.polyfit(s, err, 1)[0]
        r = np.corrcoef(s, err)[0, 1]
        print(f"{policy}: {ok.sum():.0f}/{len(mine)}; " + "; ".join(bands)
              + f"; slope of error on |slide| {slope:.2f} (r {r:.2f})")


def main(argv: list[str]) -> int:
    if not argv:
        print(__doc__.strip().splitlines()[2], file=sys.stderr)
        return 2
    for arg in argv:
        report(Path(arg))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

"""How the rollouts' style varies, from an evaluate record's paths.npz and forces.npz.

    python benchmarks/protocol/2026-12-25_style-distributions/style.py RECORD [RECORD ...]

RECORD: a folder written by ``dipcom_drake.evaluate`` (grinding or eraser) holding
results.json, paths.npz and forces.npz. Each rollout's tool-path numbers are computed again
with the task's ``path_stats`` rule (``dipcom_drake.results.path_stats``, what evaluate now
writes: press times, circling direction and its consistency, stroke direction) and printed
as results.md's tool-path table, one row per policy of the record (fault conditions left out).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from dipcom_drake.results import path_section, path_stats, path_summary
from dipcom_drake.scenario_load import load_scenario
from dipcom_drake.tasks import TASKS


def policy_rows(folder: Path, results: dict) -> list[dict]:
    """results.md's tool-path rows of the record in `folder`, whose results.json is `results`."""
    task = results["task"]
    rate = load_scenario(task).controller.action_rate
    paths, forces = np.load(folder / "paths.npz"), np.load(folder / "forces.npz")
    rows = []
    for label, policy in results["policies"].items():
        if policy.get("faults"):
            continue
        records = []
        for i in range(policy["summary"]["rollouts"]):
            arms = {k.rsplit("/", 1)[1]: paths[k] for k in paths.files
                    if k.startswith(f"{label}/{i}/")}
            series = {k.rsplit("/", 1)[1]: forces[k] for k in forces.files
                      if k.startswith(f"{label}/{i}/")}
            if arms:
                records.append({"paths": arms,
                                "path_stats": path_stats(TASKS[task].path_stats, arms, series, rate)})
        rows.append({"display": policy["display"],
                     "summary": {"rollouts": len(records), "paths": path_summary(records)}})
    return rows


def main(folders: list[str]) -> None:
    for folder in map(Path, folders):
        results = json.loads((folder / "results.json").read_text())
        seeds = sorted({r["seed"] for p in results["policies"].values() for r in p["rollouts"]})
        print(f"# {folder.name}: {results['task']}, seeds {seeds[0]}-{seeds[-1]}\n")
        print("\n".join(path_section(policy_rows(folder, results), {})[2:3]))
        print()


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    main(sys.argv[1:])

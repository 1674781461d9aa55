"""Simulate one task of the cell.

    python -m dipcom_drake.simulate --task peg
    python -m dipcom_drake.simulate --task grinding --duration 5 --no-meshcat --json out.json
    python -m dipcom_drake.simulate --task eraser --graphviz diagrams/eraser.svg
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

from dipcom_drake.scenario import TASK_NAMES, ScenarioError, load_scenario


def write_graphviz(diagram, path: Path) -> None:
    """Writes the diagram as Graphviz: .dot as text, .svg/.png through `dot` when available."""
    dot = diagram.GetGraphvizString(max_depth=2)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix == ".dot":
        path.write_text(dot)
        return
    fmt = path.suffix.lstrip(".") or "svg"
    try:
        subprocess.run(["dot", f"-T{fmt}", "-o", str(path)], input=dot.encode(), check=True)
    except FileNotFoundError:
        import pydot

        (graph,) = pydot.graph_from_dot_data(dot)
        graph.write(str(path), format=fmt)


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m dipcom_drake.simulate", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="peg", help=f"task name ({', '.join(TASK_NAMES)}) or a "
                   "scenario YAML path (default: peg)")
    p.add_argument("--duration", type=float, default=None,
                   help="simulated seconds (default: 5 s)")
    p.add_argument("--seed", type=int, default=None, help="random seed (default: scenario's)")
    p.add_argument("--no-meshcat", action="store_true", help="do not start Meshcat")
    p.add_argument("--no-cameras", action="store_true", help="leave the cameras out")
    p.add_argument("--realtime", type=float, default=0.0,
                   help="target real-time rate (0 = as fast as possible)")
    p.add_argument("--json", type=Path, default=None, help="write a summary JSON here")
    p.add_argument("--graphviz", type=Path, default=None,
                   help="write the diagram picture (.svg, .png or .dot) and exit")
    p.add_argument("--override", default=None,
                   help="YAML merged over the scenario, e.g. 'controller: {period: 0.002}'")
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        scenario = load_scenario(args.task, overrides=args.override)
    except ScenarioError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.seed is not None:
        scenario.random_seed = args.seed

    from pydrake.common import RandomGenerator
    from pydrake.geometry import StartMeshcat
    from pydrake.systems.analysis import Simulator

    from dipcom_drake.cell import build_cell

    meshcat = None
    if not args.no_meshcat and args.graphviz is None:
        meshcat = StartMeshcat()
        print(f"Meshcat: {meshcat.web_url()}", flush=True)
    cell = build_cell(scenario, meshcat=meshcat, cameras=not args.no_cameras)
    if args.graphviz is not None:
        write_graphviz(cell.diagram, args.graphviz)
        print(f"wrote {args.graphviz}")
        return 0

    duration = args.duration if args.duration is not None else 5.0
    simulator = Simulator(cell.diagram)
    context = simulator.get_mutable_context()
    cell.diagram.SetRandomContext(context, RandomGenerator(scenario.random_seed))
    simulator.set_target_realtime_rate(args.realtime)
    simulator.Initialize()
    start = time.perf_counter()
    simulator.AdvanceTo(duration)
    wall = time.perf_counter() - start
    summary = {
        "task": scenario.task,
        "policy": "hold",
        "seed": scenario.random_seed,
        "sim_time_s": duration,
        "wall_time_s": wall,
        "real_time_factor": duration / wall if wall > 0 else float("inf"),
        "cameras": [] if args.no_cameras else scenario.camera_names,
    }
    print(json.dumps(summary, indent=2))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())

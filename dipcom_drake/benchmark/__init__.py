"""Benchmarks of the whole stack: ``python -m dipcom_drake.benchmark`` (its command line and
sections in ``__main__``), one module per kind of measurement:

    sizes         the sections, their sizes (FULL, QUICK), progress bar and statistics
    machine       the machine a run was measured on
    rollouts      sim, the per-system profiles and closed-loop: episodes timed in this process
    side_by_side  sim and shipped against another checkout (--baseline), in subprocesses
    controller    the 1 kHz controllers and the safety layer
    learning      policy latency, training throughput and pipelines, the dataset sampler
    report        benchmark.md and the --out paths

The names below are what other code imports; ``_timed_rollout``, ``_scripted_cell`` and
``profile_shipped`` are also what the side-by-side probes import from either checkout.
"""

from dipcom_drake.benchmark.controller import bench_controller
from dipcom_drake.benchmark.learning import (
    bench_data, bench_policy, bench_train, bench_train_pipeline,
)
from dipcom_drake.benchmark.machine import machine_info
from dipcom_drake.benchmark.report import markdown, output_paths
from dipcom_drake.benchmark.rollouts import (
    _scripted_cell, _timed_rollout, bench_closed_loop, bench_sim, profile_shipped, profile_sim,
)
from dipcom_drake.benchmark.side_by_side import bench_shipped, bench_sim_side_by_side
from dipcom_drake.benchmark.sizes import EXTRA_SECTIONS, FULL, QUICK, SECTIONS, Sizes


def main(argv=None) -> int:
    """The command line (``dipcom_drake.benchmark.__main__``; imported when called, so that
    ``python -m dipcom_drake.benchmark`` runs that module once)."""
    from dipcom_drake.benchmark.__main__ import main as command_line

    return command_line(argv)

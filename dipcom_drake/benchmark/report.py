"""The benchmark's markdown report (benchmark.md) and where --out writes it."""

from __future__ import annotations

from pathlib import Path


def _fmt(x, digits=3) -> str:
    if x is None:
        return "-"
    if isinstance(x, float):
        return f"{x:.{digits}g}" if abs(x) < 1e4 else f"{x:.0f}"
    return str(x)


def _latency(s: dict | None) -> str:
    return "-" if s is None else f"{_fmt(s['median'])} / {_fmt(s['p95'])}"


def _range(s: dict, digits=3) -> str:
    return f"{_fmt(s['median'], digits)} ({_fmt(s['min'], digits)}-{_fmt(s['max'], digits)})"


def _cameras_cell(r: dict) -> str:
    """A sim row's cameras, with where their frames rendered when a row says it."""
    frames, base = r.get("frames"), r.get("baseline_frames")
    if not frames:
        return str(r["cameras"])
    if base and base != frames:
        return f"{r['cameras']} (baseline {base}, this checkout {frames})"
    return f"{r['cameras']} ({frames})"


def markdown(report: dict) -> str:
    m = report["machine"]
    lines = ["# dipcom_drake benchmark", "",
             f"`{report['command']}`" + (" (quick: smoke-test sizes)" if report["quick"] else ""),
             "", "| machine | |", "|---|---|"]
    for key in ("cpu_model", "cpu_cores_logical", "cpu_cores_usable", "memory_gib", "gpu",
                "python", "drake", "torch", "torch_threads", "numpy", "git_commit",
                "load_average_start", "load_average_end", "date_utc"):
        lines.append(f"| {key} | {_fmt(m.get(key))} |")
    lines += ["", f"Medians of {report['reps']} repetitions (min-max in parentheses).", ""]
    s = report["sections"]

    def table(title, header, rows):
        lines.extend([f"## {title}", "", "| " + " | ".join(header) + " |",
                      "|" + "---|" * len(header)])
        lines.extend("| " + " | ".join(r) + " |" for r in rows)
        lines.append("")

    for name, section in s.items():
        if "error" in section:
            lines += [f"## {name}", "", f"FAILED: `{section['error']}`", ""]
    for name, title in (("sim", "Simulation, scripted demonstrator, side by side with the "
                                 "baseline: real-time factor"),
                        ("shipped", "Closed loop with the shipped DIPCOM (safety layer on), side "
                                    "by side with the baseline: real-time factor")):
        rows = s.get(name, {}).get("rows") or []
        if rows and "ratio" in rows[0]:
            lines.append(f"Baseline: `{s[name].get('baseline')}`")
            lines.append("")
            cpu = "cpu_ratio" in rows[0]
            table(title, ["task", "policy", "cameras", "episode [s]", "baseline",
                          "this checkout", "ratio"]
                  + (["baseline (CPU time)", "this checkout (CPU time)", "ratio (CPU time)"]
                     if cpu else []),
                  [[r["task"], r["policy"], _cameras_cell(r), _fmt(r["sim_s"]),
                    _range(r["baseline_real_time_factor"]) if r["baseline_real_time_factor"]
                    else "-", _range(r["real_time_factor"]), _fmt(r["ratio"], 3)]
                   + ([_range(r["cpu_baseline_real_time_factor"]),
                       _range(r["cpu_real_time_factor"]), _fmt(r["cpu_ratio"], 3)] if cpu else [])
                   for r in rows])
    for name, run_kind in (("sim", "scripted, cameras on"),
                           ("shipped", "closed loop with the shipped DIPCOM")):
        for prof in s.get(name, {}).get("profile", []):
            table(f"Where the time goes: {prof['task']}, {run_kind} "
                  f"(real-time factor {_fmt(prof['real_time_factor'])} in this run)",
                  ["system", "ms per simulated s", "calls per simulated s", "share of wall time"],
                  [[r["system"], _fmt(r["ms_per_sim_s"]), _fmt(r["calls_per_sim_s"]),
                    f"{100 * r['fraction']:.1f} %"] for r in prof["rows"]])
    if "rows" in s.get("sim", {}) and s["sim"]["rows"] and "ratio" not in s["sim"]["rows"][0]:
        table("Simulation, scripted demonstrator: real-time factor",
              ["task", "arms", "cameras rendered", "episode [s]", "real-time factor",
               "build [s]"],
              [[r["task"], str(r["arms"]), _cameras_cell(r), _fmt(r["sim_s"]),
                _range(r["real_time_factor"]), _fmt(r["build_s"], 2)] for r in s["sim"]["rows"]])
    if "rows" in s.get("controller", {}):
        table("Controller cost per 1 kHz period (peg task, both arms)",
              ["systems", "arms", "us per period", "fraction of real time"],
              [[r["systems"], str(r["arms"]), _range(r["us_per_step"]),
                _fmt(r["fraction_of_real_time"], 2)] for r in s["controller"]["rows"]])
    if "rows" in s.get("policy", {}):
        table("Policy chunk latency (cpu preset, 1 camera 96x96, To 2, Tp 48, batch 1)",
              ["policy", "DDIM steps", "parameters", "median [ms]", "p95 [ms]", "chunks",
               "device"],
              [[r["policy"], _fmt(r["ddim_steps"]), _fmt(r["parameters"]),
                _fmt(r["latency_median_ms"]), _fmt(r["latency_p95_ms"]), str(r["chunks"]),
                r["device"]] for r in s["policy"]["rows"]])
    if "rows" in s.get("train", {}):
        table("Training throughput (1 camera 96x96, forward + backward + AdamW)",
              ["policy", "preset", "batch", "parameters", "samples/s", "device"],
              [[r["policy"], r["preset"], str(r["batch_size"]), _fmt(r["parameters"]),
                _range(r["samples_per_s"]), r["device"]] for r in s["train"]["rows"]])
    if "pipelines" in s.get("train", {}):
        p = s["train"]["pipelines"]
        table(f"DIPCOM training pipelines side by side ({p['dataset']}; next batch + forward + "
              "backward + AdamW; speed-up against the first row, medians)",
              ["pipeline", "preset", "batch", "windows/s", "denoising samples/s",
               "speed-up (windows)", "speed-up (denoising samples)", "threads"],
              [[r["pipeline"], r["preset"], str(r["batch_size"]), _range(r["windows_per_s"]),
                _range(r["denoising_samples_per_s"]), f"{r['speedup_windows']:.2f}x",
                f"{r['speedup_denoising_samples']:.2f}x", str(r["threads"])]
               for r in p["rows"]])
    if "rows" in s.get("closed-loop", {}):
        table("Closed loop: DIPCOM drives the cell (chunk latency measured in the loop; "
              f"safety layer {s['closed-loop'].get('safety_layer', 'off').upper()})",
              ["task", "arms", "cameras", "preset", "To/Tp/Ta", "DDIM steps", "episode [s]",
               "torch threads", "real-time factor", "chunk latency median / p95 [ms]"],
              [[r["task"], str(r["arms"]), str(r["cameras"]), r["preset"],
                f"{r['To']}/{r['Tp']}/{r['Ta']}", str(r["ddim_steps"]), _fmt(r["sim_s"]),
                str(r["torch_threads"]), _range(r["real_time_factor"]),
                _latency(r["chunk_latency_ms"])] for r in s["closed-loop"]["rows"]])
    if "rows" in s.get("data", {}):
        table("Dataset sampler (shuffled DataLoader over WindowDataset)",
              ["dataset", "workers", "batch", "windows/s"],
              [[r["dataset"], str(r["num_workers"]), str(r["batch_size"]),
                _range(r["windows_per_s"])] for r in s["data"]["rows"]])
    return "\n".join(lines)


def output_paths(out: str) -> tuple[Path, Path]:
    """(json path, markdown path) of --out."""
    path = Path(out)
    if path.suffix == ".json":
        return path, path.with_suffix(".md")
    return path / "benchmark.json", path / "benchmark.md"

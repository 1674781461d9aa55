"""Evaluation results: aggregation over rollouts and the report writers.

``aggregate(records)`` summarizes one policy's rollout records (as ``evaluate.run_rollout``
returns them); ``task_markdown(results)`` and ``combined_markdown`` write results.md (the
paper's table of the task with ours beside it, per-policy details, faults, tool paths, the
machine and the command), ``write_csv`` results.csv, ``write_force_profiles`` and
``write_paths`` the force and tool-path figures and series. Library code: no entry point here
(``dipcom_drake.evaluate`` runs the rollouts and calls these).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dipcom_drake.progress import real_time_factor
from dipcom_drake.scenario import TASK_NAMES
from dipcom_drake.task_lookup import registered_task


# Aggregation ------------------------------------------------------------------------------------

def _stats(values) -> dict:
    from dipcom_drake.stats import bootstrap_interval

    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], float)
    if v.size == 0:
        return {"mean": None, "sd": None, "min": None, "max": None, "n": 0, "ci95": None}
    return {"mean": float(v.mean()), "sd": float(v.std(ddof=1)) if v.size > 1 else 0.0,
            "min": float(v.min()), "max": float(v.max()), "n": int(v.size),
            "ci95": bootstrap_interval(v)}


def aggregate(records: list[dict]) -> dict:
    """Summary of one policy's rollouts. SD is the sample standard deviation (ddof 1)."""
    names = sorted({k for r in records for k in r["metrics"]})
    metrics = {k: _stats([r["metrics"].get(k) for r in records]) for k in names}
    success = metrics.get("success", {}).get("mean")
    force_keys = sorted({k for r in records for k in r["force"]})
    force = {}
    for key in force_keys:
        per = [r["force"][key] for r in records if key in r["force"]]
        touching = [p["mean_in_contact_N"] for p in per if p["fraction_in_contact"] > 0]
        force[key] = {
            "mean_in_contact_N": float(np.mean(touching)) if touching else 0.0,
            "max_N": float(max(p["max_N"] for p in per)),
            "fraction_in_contact": float(np.mean([p["fraction_in_contact"] for p in per])),
        }
    events = {}
    for r in records:
        for name, count in r["controller_events"].items():
            events[name] = events.get(name, 0) + int(count)
    with_events = sum(any(c > 0 for c in r["controller_events"].values()) for r in records)
    latencies = np.concatenate([np.asarray(r["policy_latency_s"], float) for r in records]) \
        if records else np.zeros(0)
    sim = sum(r["sim_time_s"] for r in records)
    wall = sum(r["wall_time_s"] for r in records)
    from dipcom_drake.stats import rate_with_interval

    rate = rate_with_interval([r["metrics"]["success"] for r in records
                               if r["metrics"].get("success") is not None])
    return {
        "rollouts": len(records),
        "metrics": metrics,
        "success_rate_percent": None if success is None else 100.0 * success,
        "success_ci95_percent": rate["ci95_percent"],
        "force": force,
        "controller_events": events,
        "rollouts_with_controller_events": int(with_events),
        "median_policy_latency_ms": float(1e3 * np.median(latencies)) if latencies.size else None,
        "max_policy_latency_ms": float(1e3 * latencies.max()) if latencies.size else None,
        "policy_queries": int(latencies.size),
        "sim_time_s": sim, "wall_time_s": wall,
        "real_time_factor": real_time_factor(sim, wall),
    }


def path_stats(rule: str | None, paths: dict, forces: dict, rate: float) -> dict:
    """Per-rollout tool-path numbers of the first arm (dipcom_drake.toolpaths) for a task's
    ``Task.path_stats`` rule: "circles", the circle radius while pressed [mm] and the lifts;
    "lifts", the lifts; both: the median downward speed at touchdowns from the air [mm/s];
    None, nothing."""
    from dipcom_drake.toolpaths import circle_radius, count_lifts, landing_speeds

    from dipcom_drake.toolpaths import (contact_phases, stroke_direction, turning_consistency,
                                        turning_direction)

    if rule is None or "r1" not in paths or "r1.contact_normal_force" not in forces:
        return {}
    path = np.asarray(paths["r1"], float)
    in_contact = np.asarray(forces["r1.contact_normal_force"]) > 0.5
    out = {"lifts": count_lifts(in_contact, path[:, 2], rate)}
    speeds = landing_speeds(in_contact, path[:, 2], rate)
    out["landing_speed_mm_s"] = 1000.0 * float(np.median(speeds)) if speeds.size else None
    phases = contact_phases(in_contact, rate)
    out["press_time_s"] = float(np.median(phases)) if phases.size else None
    if rule == "circles":
        radius = circle_radius(path[:, :2], window=int(round(rate)), mask=in_contact)
        out["circle_radius_mm"] = None if radius is None else 1000.0 * radius
        turn = turning_direction(path[:, :2], mask=in_contact)
        out["counter_clockwise"] = None if turn is None else float(turn > 0)
        out["turning_consistency"] = turning_consistency(path[:, :2], in_contact,
                                                         window=int(round(rate)))
    if rule == "lifts":
        direction = stroke_direction(path[:, 0], mask=in_contact)
        out["strokes_toward_plus_x"] = None if direction is None else float(direction > 0)
    return out


def path_summary(records: list[dict]) -> dict:
    """Across one policy's rollouts: the spread of each arm's tcp path [mm] (mean pairwise
    distance at equal fractions of the duration) and the mean of the per-rollout numbers."""
    from dipcom_drake.toolpaths import path_spread

    arms = sorted({arm for r in records for arm in r.get("paths", {})})
    out = {"spread_mm": {}}
    for arm in arms:
        spread = path_spread([r["paths"][arm] for r in records if arm in r.get("paths", {})])
        out["spread_mm"][arm] = None if spread is None else 1000.0 * spread
    keys = sorted({k for r in records for k in r.get("path_stats", {})})
    for key in keys:
        values = [r["path_stats"][key] for r in records if r["path_stats"].get(key) is not None]
        out[key] = float(np.mean(values)) if values else None
        out[f"{key}_sd"] = float(np.std(values, ddof=1)) if len(values) > 1 else None
    return out


# The evaluation protocol: intervals, paired differences, diversity -----------------------------

def paired_comparisons(policies: list[dict], primary: str | None) -> list[dict]:
    """Every DIPCOM-family policy minus every Comp-ACT-family one under the same faults, on
    the seeds both ran: the primary metric's and the success's paired difference
    (dipcom_drake.stats.paired_difference)."""
    from dipcom_drake.stats import paired_difference

    def per_seed(p, key):
        return {r["seed"]: r["metrics"].get(key) for r in p["rollouts"]}

    out = []
    for a in (p for p in policies if p["family"] == "dipcom"):
        for b in (p for p in policies if p["family"] == "compact"):
            if a.get("faults") != b.get("faults"):
                continue
            entry = {"a": a["label"], "b": b["label"], "a_display": a["display"],
                     "b_display": b["display"], "faults": a.get("faults")}
            for key in dict.fromkeys(k for k in (primary, "success") if k):
                difference = paired_difference(per_seed(a, key), per_seed(b, key))
                if difference is not None:
                    entry[key] = difference
            out.append(entry)
    return out


def diversity(policies: list[dict]) -> dict:
    """Each policy's path spread per arm as a multiple of the scripted demonstrators' on the
    same seeds (the paper's observation: DIPCOM varies like the demonstrations)."""
    demos = next((p for p in policies if p["family"] == "scripted" and not p.get("faults")), None)
    if demos is None:
        return {}
    reference = demos["summary"]["paths"].get("spread_mm", {})
    out = {}
    for p in policies:
        spread = p["summary"]["paths"].get("spread_mm", {})
        out[p["label"]] = {arm: (None if spread.get(arm) is None or not reference.get(arm)
                                 else spread[arm] / reference[arm]) for arm in reference}
    return out


def _interval_cell(value, interval, digits: int = 1, unit: str = "") -> str:
    from dipcom_drake.stats import format_interval

    if value is None:
        return "–"
    return f"{value:.{digits}f}{unit} {format_interval(interval, digits)}"


def protocol_section(results: dict) -> list[str]:
    """results.md's intervals, paired differences and diversity."""
    from dipcom_drake.stats import format_interval

    policies = list(results["policies"].values())
    primary = results.get("primary_metric")
    ratios = results.get("diversity") or {}
    rows = []
    for p in policies:
        s = p["summary"]
        m = s["metrics"].get(primary) if primary and primary != "success" else None
        spread = s["paths"].get("spread_mm", {})
        cells = []
        for arm, value in spread.items():
            ratio = ratios.get(p["label"], {}).get(arm)
            cells.append(f"{arm} {'–' if value is None else f'{value:.1f}'}"
                         + ("" if ratio is None else f" ({ratio:.2f}x)"))
        row = [p["display"], s["rollouts"],
               _interval_cell(s["success_rate_percent"], s.get("success_ci95_percent"), 1, "%")]
        if m is not None:
            row.append(_interval_cell(m.get("mean"), m.get("ci95"), 2))
        rows.append(row + [", ".join(cells) or "–"])
    header = ["Policy", "n", "success [Wilson 95 %]"]
    if primary and primary != "success":
        header.append(f"{primary}, mean [bootstrap 95 %]")
    header.append("path spread [mm] (x demonstrators')")
    lines = ["## Intervals", "", f"Seeds: {results.get('split', '-')}.", "",
             _md_table(header, rows), ""]
    pairs = results.get("comparisons") or []
    if pairs:
        prow = []
        for c in pairs:
            for key in dict.fromkeys(k for k in (primary, "success") if k):
                d = c.get(key)
                if d is None:
                    continue
                scale = 100.0 if key == "success" else 1.0
                ci = None if d["ci95"] is None else [scale * v for v in d["ci95"]]
                t = d["sign_test"]
                prow.append([f"{c['a_display']} - {c['b_display']}", key, d["n"],
                             f"{scale * d['mean']:+.2f} {format_interval(ci, 2)}",
                             f"{t['ahead']} / {t['behind']} / {t['ties']}",
                             f"{t['p_value']:.3g}"])
        lines += ["Paired differences on the same seeds (success in points):", "",
                  _md_table(["Pair", "metric", "seeds", "mean difference [bootstrap 95 %]",
                             "ahead / behind / tied", "sign test p"], prow), ""]
    return lines


# Reports ----------------------------------------------------------------------------------------

def _pct(value, digits: int = 2) -> str:
    return "–" if value is None else f"{value:.{digits}f}%"


def _mean_sd(stats: dict | None) -> str:
    if not stats or stats.get("mean") is None:
        return "–"
    return f"{stats['mean']:.2f}% ({stats['sd']:.2f}%)"


def _md_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def paper_table(task: str, policies: list[dict]) -> str:
    """The paper's table of `task` (ours beside the paper's); `policies` are results.json's
    policy entries in order."""
    paper, table = registered_task(task).paper_results, registered_task(task).paper_table
    rows = []
    for p in policies:
        ours, ref = p["summary"], paper.get(p["family"], {})
        n = ours["rollouts"]
        if table == "fine_powder":
            m = ours["metrics"].get("percent_fine")
            rows.append([p["display"], n, _pct(m and m["mean"]), _pct(m and m["sd"]),
                         _pct(ref.get("mean")), _pct(ref.get("sd"))])
        elif table == "erased":
            paper_erased = _mean_sd(ref) if "mean" in ref else "–"
            rows.append([p["display"], n, _mean_sd(ours["metrics"].get("percent_erased")),
                         _pct(ours["success_rate_percent"], 1), paper_erased,
                         _pct(ref.get("success"), 1)])
        else:
            rows.append([p["display"], n, _pct(ours["success_rate_percent"], 1),
                         _pct(ref.get("success"), 1)])
    if table == "fine_powder":
        header = ["Method", "n", "fine powder, mean", "SD", "paper: mean", "paper: SD"]
    elif table == "erased":
        header = ["Method", "n", "erased, mean (SD)", "success rate", "paper: erased, mean (SD)",
                  "paper: success rate"]
    else:
        header = ["Method", "n", "success rate", "paper: success rate"]
    return _md_table(header, rows)


def details_table(policies: list[dict]) -> str:
    rows = []
    for p in policies:
        s = p["summary"]
        force = s["force"].get("r1.contact_normal_force") or next(iter(s["force"].values()), None)
        events = ", ".join(f"{k} {v}" for k, v in s["controller_events"].items() if v) or "none"
        latency = s["median_policy_latency_ms"]
        rows.append([
            p["display"], s["rollouts"], _pct(s["success_rate_percent"], 1),
            "–" if force is None else f"{force['mean_in_contact_N']:.2f}",
            "–" if force is None else f"{force['max_N']:.2f}",
            "–" if force is None else f"{100 * force['fraction_in_contact']:.0f}%",
            f"{events} ({s['rollouts_with_controller_events']} rollouts)",
            "–" if latency is None else f"{latency:.1f}",
            "–" if s["real_time_factor"] is None else f"{s['real_time_factor']:.2f}"])
    header = ["Policy", "n", "success", "mean normal force in contact [N]", "max [N]",
              "time in contact", "controller/safety events", "median latency [ms]", "RTF"]
    return _md_table(header, rows)


def fault_table(policies: list[dict], primary: str) -> str | None:
    """Each policy's primary metric and success rate clean and under each fault condition."""
    by_base: dict[str, list[dict]] = {}
    for p in policies:
        by_base.setdefault(p["label"].split("@", 1)[0], []).append(p)
    rows = []
    for base, entries in by_base.items():
        clean = next((p for p in entries if not p.get("faults")), None)
        for p in entries:
            if not p.get("faults"):
                continue
            s = p["summary"]
            m = s["metrics"].get(primary, {}).get("mean")
            rate = s["success_rate_percent"]
            c_m = c_rate = None
            if clean is not None:
                c_m = clean["summary"]["metrics"].get(primary, {}).get("mean")
                c_rate = clean["summary"]["success_rate_percent"]
            d_rate = "–" if rate is None or c_rate is None else f"{rate - c_rate:+.1f}"
            d_m = "–" if m is None or c_m is None else f"{m - c_m:+.3g}"
            rows.append([clean["display"] if clean else base, f"`{p['faults']}`",
                         "–" if c_m is None else f"{c_m:.3g}", "–" if m is None else f"{m:.3g}",
                         d_m, _pct(c_rate, 1), _pct(rate, 1), d_rate])
    if not rows:
        return None
    header = ["Policy", "faults", f"{primary} clean", f"{primary} faulted", "change",
              "success clean", "success faulted", "change [points]"]
    if primary == "success":  # the metric columns would repeat the success rate
        header, rows = header[:2] + header[5:], [row[:2] + row[5:] for row in rows]
    return _md_table(header, rows)


def fault_section(policies: list[dict], primary: str | None) -> list[str]:
    table = fault_table(policies, primary) if primary else None
    if table is None:
        return []
    return ["## Under faults", "", table, "",
            "Same seeds clean and faulted. Fault specs: see `dipcom_drake.faults` (noise / bias: "
            "wrench noise SD and bias [N]; drop: fraction of dropped camera frames; delay: "
            "inference delay [s]).", ""]


# The tool-path table's per-rollout columns (Task.path_stats keys): (header, kind), where a
# "share" is the percentage of rollouts with the property and a "spread" the mean ± SD over
# rollouts (how the style varies from rollout to rollout, beside the demonstrators').
PATH_COLUMNS = {
    "circle_radius_mm": ("circle radius while pressed [mm]", "mean"),
    "lifts": ("lifts per rollout", "mean"),
    "landing_speed_mm_s": ("landing speed [mm/s]", "mean"),
    "press_time_s": ("press time before a lift [s], mean ± SD", "spread"),
    "counter_clockwise": ("circling counter-clockwise [% of rollouts]", "share"),
    "turning_consistency": ("1-s windows turning the rollout's way [%]", "share"),
    "strokes_toward_plus_x": ("strokes mostly toward +x [% of rollouts]", "share"),
}


def _path_cell(paths: dict, key: str, kind: str) -> str:
    value = paths.get(key)
    if value is None:
        return "–"
    if kind == "share":
        return f"{100.0 * value:.0f}%"
    if kind == "spread":
        sd = paths.get(f"{key}_sd")
        return f"{value:.1f}" + ("" if sd is None else f" ± {sd:.1f}")
    return f"{value:.1f}"


def path_section(policies: list[dict], files: dict) -> list[str]:
    """The tool-path table: spread across rollouts per arm, circle radius and lifts, and how
    the style varies across rollouts (press times, circling direction, stroke direction)."""
    rows, stat_keys = [], []
    for p in policies:
        paths = p["summary"].get("paths") or {}
        stat_keys = stat_keys or [k for k in PATH_COLUMNS if k in paths]
    for p in policies:
        paths = p["summary"].get("paths") or {}
        spread = ", ".join(f"{arm} {'–' if v is None else f'{v:.1f}'}"
                           for arm, v in paths.get("spread_mm", {}).items())
        extra = [_path_cell(paths, k, PATH_COLUMNS[k][1]) for k in stat_keys]
        rows.append([p["display"], str(p["summary"]["rollouts"]), spread or "–", *extra])
    if not rows:
        return []
    notes = {
        "circle_radius_mm": "Circle radius: median distance of the tcp from its own one-second "
                            "moving centre while pressed.",
        "lifts": "Lifts: contact left for at least 0.5 s and 1 cm.",
        "landing_speed_mm_s": "Landing speed: median downward tcp speed over the 0.1 s before "
                              "touching down after at least 0.2 s off (the impact force grows "
                              "with it).",
        "press_time_s": "Press time: a rollout's median contact run of at least 0.5 s, mean ± SD "
                        "over the rollouts.",
        "counter_clockwise": "Circling direction: the tcp's turn about its own centre while "
                             "pressed, seen from above.",
        "turning_consistency": "Windows turning the rollout's way: of the half-overlapping "
                               "1-s windows pressed for at least 90 % of the time, the share "
                               "that turns the way most of them do (100 %: one direction kept; "
                               "near 50 %: it changes from chunk to chunk).",
        "strokes_toward_plus_x": "Stroke direction: the sign of the tcp's x travel while "
                                 "pressed (which end of the word a rollout works from).",
    }
    text = ["Path spread: mean pairwise distance between the rollouts' tcp paths at equal "
            "fractions of the episode (how much the paths vary)."] + [notes[k] for k in stat_keys]
    if any(PATH_COLUMNS[k][1] != "mean" for k in stat_keys):
        text.append("A policy whose style varies like the demonstrators' matches their row's "
                    "shares and SDs.")
    lines = ["## Tool paths", "", _md_table(["Policy", "n", "path spread [mm]",
                                              *[PATH_COLUMNS[k][0] for k in stat_keys]], rows), "",
             " ".join(text), ""]
    if files.get("paths"):
        lines += [f"![tcp paths]({files['paths']})", ""]
    return lines


def machine_line(machine: dict) -> str:
    v = machine["versions"]
    memory = f", {machine['memory_gib']:.0f} GiB" if machine.get("memory_gib") else ""
    load = machine.get("load_average_at_start")
    return (f"{machine['cpu']} ({machine['cpu_count']} cores{memory}), "
            f"GPU: {machine['gpu'] or 'none'}, policies on {machine.get('policy_device') or 'cpu'}; "
            f"{machine['platform']}; Python {v['python']}, "
            f"Drake {v['drake']}, torch {v['torch']}, numpy {v['numpy']}"
            + (f"; load average at start {load[0]:.2f}" if load else ""))


def safety_off_lines(policies: list[dict]) -> list[str]:
    """A warning paragraph naming the policies whose rollouts ran without the safety layer
    (the event episode_log.SAFETY_OFF_EVENT), or nothing."""
    off = [f"{p['display']} ({p['summary']['controller_events']['safety_layer_off']} rollouts)"
           for p in policies if p["summary"]["controller_events"].get("safety_layer_off")]
    return [f"**WARNING: safety layer OFF** for {', '.join(off)}: the policy drove the arms "
            "without it.", ""] if off else []


def task_markdown(results: dict) -> str:
    task = results["task"]
    policies = list(results["policies"].values())
    lines = [f"# Evaluation: {registered_task(task).title}", "",
             f"{results['rollouts']} rollouts per policy, seeds {results['seed']}.."
             f"{results['seed'] + results['rollouts'] - 1} ({results.get('split', 'no split')})"
             f", {results['duration_s']:g} s each; written {results['created']}. Learned "
             "policies as trained (DIPCOM sampled from noise) unless a row names another "
             "deployment.", "",
             "## Results beside the paper's", "", paper_table(task, policies), "",
             f"SD is the sample standard deviation over rollouts. {registered_task(task).paper_note}. "
             "Our demonstrations are the scripted demonstrator (styles cycling 0, 1, 2), not "
             "people.", "",
             *safety_off_lines(policies),
             *protocol_section(results),
             *fault_section(policies, results.get("primary_metric")),
             "## Per policy", "", details_table(policies), "",
             "Normal force: the contact force of the tool on the task surface (the task's "
             "`r1.contact_normal_force`), mean over the steps in contact (> 0.5 N), averaged over "
             "rollouts; max over all rollouts. Latency: wall time of one policy query (chunk). "
             "RTF: simulated time / wall time, including policy inference.", ""]
    files = results["files"]
    if files.get("force_profile"):
        lines += ["## Normal contact force", "",
                  f"![normal contact force]({files['force_profile'][0]})", ""]
    lines += path_section(policies, files)
    extra = [f"- video of rollout 0, {label}: `{path}`" for label, path in files["videos"].items()]
    if files.get("html"):
        extra.append(f"- Meshcat recording: `{files['html']}` (open in a browser)")
    seen = set()
    for p in policies:  # each checkpoint once (a fault row runs the same file as its clean row)
        if p.get("checkpoint_sha256") and p["source"] not in seen:
            seen.add(p["source"])
            extra.append(f"- checkpoint of {p['display'].split(' under faults')[0]}: `{p['source']}`, "
                         f"sha256 `{p['checkpoint_sha256']}`")
    extra += ["- every rollout: `results.csv`; all numbers: `results.json`; force series: "
              "`forces.npz`; scenario: `scenario.yaml`"]
    lines += ["## Files", ""] + extra + ["",
              "## Machine and command", "", machine_line(results["machine"]), "",
              "```", results["command"], "```", ""]
    return "\n".join(lines)


def combined_markdown(all_results: dict[str, dict], command: str, machine: dict) -> str:
    lines = ["# Evaluation of every task", ""]
    # The tasks whose table is a success rate share one, as the paper's insertion tasks do.
    insertion = [t for t in TASK_NAMES if t in all_results and registered_task(t).paper_table == "success"]
    for task, results in all_results.items():
        if task in insertion:
            continue
        lines += [f"## {registered_task(task).title}", "",
                  paper_table(task, list(results["policies"].values())), "",
                  f"Details: [{task}/results.md]({task}/results.md)", ""]
    if insertion:
        families = []
        for t in insertion:
            for p in all_results[t]["policies"].values():
                if p["label"] not in families:
                    families.append(p["label"])
        rows = []
        for t in insertion:
            entries = {p["label"]: p for p in all_results[t]["policies"].values()}
            row = [registered_task(t).title]
            for label in families:
                p = entries.get(label)
                if p is None:
                    row += ["–", "–"]
                    continue
                ref = registered_task(t).paper_results.get(p["family"], {})
                row += [_pct(p["summary"]["success_rate_percent"], 1), _pct(ref.get("success"), 1)]
            rows.append(row)
        header = ["Task"]
        display = {p["label"]: p["display"] for t in insertion
                   for p in all_results[t]["policies"].values()}
        for label in families:
            header += [display[label], "paper"]
        lines += ["## Success rate for bimanual insertion tasks", "", _md_table(header, rows), "",
                  "Details: " + ", ".join(f"[{t}/results.md]({t}/results.md)" for t in insertion),
                  ""]
    lines += ["SD is the sample standard deviation over rollouts; our demonstrations are the "
              "scripted demonstrator.", "", "## Machine and command", "", machine_line(machine),
              "", "```", command, "```", ""]
    return "\n".join(lines)


def write_csv(path: Path, task: str, records: list[dict]) -> None:
    import csv

    metric_names = sorted({k for r in records for k in r["metrics"]})
    event_names = sorted({k for r in records for k in r["controller_events"]})
    header = (["task", "policy", "rollout", "seed", "style"] + metric_names
              + ["mean_force_in_contact_N", "max_force_N", "fraction_in_contact"]
              + [f"events_{n}" for n in event_names]
              + ["median_policy_latency_ms", "sim_time_s", "wall_time_s", "real_time_factor"])
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(header)
        for r in records:
            force = r["force"].get("r1.contact_normal_force") or next(iter(r["force"].values()),
                                                                      {})
            latency = r["policy_latency_s"]
            writer.writerow(
                [task, r["policy"], r["rollout"], r["seed"], "" if r["style"] is None else r["style"]]
                + [r["metrics"].get(k, "") for k in metric_names]
                + [force.get("mean_in_contact_N", ""), force.get("max_N", ""),
                   force.get("fraction_in_contact", "")]
                + [r["controller_events"].get(n, "") for n in event_names]
                + [f"{1e3 * np.median(latency):.3f}" if latency else "", f"{r['sim_time_s']:.3f}",
                   f"{r['wall_time_s']:.3f}",
                   "" if r["real_time_factor"] is None else f"{r['real_time_factor']:.3f}"])


# Figures and series -----------------------------------------------------------------------------

def write_force_profiles(out: Path, task: str, refs, records: list[dict], rate: float) -> list[str]:
    """force_profile[_<arm>].png (mean and SD over each policy's rollouts) and forces.npz (every
    series, "<policy>/<rollout>/<key>"); returns the figure names. `refs`: the PolicyRefs in
    order (label, display, family)."""
    from dipcom_drake.plots import force_profile, plot_force_profiles

    force_keys = sorted({k for r in records for k in r["forces"]})
    arrays, figures = {}, []
    for key in force_keys:
        profiles = {}
        for ref in refs:
            own = [r for r in records if r["policy"] == ref.label and key in r["forces"]]
            for r in own:
                arrays[f"{ref.label}/{r['rollout']}/{key}"] = r["forces"][key]
            profile = force_profile([r["forces"][key] for r in own], rate)
            profile["n"] = len(own)
            profiles[ref.display] = profile
        arm = key.split(".")[0]
        name = "force_profile.png" if arm == "r1" else f"force_profile_{arm}.png"
        plot_force_profiles(profiles, out / name,
                            title=f"{registered_task(task).title}: {arm} normal contact force, "
                                  f"mean and SD over rollouts",
                            families={r.display: r.family for r in refs})
        figures.append(name)
    np.savez_compressed(out / "forces.npz", **arrays)
    return figures


def write_paths(out: Path, task: str, refs, records: list[dict]) -> None:
    """paths.npz (every tcp path, "<policy>/<rollout>/<arm>") and paths.png (r1's, per policy)."""
    from dipcom_drake.toolpaths import plot_paths

    path_arrays = {f"{r['policy']}/{r['rollout']}/{arm}": p for r in records
                   for arm, p in r.get("paths", {}).items()}
    np.savez_compressed(out / "paths.npz", **path_arrays)
    plot_paths(out / "paths.png", {ref.display: [r["paths"]["r1"] for r in records
                                                 if r["policy"] == ref.label and "r1" in r["paths"]]
                                   for ref in refs},
               title=f"{registered_task(task).title}: r1 tcp paths of every rollout")

"""Tool-path statistics (dipcom_drake.toolpaths): spread, circle radius and lifts against hand values."""

import numpy as np
import pytest

from dipcom_drake.toolpaths import (
    circle_radius, count_lifts, landing_speeds, path_spread, plot_paths, resample_path,
)


def test_path_spread_by_hand():
    t = np.linspace(0, 1, 50)[:, None]
    base = np.hstack([t, 0 * t, 0 * t])
    a, b, c = base, base + [0, 0.003, 0], base + [0, 0, 0.004]
    # Pairs: a-b 3 mm, a-c 4 mm, b-c 5 mm -> mean 4 mm.
    assert path_spread([a, b, c]) == pytest.approx(0.004, abs=1e-12)
    # Equal fractions of the duration: a path sampled twice as often is the same path.
    fine = np.hstack([np.linspace(0, 1, 99)[:, None], np.zeros((99, 2))])
    assert path_spread([base, fine]) == pytest.approx(0.0, abs=1e-12)
    assert path_spread([a]) is None
    with pytest.raises(ValueError):
        resample_path(np.zeros((1, 3)))


def test_circle_radius_and_lifts():
    rate = 30.0
    t = np.arange(300) / rate
    radius, period = 0.012, 1.0  # one revolution a second
    centre = np.array([0.5, -0.1]) + 0.001 * t[:, None]  # a slowly drifting centre
    xy = centre + radius * np.stack([np.cos(2 * np.pi * t / period), np.sin(2 * np.pi * t / period)], 1)
    assert circle_radius(xy, window=int(rate * period)) == pytest.approx(radius, rel=0.02)
    assert circle_radius(xy, 30, mask=np.zeros(300, bool)) is None
    # Contact 0-3 s, off 3-4 s (z up 3 cm), on 4-6 s, off 6-6.2 s (too short), on to the end.
    contact = np.ones(300, bool)
    contact[90:120] = False
    contact[180:186] = False
    z = np.where(contact, 0.10, 0.13)
    assert count_lifts(contact, z, rate) == 1
    assert count_lifts(contact, np.full(300, 0.1), rate) == 0  # off but not raised


def test_landing_speeds_by_hand():
    """Two landings from the air at 50 and 200 mm/s (z linear before each touchdown); a
    one-sample contact flicker while pressing is not a landing."""
    rate = 30.0
    z = np.zeros(300)
    contact = np.zeros(300, bool)
    z[:60] = 0.05 * (60 - np.arange(60)) / rate  # descends at 0.05 m/s, touches at sample 60
    contact[60:150] = True
    contact[100] = False  # flicker
    z[150:200] = 0.2 * (200 - np.arange(150, 200)) / rate  # (an instant lift) then 0.2 m/s down
    contact[200:] = True
    np.testing.assert_allclose(landing_speeds(contact, z, rate), [0.05, 0.2])
    assert landing_speeds(np.ones(50, bool), np.zeros(50), rate).size == 0


def test_plot_paths(tmp_path):
    t = np.linspace(0, 1, 30)[:, None]
    paths = {"scripted": [np.hstack([t, t, t]), np.hstack([t, t + 0.01, t])],
             "dipcom": [np.hstack([t, 0 * t, t])]}
    plot_paths(tmp_path / "paths.png", paths)
    assert (tmp_path / "paths.png").stat().st_size > 10_000


def test_evaluate_path_stats_per_task_rule():
    from dipcom_drake.results import path_stats, path_summary
    from dipcom_drake.tasks import TASKS

    rate = 30.0
    t = np.arange(300) / rate
    xy = np.array([0.5, -0.25]) + 0.012 * np.stack([np.cos(2 * np.pi * t), np.sin(2 * np.pi * t)], 1)
    contact = np.ones(300, bool)
    contact[120:150] = False
    path = np.hstack([xy, np.where(contact, 0.04, 0.10)[:, None]])
    forces = {"r1.contact_normal_force": np.where(contact, 15.0, 0.0)}
    stats = path_stats(TASKS["grinding"].path_stats, {"r1": path}, forces, rate)
    assert stats["lifts"] == 1 and stats["circle_radius_mm"] == pytest.approx(12.0, rel=0.03)
    assert stats["landing_speed_mm_s"] == pytest.approx(600.0)  # 6 cm down within the 0.1 s window
    # The circle turns counter-clockwise; it pressed 4 s, lifted, pressed 5 s: median 4.5 s.
    assert stats["counter_clockwise"] == 1.0
    assert stats["press_time_s"] == pytest.approx(4.5)
    assert stats["turning_consistency"] == 1.0  # one direction kept throughout
    eraser = path_stats(TASKS["eraser"].path_stats, {"r1": path}, forces, rate)
    assert set(eraser) == {"lifts", "landing_speed_mm_s", "press_time_s", "strokes_toward_plus_x"}
    reverse = path_stats(TASKS["grinding"].path_stats, {"r1": path * [1, -1, 1]}, forces, rate)
    assert reverse["counter_clockwise"] == 0.0
    assert path_stats(TASKS["peg"].path_stats, {"r1": path}, forces, rate) == {}
    summary = path_summary([{"paths": {"r1": path}, "path_stats": stats},
                            {"paths": {"r1": path + [0, 0.002, 0]}, "path_stats": stats}])
    assert summary["spread_mm"]["r1"] == pytest.approx(2.0) and summary["lifts"] == 1.0


def test_tool_path_table_reports_style_shares_beside_the_demonstrators():
    """results.md's tool-path table: the share of rollouts circling counter-clockwise and the
    press times' mean ± SD, computed from the per-rollout path stats, one row per policy."""
    from dipcom_drake.results import path_section, path_summary

    def policy(display, ccw_flags, press_times):
        records = [{"paths": {"r1": np.zeros((10, 3))},
                    "path_stats": {"lifts": 2.0, "counter_clockwise": float(c), "press_time_s": t}}
                   for c, t in zip(ccw_flags, press_times)]
        return {"display": display, "summary": {"rollouts": len(records),
                                                "paths": path_summary(records)}}

    demos = policy("Demonstrations (scripted)", [1, 0, 1, 0], [6.0, 8.0, 10.0, 8.0])
    learned = policy("DIPCOM", [0, 0, 0, 0], [3.0, 3.0, 3.0, 3.0])
    md = "\n".join(path_section([demos, learned], {}))
    assert "circling counter-clockwise [% of rollouts]" in md and "press time before a lift" in md
    sd = np.std([6.0, 8.0, 10.0, 8.0], ddof=1)
    assert f"| Demonstrations (scripted) | 4 | r1 0.0 | 2.0 | 8.0 ± {sd:.1f} | 50% |" in md
    assert "| DIPCOM | 4 | r1 0.0 | 2.0 | 3.0 ± 0.0 | 0% |" in md
    assert "Stroke direction" not in md  # only the columns the task has are explained


def test_turning_consistency_tells_a_kept_direction_from_one_that_flips():
    from dipcom_drake.toolpaths import turning_consistency, window_turns

    rate = 30
    t = np.arange(20 * rate) / rate
    pressed = np.ones(len(t), bool)
    kept = 0.01 * np.stack([np.cos(2 * np.pi * t), np.sin(2 * np.pi * t)], 1)
    assert turning_consistency(kept, pressed, window=rate) == 1.0
    assert set(window_turns(kept * [1, -1], pressed, window=rate)) == {-1.0}
    # The direction drawn again every 2 s, as from chunks sampled from different modes: each
    # direction holds for 2 s, so about half of the 1-s windows turn either way.
    sign = np.where((t // 2.0) % 2 == 0, 1.0, -1.0)
    angle = np.cumsum(sign) * 2 * np.pi / rate
    flipping = 0.01 * np.stack([np.cos(angle), np.sin(angle)], 1)
    assert 0.45 <= turning_consistency(flipping, pressed, window=rate) <= 0.6
    # Windows not pressed for 90 % of their samples do not count; too few windows: None.
    lifted = pressed.copy()
    lifted[: 19 * rate] = False  # one window left
    assert turning_consistency(kept, lifted, window=rate) is None

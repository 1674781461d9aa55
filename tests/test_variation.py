"""Scene variation from the seed, the seed splits and the protocol's statistics."""

import dataclasses

import numpy as np
import pytest

from dipcom_drake.scenario import ScenarioError, scenario_to_yaml
from dipcom_drake.scenario_load import load_scenario
from dipcom_drake.splits import SPLITS, describe_seeds, split_of_seed, split_seeds
from dipcom_drake.stats import (
    bootstrap_interval, paired_difference, rate_with_interval, sign_test, wilson_interval,
)
from dipcom_drake.tasks import TASKS
from dipcom_drake.tasks.base import randomize_start
from dipcom_drake.tasks.eraser import LETTERS, PAGE_MARGIN, PAPER_SIZE
from dipcom_drake.tasks.pencil import PencilParams
from dipcom_drake.tasks.variation import variation_ranges


def _zero_ranges(task: str, **keep) -> str:
    ranges = {f.name: 0.0 for f in dataclasses.fields(TASKS[task].variation_class)}
    ranges.update(keep)
    return "task_config: {variation: %s}" % ranges


@pytest.mark.parametrize("task", sorted(TASKS))
def test_zero_ranges_reproduce_the_fixed_scenes_bit_for_bit(task):
    # Only the arm start at the first randomized starts' 15 mm: the scenes of before.
    scenario = load_scenario(task, overrides=_zero_ranges(task, arm_start=0.015))
    for seed in (0, 7, 1003, 5000):  # (the test_wide seeds scale every range by 1.5)
        assert scenario_to_yaml(TASKS[task].randomize(scenario, seed)) == \
            scenario_to_yaml(randomize_start(scenario, seed))


@pytest.mark.parametrize("task", sorted(TASKS))
def test_every_range_zero_is_the_nominal_scene(task):
    scenario = load_scenario(task, overrides=_zero_ranges(task))
    out = TASKS[task].randomize(scenario, 42)
    out.random_seed = scenario.random_seed
    assert scenario_to_yaml(out) == scenario_to_yaml(scenario)


def test_grinding_moves_the_mortar_and_changes_the_powder_within_the_ranges():
    scenario = load_scenario("grinding")
    nominal = np.array(scenario.objects["mortar"].position)
    ranges = variation_ranges(TASKS["grinding"].variation_class, scenario)
    places, radii = [], []
    for seed in range(40):
        out = TASKS["grinding"].randomize(scenario, seed)
        places.append(np.array(out.objects["mortar"].position) - nominal)
        radii.append(out.task_config.params["powder_radius"])
    places = np.array(places)
    assert np.abs(places[:, :2]).max() <= ranges.mortar_xy + 1e-12
    assert np.abs(places[:, :2]).max() > 0.8 * ranges.mortar_xy  # the range is used
    assert np.all(places[:, 2] == 0.0)
    r0 = 0.025
    assert min(radii) >= r0 * np.sqrt(0.8) - 1e-12 and max(radii) <= r0 * np.sqrt(1.2) + 1e-12
    assert scenario.task_config.params == {}  # the input is not changed


def test_peg_moves_the_part_in_r2s_hand_and_turns_r2():
    scenario = load_scenario("peg_cuboid")
    nominal = np.array(scenario.objects["hole_block"].grasp_position)
    shifts, yaws = [], []
    for seed in range(30):
        out = TASKS["peg_cuboid"].randomize(scenario, seed)
        shifts.append(np.array(out.objects["hole_block"].grasp_position) - nominal)
        yaws.append(out.arm("r2").initial_tcp_rpy_deg)
    shifts = np.array(shifts)
    # The part slides along the fingers (the tcp's z) and along the hole axis (the tcp's -x),
    # never along the fingers' closing direction (the tcp's y).
    assert np.abs(shifts[:, 1]).max() < 1e-12
    assert 0.01 < np.abs(shifts[:, 2]).max() <= 0.015 + 1e-12
    assert 0.003 < np.abs(shifts[:, 0]).max() <= 0.005 + 1e-12
    assert len({round(y[0], 6) for y in yaws}) == 30


def test_eraser_writes_two_to_four_letters_on_the_page():
    scenario = load_scenario("eraser")
    seen = set()
    for seed in range(40):
        out = TASKS["eraser"].randomize(scenario, seed)
        text = out.task_config.text
        assert 2 <= len(text) <= 4 and set(text) <= set(LETTERS)
        seen.add(len(text))
        params = PencilParams.from_params(out.task_config.params)
        half = 0.5 * params.text_width + abs(params.text_center_x)
        assert half <= 0.5 * PAPER_SIZE[0] - PAGE_MARGIN + 1e-12
        assert 0.7 - 1e-12 <= params.text_darkness <= 1.0
    assert seen == {2, 3, 4}
    fixed = load_scenario("eraser", overrides="task_config: {text: OSX}")
    assert TASKS["eraser"].randomize(fixed, 3).task_config.text == "OSX"


def test_the_wide_split_scales_every_range():
    scenario = load_scenario("peg")
    cls = TASKS["peg"].variation_class
    normal, wide = variation_ranges(cls, scenario, 5000), variation_ranges(cls, scenario, 7000)
    for f in dataclasses.fields(cls):
        assert getattr(wide, f.name) == pytest.approx(1.5 * getattr(normal, f.name))


def test_unknown_or_negative_variation_is_refused_naming_the_key():
    with pytest.raises(ScenarioError, match="task_config.variation.mortar_x"):
        load_scenario("grinding", overrides="task_config: {variation: {mortar_x: 0.01}}")
    with pytest.raises(ScenarioError, match="task_config.variation.mortar_xy"):
        load_scenario("grinding", overrides="task_config: {variation: {mortar_xy: -0.01}}")
    with pytest.raises(ScenarioError, match="variation_scale"):
        load_scenario("peg", overrides="task_config: {variation_scale: .nan}")


def test_splits_do_not_overlap_and_name_their_seeds():
    ranges = sorted((s.first, s.last) for s in SPLITS.values())
    assert all(a[1] < b[0] for a, b in zip(ranges, ranges[1:]))
    assert split_of_seed(5003).name == "test" and split_of_seed(1500) is None
    assert split_seeds("test", 3) == [5000, 5001, 5002]
    with pytest.raises(ValueError, match="do not fit"):
        split_seeds("selection", 1001)
    assert describe_seeds(range(5000, 5050)) == "test 5000-5049"
    assert describe_seeds([1000, 1001]) == "seeds 1000-1001"


def test_collect_refuses_seeds_of_the_evaluation_splits(tmp_path):
    from dipcom_drake.collect import collect
    from dipcom_drake.data.schema import DatasetError

    with pytest.raises(DatasetError, match="test split"):
        collect("peg", 3, str(tmp_path / "x.h5"), seed=4999)
    assert not (tmp_path / "x.h5").exists()


def test_wilson_interval_matches_known_values():
    lo, hi = wilson_interval(10, 10)
    assert lo == pytest.approx(0.7225, abs=1e-4) and hi == 1.0
    lo, hi = wilson_interval(6, 10)
    assert (lo, hi) == pytest.approx((0.3127, 0.8318), abs=1e-4)
    assert wilson_interval(0, 0) is None
    assert rate_with_interval([1, 0, 1, 1])["percent"] == 75.0


def test_sign_test_and_paired_difference():
    # 6 ahead, 2 behind, 2 tied: p = 2 * P(X <= 2 | n = 8) = 0.2891
    t = sign_test([1, 1, 1, 1, 1, 1, -1, -1, 0, 0])
    assert (t["ahead"], t["behind"], t["ties"]) == (6, 2, 2)
    assert t["p_value"] == pytest.approx(0.2890625)
    d = paired_difference({1: 5.0, 2: 7.0, 3: 6.0}, {1: 4.0, 2: 4.0, 3: 6.0, 4: 0.0})
    assert d["n"] == 3 and d["mean"] == pytest.approx(4.0 / 3.0)
    assert bootstrap_interval([1.0, 2.0, 3.0]) == bootstrap_interval([1.0, 2.0, 3.0])
    lo, hi = bootstrap_interval(np.arange(100.0))
    assert lo < 49.5 < hi

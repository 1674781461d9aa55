"""Failures that used to pass unseen: rejected actions reach the controller events,
unknown task parameters and bad command-line values are refused before anything runs, and an
eraser page without marks cannot succeed."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dipcom_drake import simulate
from dipcom_drake.scenario import ScenarioError
from dipcom_drake.scenario_load import load_scenario


def test_actions_the_interpolator_rejects_are_counted_in_the_controller_events():
    """A driver that sends only NaN: the interpolator ignores every sample (the arms hold), and
    the summary's controller_events says so."""
    from pydrake.systems.primitives import ConstantVectorSource

    from dipcom_drake.rollout import run_episode

    scenario = load_scenario("peg")
    size = 16 * len(scenario.active_arms)

    def nan_driver(builder, cell):
        return builder.AddNamedSystem("nan_driver",
                                      ConstantVectorSource(np.full(size, np.nan))).get_output_port()

    log = run_episode(scenario, nan_driver, duration=0.2, cameras=False)
    events = log.summary()["controller_events"]
    interpolator = log.cell.systems["action_interpolator"]
    total = int(interpolator.rejected_output.Eval(interpolator.GetMyContextFromRoot(log.context))[0])
    assert total >= 6  # one per action period (30 Hz) over 0.2 s
    # Counted from the first recorded step, as every other event.
    assert 5 <= events["interpolator.rejected_action"] <= total
    assert events["rejected_target"] == 0  # the controllers never saw a NaN


def test_an_unknown_task_parameter_names_the_file_the_key_and_the_closest_key():
    with pytest.raises(ScenarioError) as e:
        load_scenario("grinding", overrides="task_config: {params: {grind_rat: 5}}")
    message = str(e.value)
    assert "grinding.yaml" in message and "task_config.params.grind_rat" in message
    assert "did you mean 'grind_rate'?" in message
    with pytest.raises(ScenarioError, match="task 'peg' takes none"):
        load_scenario("peg", overrides="task_config: {params: {grind_rate: 5}}")
    # Valid keys still load and reach the task model.
    scenario = load_scenario("eraser", overrides="task_config: {params: {erase_rate: 0.02}}")
    assert scenario.task_config.params == {"erase_rate": 0.02}


@pytest.fixture
def no_simulation(monkeypatch):
    import dipcom_drake.cell
    import dipcom_drake.rollout

    def refuse(*args, **kwargs):
        raise AssertionError("a simulation was built before the flags were checked")

    monkeypatch.setattr(dipcom_drake.rollout, "run_episode", refuse)
    monkeypatch.setattr(dipcom_drake.cell, "build_cell", refuse)


def _peg_checkpoint() -> str:
    from dipcom_drake.policy_runner import SHIPPED_POLICIES_DIR

    path = SHIPPED_POLICIES_DIR / "peg_dipcom"
    if not path.is_dir():
        pytest.skip("no shipped peg DIPCOM checkpoint")
    return str(path)


@pytest.mark.parametrize("argv, message", [
    (["--task", "peg", "--policy", "scripted", "--duration", "-1"], "--duration -1: must be"),
    (["--task", "peg", "--policy", "scripted", "--duration", "nan"], "--duration nan: must be"),
    (["--task", "peg", "--policy", "scripted", "--duration", "inf"], "--duration inf: must be"),
    (["--task", "peg", "--policy", "nonsense"], "--policy nonsense: not default, scripted"),
    (["--task", "grinding", "--policy", "PEG_CHECKPOINT"], "cannot run task 'grinding'"),
    (["--task", "peg", "--policy", "scripted", "--video", "v.mp4", "--video-camera", "nope"],
     "--video-camera nope: task 'peg' has cameras"),
])
def test_bad_flag_values_are_one_line_errors_before_any_simulation(argv, message, no_simulation,
                                                                    capsys):
    argv = [_peg_checkpoint() if a == "PEG_CHECKPOINT" else a for a in argv]
    with pytest.raises(SystemExit) as e:
        simulate.main(argv + ["--no-meshcat"])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert message in err[-1] and err[-1].startswith("python -m dipcom_drake.simulate: error: ")
    if "grinding" in argv:  # names the flag and its value
        assert f"--policy {argv[argv.index('--policy') + 1]}: " in err[-1]


def test_an_eraser_page_without_marks_is_refused_and_never_a_success():
    from dipcom_drake.tasks import pencil

    g0 = np.zeros(10)
    params = pencil.PencilParams()
    assert math.isnan(pencil.percent_erased(np.zeros(20), g0))
    assert math.isnan(pencil.fraction_invisible(np.zeros(20), g0, params))
    assert not pencil.marks_success(np.zeros(20), g0, params)
    blank = np.full((8, 8), 255, np.uint8)
    assert math.isnan(pencil.percent_erased_from_images(blank, blank))

    from dipcom_drake.cell import build_cell

    scenario = load_scenario("eraser", overrides="task_config: {params: {visible_graphite: 2.0}}")
    with pytest.raises(ValueError, match="eraser: no pencil marks at the start"):
        build_cell(scenario, cameras=False)


@pytest.mark.parametrize("fine, refused", [(0.7, True), (1.0, True), (0.69, False)])
def test_a_grinding_start_already_ground_is_refused(fine, refused):
    """Success is reaching 70 % fine powder: a start at or above it would succeed without work."""
    from dipcom_drake.cell import build_cell

    scenario = load_scenario("grinding",
                             overrides=f"task_config: {{params: {{initial_fine_fraction: {fine}}}}}")
    if refused:
        with pytest.raises(ValueError, match=r"initial_fine_fraction .* nothing to grind"):
            build_cell(scenario, cameras=False)
    else:
        build_cell(scenario, cameras=False)


def test_chunks_the_temporal_ensemble_drops_are_counted_in_the_controller_events():
    """The shipped peg DIPCOM with every chunk broken to NaN (faults nan=1): the ensemble drops
    each one (the arms hold), and the summary counts them."""
    from dipcom_drake.rollout import needs_frame_hold, run_episode

    scenario = load_scenario("peg", overrides=f"driver: {{kind: policy, checkpoint: "
                                              f"{_peg_checkpoint()}}}\nfaults: {{nan_chunks: 1}}")
    log = run_episode(scenario, duration=0.5, record_images=False,
                      frame_hold=needs_frame_hold(True, False))
    events = log.summary()["controller_events"]
    ensemble = log.cell.systems["temporal_ensemble"]
    dropped = int(ensemble.GetOutputPort("rejected_chunks").Eval(
        ensemble.GetMyContextFromRoot(log.context))[0])
    assert dropped >= 2  # a query every Ta = 8 steps: t = 0, 0.27 s (and maybe more)
    assert events["ensemble.rejected_chunks"] == dropped
    assert events["interpolator.rejected_action"] == 0 and events["rejected_target"] == 0

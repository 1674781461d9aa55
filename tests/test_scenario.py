"""Strict scenario loading: every task file loads, and bad files fail naming file and key."""

import pytest

from dipcom_drake.scenario import TASK_NAMES, ScenarioError, scenario_to_yaml
from dipcom_drake.scenario_load import load_scenario, load_scenario_text, resolve_scenario_path


@pytest.mark.parametrize("task", TASK_NAMES)
def test_every_task_scenario_loads(task):
    scenario = load_scenario(task)
    assert scenario.task == task
    assert [a.name for a in scenario.arms] == ["r1", "r2"]
    expected_views = {"grinding": 1, "eraser": 2, "peg": 3, "peg_cuboid": 3}[task]
    assert len(scenario.cameras) == expected_views
    expected_arms = {"grinding": ["r1"], "eraser": ["r1"], "peg": ["r1", "r2"],
                     "peg_cuboid": ["r1", "r2"]}[task]
    assert scenario.active_arms == expected_arms


def test_the_task_registry_holds_the_named_scenarios_and_their_facts():
    """scenario.TASK_NAMES (written out for the command lines) is the registry's order, and each
    Task holds the facts the safety layer, recording, collect and evaluate read from it."""
    from dipcom_drake.recording import episode_success
    from dipcom_drake.scenario_load import task_param_names
    from dipcom_drake.tasks import TASKS
    from dipcom_drake.tasks.pencil import PencilParams
    from dipcom_drake.tasks.powder import PowderParams

    assert tuple(TASKS) == TASK_NAMES
    assert {t: TASKS[t].demonstrations for t in TASK_NAMES} == {
        "grinding": 40, "eraser": 60, "peg": 60, "peg_cuboid": 60}
    assert TASKS["grinding"].params_class is PowderParams
    assert TASKS["eraser"].params_class is PencilParams
    assert task_param_names("peg") == () and "grind_rate" in task_param_names("grinding")
    assert [TASKS[t].paper_table for t in TASK_NAMES] == [
        "fine_powder", "erased", "success", "success"]
    for name in TASK_NAMES:
        task = TASKS[name]
        assert task.title and task.paper_note and task.paper_results
        scenario = load_scenario(name)
        assert sorted(task.workspace) == sorted(scenario.active_arms)
        for anchor, lower, upper in task.workspace.values():
            assert anchor == "start" or anchor in scenario.objects
            assert all(lo < hi for lo, hi in zip(lower, upper))
        assert episode_success(name, {"success": 1.0})
        assert not episode_success(name, {"success": 0.0})
        with pytest.raises(KeyError, match="Task.success"):
            episode_success(name, {"percent_fine": 80.0})


@pytest.mark.parametrize("task,arm,low,high", [
    ("grinding", "r1", [300, 100], [800, 150]),
    ("eraser", "r1", [800, 150], [1200, 300]),
    ("peg", "r1", [800, 150], [1200, 300]),
    ("peg", "r2", [200, 100], [800, 150]),
    ("peg_cuboid", "r2", [200, 100], [800, 150]),
])
def test_stiffness_modes_follow_table_1(task, arm, low, high):
    a = load_scenario(task).arm(arm)
    assert a.stiffness_low.position == [low[0]] * 3
    assert a.stiffness_low.rotation == [low[1]] * 3
    assert a.stiffness_high.position == [high[0]] * 3
    assert a.stiffness_high.rotation == [high[1]] * 3


def test_resolved_yaml_round_trips():
    scenario = load_scenario("peg")
    again = load_scenario_text(scenario_to_yaml(scenario))
    assert again == scenario


def _peg_text_with(old, new):
    text = resolve_scenario_path("peg").read_text()
    assert old in text
    return text.replace(old, new, 1)


def test_misspelled_key_names_key_and_file(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text(_peg_text_with("random_seed:", "random_sed:"))
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    message = str(err.value)
    assert str(path) in message and "random_sed" in message and "random_seed" in message


def test_misspelled_nested_key_names_its_path(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text(_peg_text_with("stiffness_low:", "stifness_low:"))
    with pytest.raises(ScenarioError, match=r"arms\[0\]\.stifness_low.*stiffness_low"):
        load_scenario(path)


def test_wrong_type_names_key(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text(_peg_text_with("time_step: 0.002", "time_step: fast"))
    with pytest.raises(ScenarioError, match=r"bad\.yaml.*plant\.time_step must be float"):
        load_scenario(path)


def test_out_of_range_stiffness_is_refused(tmp_path):
    path = tmp_path / "bad.yaml"
    text = resolve_scenario_path("peg").read_text()
    text = text.replace("position: [1200.0, 1200.0, 1200.0]",
                        "position: [1200.0, 1200.0, 9000.0]", 1)
    path.write_text(text)
    with pytest.raises(ScenarioError, match=r"stiffness_high\.position value 9000"):
        load_scenario(path)


def test_missing_file_and_bad_yaml(tmp_path):
    with pytest.raises(ScenarioError, match="not found"):
        load_scenario(tmp_path / "nope.yaml")
    path = tmp_path / "broken.yaml"
    path.write_text("task: [peg\n")
    with pytest.raises(ScenarioError, match="broken.yaml.*not valid YAML"):
        load_scenario(path)


def test_override_merges():
    scenario = load_scenario("peg", overrides="random_seed: 7\nplant: {time_step: 0.002}")
    assert scenario.random_seed == 7 and scenario.plant.time_step == 0.002


@pytest.mark.parametrize("value", ["-0.01", ".nan", "5.0"])
def test_target_twist_time_constant_out_of_range_is_refused(tmp_path, value):
    path = tmp_path / "bad.yaml"
    text = resolve_scenario_path("peg").read_text()
    text = text.replace("controller:\n", f"controller:\n  target_twist_time_constant: {value}\n", 1)
    path.write_text(text)
    with pytest.raises(ScenarioError, match=r"bad\.yaml.*target_twist_time_constant"):
        load_scenario(path)


@pytest.mark.parametrize("task", TASK_NAMES)
def test_a_task_scenario_holds_its_arms_without_safety_or_faults_by_default(task):
    """The driver, safety and faults sections default to what build_cell did without them."""
    scenario = load_scenario(task)
    assert scenario.driver.kind == "hold" and scenario.safety.enabled is None
    assert not scenario.safety_enabled and not scenario.faults.active


@pytest.mark.parametrize("override, message", [
    ("driver: {kind: learned}", "driver.kind 'learned' is not one of hold, scripted, policy"),
    ("driver: {kind: policy}", "driver.checkpoint is empty"),
    ("driver: {ensemble: steps}", "driver.ensemble 'steps' is not one of step, chunk"),
    ("driver: {replan_steps: 0}", "driver.replan_steps must be >= 1"),
    ("driver: {warm_start: 1.0}", "driver.warm_start must be in [0, 1) or null"),
    ("driver: {best_of: 0}", "driver.best_of must be >= 1 or null"),
    ("driver: {latent_scale: 2}", "driver.latent_scale must be in [0, 1] or null"),
    ("safety: {enabled: 1}", "safety.enabled must be bool"),
    ("safety: {max_contact_force: -1}", "safety.max_contact_force must be > 0"),
    ("faults: {nan_chunks: 2}", "faults: fault nan_chunks is a probability"),
    ("faults: {nan: 0.1}", "unknown key 'faults.nan'"),
])
def test_bad_driver_safety_and_fault_sections_name_the_key(override, message):
    with pytest.raises(ScenarioError, match="peg.yaml") as e:
        load_scenario("peg", overrides=override)
    assert message in str(e.value)


def test_a_resolved_run_scenario_round_trips_and_names_what_ran():
    import math

    scenario = load_scenario("peg", overrides="driver: {kind: policy, checkpoint: dipcom, "
                                              "ensemble: chunk}\nfaults: {freeze_at: 1.5}\n"
                                              "safety: {enabled: false}")
    assert scenario.driver.ensemble == "chunk" and scenario.driver.ensemble_k is None
    assert scenario.faults.freeze_duration == math.inf and not scenario.safety_enabled
    assert load_scenario_text(scenario_to_yaml(scenario)) == scenario


def test_simulate_json_holds_the_resolved_scenario(tmp_path):
    from dipcom_drake import simulate

    out = tmp_path / "run.json"
    assert simulate.main(["--task", "peg", "--policy", "scripted", "--style", "1", "--seed", "4",
                          "--duration", "0.1", "--no-meshcat", "--no-cameras", "--faults",
                          "noise=2", "--json", str(out)]) == 0
    import json

    ran = load_scenario_text(json.loads(out.read_text())["scenario"])
    assert (ran.driver.kind, ran.driver.style, ran.random_seed) == ("scripted", 1, 4)
    assert ran.faults.wrench_noise == 2.0 and ran.safety.enabled is False
    # The scenario keeps the configured sensor; the fault's noise is the faults section's.
    assert ran.wrench_sensor == load_scenario("peg").wrench_sensor


@pytest.mark.parametrize("argv", [
    ["--task", "grinding", "--policy", "scripted", "--style", "2", "--seed", "3"],
    ["--task", "peg", "--policy", "dipcom", "--faults", "nan=0.5,noise=2,jitter=0.05"],
])
def test_the_saved_scenario_reruns_the_same_run(argv, tmp_path):
    """What simulate saves is enough to run it again: the same metrics, forces and events."""
    import json

    import dipcom_drake.policies  # noqa: F401  (torch before any rendering: importing
    # torchvision after a VTK camera render in the same process crashes it)
    from dipcom_drake import simulate
    from dipcom_drake.policy_runner import SHIPPED_POLICIES_DIR
    from dipcom_drake.rollout import needs_frame_hold, run_episode

    if "dipcom" in argv and not (SHIPPED_POLICIES_DIR / "peg_dipcom").is_dir():
        pytest.skip("no shipped peg DIPCOM checkpoint")
    out = tmp_path / "run.json"
    assert simulate.main(argv + ["--duration", "0.4", "--no-meshcat", "--json", str(out)]) == 0
    first = json.loads(out.read_text())
    scenario = load_scenario_text(first["scenario"])
    learned = scenario.driver.kind == "policy"
    again = simulate.summary(run_episode(scenario, duration=0.4, record_images=False,
                                frame_hold=needs_frame_hold(learned, False)))
    for key in ("metrics", "force", "controller_events"):
        assert json.loads(json.dumps(again[key], default=float)) == first[key], key


def test_simulate_runs_the_driver_a_scenario_file_names(tmp_path):
    import json

    from dipcom_drake import simulate

    path = tmp_path / "peg_style2.yaml"
    path.write_text(scenario_to_yaml(load_scenario(
        "peg", overrides="driver: {kind: scripted, style: 2}")))
    out = tmp_path / "run.json"
    assert simulate.main(["--task", str(path), "--duration", "0.1", "--no-meshcat",
                          "--no-cameras", "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    assert (result["policy"], result["style"]) == ("scripted", 2)
    # A flag overrides the file.
    assert simulate.main(["--task", str(path), "--policy", "hold", "--duration", "0.1",
                          "--no-meshcat", "--no-cameras", "--json", str(out)]) == 0
    assert load_scenario_text(json.loads(out.read_text())["scenario"]).driver.kind == "hold"


def test_project_path_is_relative_inside_the_project_and_absolute_outside(tmp_path):
    from dipcom_drake.scenario import REPO_ROOT, project_path
    assert project_path(REPO_ROOT / "outputs" / "data" / "grinding.h5") == "outputs/data/grinding.h5"
    assert project_path(tmp_path / "x.h5") == str((tmp_path / "x.h5").resolve())

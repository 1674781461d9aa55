"""The safety layer alone (FixValue + Simulator): every bound holds for any input."""

import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from dipcom_drake.cell import initial_action
from dipcom_drake.kinematics import make_arm_control_model, rotation_log, rpy_deg_transform, solve_ik
from dipcom_drake.layout import matrix_to_r6, robust_r6_to_matrix
from dipcom_drake.scenario import TASK_NAMES
from dipcom_drake.scenario_load import load_scenario
from dipcom_drake.systems.safety import (
    EVENT_NAMES, SafetyConfig, SafetyLayer, WorkspaceBox, safety_config_for,
)
from dipcom_drake.tasks import TASKS

PERIOD = 1e-3


def config_for(scenario, **overrides) -> SafetyConfig:
    """The SafetyConfig a cell gives the scenario's safety layer (its task's workspace)."""
    return safety_config_for(scenario, TASKS[scenario.task].workspace, **overrides)


@pytest.fixture(scope="module")
def peg():
    """The peg scenario (two active arms), its control models and start joint positions."""
    scenario = load_scenario("peg")
    models = {a: make_arm_control_model(scenario.arms_by_name[a], scenario.plant.gravity,
                                        scenario.objects) for a in scenario.active_arms}
    a0 = initial_action(scenario)
    q0 = {}
    for a in scenario.active_arms:
        arm = scenario.arm(a)
        q0[a] = solve_ik(models[a], rpy_deg_transform(arm.initial_tcp_rpy_deg,
                                                      arm.initial_tcp_position), arm.seed_q)
    return scenario, models, a0, q0


class Harness:
    """A SafetyLayer under a Simulator, its inputs fixed step by step."""

    def __init__(self, scenario, models, a0, q0, config=None):
        self.scenario = scenario
        self.arms = scenario.active_arms
        self.config = config or config_for(scenario)
        self.layer = SafetyLayer(self.arms, models, self.config, a0)
        self.simulator = Simulator(self.layer)
        self.context = self.simulator.get_mutable_context()
        self.models = models
        self.q0 = q0
        self.a0 = a0
        self.set_inputs(a0)
        self.simulator.Initialize()
        self.simulator.AdvancePendingEvents()  # (the updates at t = 0)
        self.k = 0

    def set_inputs(self, action, q=None, pose=None, wrench=None):
        layer, ctx = self.layer, self.context
        layer.action_input.FixValue(ctx, np.asarray(action, dtype=float))
        for i, arm in enumerate(self.arms):
            qa = self.q0[arm] if q is None else q[arm]
            X = self.models[arm].tcp_pose(np.nan_to_num(qa)) if pose is None else None
            p9 = (np.concatenate([X.translation(), matrix_to_r6(X.rotation().matrix())])
                  if pose is None else pose[arm])
            layer.inputs[f"{arm}.state_estimated"].FixValue(ctx, np.concatenate([qa, np.zeros(6)]))
            layer.inputs[f"{arm}.pose_measured"].FixValue(ctx, p9)
            w = np.zeros(6) if wrench is None else wrench[arm]
            layer.inputs[f"{arm}.wrench_measured"].FixValue(ctx, w)

    def output(self) -> np.ndarray:
        return self.layer.action_output.Eval(self.context).copy()

    def step(self) -> np.ndarray:
        """Advance to the next control period; return what the controller saw at its update
        there (the layer's output with this step's inputs = what the layer's update stored)."""
        self.k += 1
        self.simulator.AdvanceTo(self.k * PERIOD)
        self.simulator.AdvancePendingEvents()  # (Drake runs the updates at t on the next step)
        return self.context.get_discrete_state_vector().value()[:len(self.a0)].copy()

    def events(self) -> dict:
        counts = self.layer.events_output.Eval(self.context)
        return dict(zip(EVENT_NAMES, counts))


def check_bounds(h: Harness, out: np.ndarray, previous: np.ndarray):
    cfg = h.config
    assert np.all(np.isfinite(out))
    for i, arm in enumerate(h.arms):
        a, b = out[16 * i:16 * (i + 1)], previous[16 * i:16 * (i + 1)]
        box = cfg.workspace[arm]
        assert np.all(a[:3] >= np.asarray(box.lower) - 1e-12)
        assert np.all(a[:3] <= np.asarray(box.upper) + 1e-12)
        R = robust_r6_to_matrix(a[3:9])
        assert R is not None
        assert np.allclose(R.T @ R, np.eye(3), atol=1e-9) and np.linalg.det(R) > 0
        assert np.allclose(a[3:9], matrix_to_r6(R), atol=1e-9)
        assert 0.0 <= a[9] <= 0.085
        assert np.all(a[10:16] >= cfg.stiffness_lower) and np.all(a[10:16] <= cfg.stiffness_upper)
        assert np.linalg.norm(a[:3] - b[:3]) <= cfg.max_target_speed * PERIOD * (1 + 1e-9)
        R_prev = robust_r6_to_matrix(b[3:9])
        cos = np.clip(0.5 * (np.trace(R @ R_prev.T) - 1.0), -1.0, 1.0)
        assert math.acos(cos) <= cfg.max_target_angular_speed * PERIOD + 1e-7


def test_nominal_action_passes_unchanged_and_without_delay(peg):
    scenario, models, a0, q0 = peg
    h = Harness(scenario, models, a0, q0)
    previous = h.output()
    assert np.allclose(previous, a0, atol=1e-12)
    for k in range(20):  # a slow move of both targets: 0.1 m/s
        a = a0.copy()
        a[0] += 1e-4 * (k + 1)
        a[17] -= 1e-4 * (k + 1)
        h.set_inputs(a)
        out = h.step()
        assert np.allclose(out, a, atol=1e-12)  # the same step's input, no delay
        check_bounds(h, out, previous)
        previous = out
    assert all(v == 0 for v in h.events().values())


def test_direct_feedthrough_only_where_declared(peg):
    scenario, models, a0, q0 = peg
    layer = SafetyLayer(scenario.active_arms, models, config_for(scenario), a0)
    action = layer.action_input.get_index()
    assert layer.HasDirectFeedthrough(action, layer.ports["r1.target_pose"].get_index())
    assert layer.HasDirectFeedthrough(layer.inputs["r2.wrench_measured"].get_index(),
                                      layer.ports["r2.stiffness"].get_index())
    assert not layer.HasDirectFeedthrough(action, layer.events_output.get_index())


def test_random_garbage_never_leaves_the_bounds(peg):
    scenario, models, a0, q0 = peg
    h = Harness(scenario, models, a0, q0)
    rng = np.random.default_rng(0)
    specials = np.array([np.nan, np.inf, -np.inf, 1e300, -1e300, 0.0, 1e-300])
    previous = h.output()
    n = len(a0)
    for k in range(300):
        kind = k % 4
        if kind == 0:  # anything at all
            a = rng.standard_normal(n) * 10.0 ** rng.uniform(-3, 12, n)
        elif kind == 1:  # sprinkled specials
            a = a0 + rng.standard_normal(n) * 0.05
            idx = rng.integers(0, n, size=3)
            a[idx] = rng.choice(specials, size=3)
        elif kind == 2:  # far but plausible targets, degenerate rotations
            a = a0.copy()
            a[0:3] += rng.uniform(-2, 2, 3)
            a[3:9] = rng.choice([0.0, 1.0], 6)
            a[10:16] = rng.uniform(-1e4, 1e5, 6)
            a[9] = rng.uniform(-1, 1)
        else:
            a = a0 + rng.standard_normal(n) * 0.02
        q, pose, wrench = None, None, None
        if k % 7 == 0:  # broken measurements too
            q = {arm: q0[arm] + rng.choice([0.0, np.nan, 1e300], 6) for arm in h.arms}
            pose = {arm: rng.choice([0.0, 1.0, np.nan, 1e300], 9) for arm in h.arms}
            wrench = {arm: rng.choice([0.0, np.inf, 500.0], 6) for arm in h.arms}
        elif k % 5 == 0:
            wrench = {arm: rng.normal(0, 80, 6) for arm in h.arms}
        h.set_inputs(a, q=q, pose=pose, wrench=wrench)
        out = h.step()
        check_bounds(h, out, previous)
        previous = out
    events = h.events()
    for name in ("non_finite_action", "invalid_rotation", "invalid_measurement",
                 "stiffness_clamped", "gripper_clamped", "workspace_clamped",
                 "position_rate_limited", "contact_force_limit"):
        assert events[name] > 0, name


def test_rate_limit_holds_and_then_reaches_the_target(peg):
    scenario, models, a0, q0 = peg
    cfg = config_for(scenario, max_target_speed=0.5, max_target_angular_speed=2.0)
    h = Harness(scenario, models, a0, q0, cfg)
    a = a0.copy()
    a[0:3] += [0.05, -0.03, 0.04]  # 7.07 cm: 142 periods at 0.5 mm per period
    angle = 0.3  # rad about world z: 150 periods at 2 mrad per period
    c, s = math.cos(angle), math.sin(angle)
    Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    a[3:9] = matrix_to_r6(Rz @ robust_r6_to_matrix(a0[3:9]))
    h.set_inputs(a)
    previous = h.output()
    steps = 0
    while not np.allclose(previous[:9], a[:9], atol=1e-9) and steps < 400:
        out = h.step()
        check_bounds(h, out, previous)
        previous = out
        steps += 1
    assert 150 <= steps <= 152
    assert np.allclose(previous[:16], a[:16], atol=1e-9)
    events = h.events()
    assert events["position_rate_limited"] in (141, 142) and events["rotation_rate_limited"] >= 149


def test_contact_force_limit_backs_off_then_resumes(peg):
    scenario, models, a0, q0 = peg
    cfg = config_for(scenario, max_contact_force=30.0, backoff_duration=0.05)
    h = Harness(scenario, models, a0, q0, cfg)
    X = models["r1"].tcp_pose(q0["r1"])  # the measured pose (the start pose, to IK tolerance)
    measured = np.concatenate([X.translation(), matrix_to_r6(X.rotation().matrix())])
    press = a0.copy()
    press[2] -= 0.02  # R1 target 2 cm below its tcp: pressing
    no_force = {a: np.zeros(6) for a in h.arms}
    h.set_inputs(press, wrench=no_force)
    for _ in range(40):  # 2 cm at 2 mm per period: reached
        out = h.step()
    assert np.allclose(out, press, atol=1e-12)
    over = {"r1": np.array([0.0, 20.0, 35.0, 0.0, 0.0, 0.0]), "r2": np.zeros(6)}
    h.set_inputs(press, wrench=over)
    out = h.step()
    # Stiffness drops to the back-off stiffness at once; the target heads for the measured pose.
    assert np.allclose(out[10:16], cfg.backoff_stiffness)
    assert np.allclose(out[16:], press[16:])  # the other arm is untouched
    assert out[2] > press[2]
    for _ in range(20):
        out = h.step()
    assert np.allclose(out[:9], measured, atol=1e-9)
    assert h.events()["contact_force_limit"] == 21
    # The force is gone: the back-off holds for backoff_duration, then the target resumes.
    h.set_inputs(press, wrench=no_force)
    for _ in range(45):
        out = h.step()
    assert np.allclose(out[:9], measured, atol=1e-9) and np.allclose(out[10:16], cfg.backoff_stiffness)
    for _ in range(60):
        out = h.step()
    assert np.allclose(out, press, atol=1e-9)
    assert h.events()["contact_force_limit"] == 21


def test_approach_limit_slows_the_descent_in_free_air_only(peg):
    scenario, models, a0, q0 = peg
    with pytest.raises(ValueError, match="max_approach_speed"):
        config_for(scenario, max_approach_speed=0.0)
    cfg = config_for(scenario, max_approach_speed=0.01, approach_contact_force=3.0)
    h = Harness(scenario, models, a0, q0, cfg)
    down = a0.copy()
    down[2] -= 0.02  # R1's target 2 cm below: in free air it descends at 10 mm/s
    down[18] -= 0.02  # and R2's
    free = {a: np.zeros(6) for a in h.arms}
    h.set_inputs(down, wrench=free)
    previous = h.output()
    for _ in range(50):
        out = h.step()
        check_bounds(h, out, previous)
        previous = out
    assert np.allclose(out[[2, 18]], a0[[2, 18]] - 50 * 0.01 * PERIOD, atol=1e-12)
    assert np.allclose(np.delete(out, [2, 18]), np.delete(down, [2, 18]), atol=1e-12)
    assert h.events()["approach_speed_limited"] == 100  # both arms, every step
    # A touch (force at the threshold) lets R1's target go at once, at the rate limit; R2 is
    # still in free air.
    touch = {"r1": np.array([0.0, 0.0, 3.0, 0.0, 0.0, 0.0]), "r2": np.zeros(6)}
    h.set_inputs(down, wrench=touch)
    out = h.step()
    assert out[2] == pytest.approx(previous[2] - cfg.max_target_speed * PERIOD, abs=1e-12)
    assert out[18] == pytest.approx(previous[18] - 0.01 * PERIOD, abs=1e-12)

    def r1_limited():
        counts = h.layer.arm_events_outputs["r1"].Eval(h.context)
        return counts[EVENT_NAMES.index("approach_speed_limited")]

    for _ in range(5):
        out = h.step()
    assert out[2] == pytest.approx(down[2], abs=1e-12) and r1_limited() == 50
    # Rising is never limited, in free air either.
    up = down.copy()
    up[2] += 0.002
    h.set_inputs(up, wrench=free)
    out = h.step()
    assert out[2] == pytest.approx(up[2], abs=1e-12) and r1_limited() == 50
    # Off by default: the same command goes down at the rate limit.
    h0 = Harness(scenario, models, a0, q0)
    h0.set_inputs(down, wrench=free)
    for _ in range(10):
        out = h0.step()
    assert np.allclose(out, down, atol=1e-12) and h0.events()["approach_speed_limited"] == 0


def test_joint_limit_margin_pulls_the_target_back(peg):
    scenario, models, a0, q0 = peg
    cfg = config_for(scenario, max_target_speed=100.0, max_target_angular_speed=100.0,
                            joint_limit_margin=0.2)
    model = models["r1"]
    q = q0["r1"].copy()
    joint = 5  # wrist 3: its limit is +2 pi
    q[joint] = model.q_upper[joint] - 0.1  # inside the margin
    X = model.tcp_pose(q)
    q_further = q.copy()
    q_further[joint] += 0.05  # a target that turns the wrist further toward its limit
    q_further[0] += 0.02
    Xf = model.tcp_pose(q_further)
    a = a0.copy()
    a[0:9] = np.concatenate([Xf.translation(), matrix_to_r6(Xf.rotation().matrix())])
    # A box that admits every pose here: the joint limit alone acts.
    cfg.workspace["r1"] = WorkspaceBox([-2.0] * 3, [2.0] * 3)
    h = Harness(scenario, models, a, {"r1": q, "r2": q0["r2"]}, cfg)
    h.set_inputs(a, q={"r1": q, "r2": q0["r2"]})
    before = h.events()["joint_limit_margin"]  # (the updates at t = 0 counted already)
    out = h.step()
    assert h.events()["joint_limit_margin"] == before + 1
    # The joint-space step toward the output target turns the wrist back out of the margin.
    R = robust_r6_to_matrix(out[3:9])
    e = np.concatenate([rotation_log(R @ X.rotation().matrix().T), out[:3] - X.translation()])
    J = model.tcp_jacobian(q)
    dq = np.linalg.solve(J, e)
    assert dq[joint] == pytest.approx(-0.1, abs=0.005)  # back to the margin (upper - 0.2)
    assert dq[0] == pytest.approx(0.02, abs=0.002)  # the other joints still go where asked
    # Away from the limit the same target passes unchanged.
    q_free = q.copy()
    q_free[joint] = model.q_upper[joint] - 0.5
    h2 = Harness(scenario, models, a, {"r1": q_free, "r2": q0["r2"]}, cfg)
    h2.set_inputs(a, q={"r1": q_free, "r2": q0["r2"]})
    assert np.allclose(h2.step()[:9], a[:9], atol=1e-12)
    assert h2.events()["joint_limit_margin"] == 0


def test_initial_action_is_clamped_into_bounds(peg):
    scenario, models, a0, q0 = peg
    bad = a0.copy()
    bad[0] = 5.0
    bad[10:16] = 1e6
    layer = SafetyLayer(scenario.active_arms, models, config_for(scenario), bad)
    ctx = layer.CreateDefaultContext()
    x = ctx.get_discrete_state_vector().value()
    assert x[0] == config_for(scenario).workspace["r1"].upper[0]
    assert np.all(x[10:16] <= config_for(scenario).stiffness_upper)
    bad[3:9] = 0.0
    with pytest.raises(ValueError, match="degenerate"):
        SafetyLayer(scenario.active_arms, models, config_for(scenario), bad)


# Lowest / highest targets of the scripted demonstrators (from 10-20 s episodes of every task,
# probe of 2026-12-14), which the workspace boxes must contain.
DEMO_TARGET_RANGES = {
    "grinding": {"r1": ([0.458, -0.298, 0.051], [0.542, -0.202, 0.198])},
    "eraser": {"r1": ([0.42, -0.213, 0.006], [0.58, -0.2, 0.063])},
    "peg": {"r1": ([0.492, -0.042, 0.229], [0.501, 0.041, 0.35]),
            "r2": ([0.503, 0.042, 0.186], [0.503, 0.042, 0.186])},
    "peg_cuboid": {"r1": ([0.489, -0.061, 0.314], [0.512, 0.015, 0.322]),
                   "r2": ([0.49, 0.056, 0.163], [0.49, 0.056, 0.167])},
}


@pytest.mark.parametrize("task", TASK_NAMES)
def test_workspace_boxes_contain_starts_and_demonstrations(task):
    scenario = load_scenario(task)
    cfg = config_for(scenario)
    assert sorted(cfg.workspace) == sorted(scenario.active_arms)
    for arm, box in cfg.workspace.items():
        start = np.asarray(scenario.arm(arm).initial_tcp_position)
        assert box.contains(start)
        lo, hi = DEMO_TARGET_RANGES[task][arm]
        # Randomized starts move up to 1.5 cm; keep 3 cm to spare around the demonstrations.
        assert np.all(np.asarray(lo) - 0.03 >= box.lower), (arm, lo, box)
        assert np.all(np.asarray(hi) + 0.03 <= box.upper), (arm, hi, box)
    c = scenario.controller
    assert cfg.stiffness_lower.tolist() == [c.min_translational_stiffness] * 3 + \
        [c.min_rotational_stiffness] * 3
    assert cfg.period == c.period


def test_config_validation():
    with pytest.raises(ValueError, match="max_target_speed"):
        SafetyConfig(max_target_speed=0.0)
    with pytest.raises(ValueError, match="lower"):
        WorkspaceBox([0, 0, 1], [1, 1, 0])
    with pytest.raises(ValueError, match="joint_limit_margin"):
        SafetyConfig(joint_limit_margin=-0.1)
    with pytest.raises(ValueError, match="unknown SafetyConfig fields"):
        config_for(load_scenario("peg"), max_speed=1.0)
    assert SafetyConfig(max_contact_force=math.inf).max_contact_force == math.inf
    cfg = SafetyConfig(workspace={"r1": {"lower": [0, 0, 0], "upper": [1, 1, 1]}})
    assert isinstance(cfg.workspace["r1"], WorkspaceBox)


def test_the_scenarios_safety_settings_reach_the_layer_config():
    scenario = load_scenario("peg", overrides="safety: {max_contact_force: 40.0, "
                                              "backoff_duration: 0.1, joint_limit_margin: 0.2}")
    cfg = config_for(scenario)
    assert (cfg.max_contact_force, cfg.backoff_duration, cfg.joint_limit_margin) == (40.0, 0.1, 0.2)
    # The defaults are the layer's own defaults.
    default, plain = config_for(load_scenario("peg")), SafetyConfig()
    for name in ("max_target_speed", "max_target_angular_speed", "joint_limit_margin",
                 "max_contact_force", "backoff_duration", "max_approach_speed",
                 "approach_contact_force"):
        assert getattr(default, name) == getattr(plain, name), name
    assert default.max_approach_speed == math.inf  # off unless a scenario or deployment sets it


@pytest.mark.parametrize("kind, enabled, expected", [
    ("hold", None, False), ("scripted", None, False), ("policy", None, True),
    ("scripted", True, True), ("policy", False, False)])
def test_the_safety_layer_runs_when_the_scenario_says(kind, enabled, expected):
    scenario = load_scenario("peg")
    scenario.driver.kind, scenario.driver.checkpoint = kind, "dipcom"
    scenario.safety.enabled = enabled
    assert scenario.safety_enabled is expected


def test_scripted_peg_through_the_safety_layer_is_undisturbed():
    from dipcom_drake.cell import build_cell
    from dipcom_drake.rollout import run_episode

    scenario = load_scenario("peg")
    scenario.random_seed = 0
    scenario.driver.kind = "scripted"
    scenario.safety.enabled = True
    log = run_episode(scenario, duration=1.0, cameras=False)
    assert "safety_layer" in build_cell(scenario, cameras=False).systems
    assert log.scenario.safety.enabled is True
    safety = {k: v for k, v in log.events.items() if k.startswith("safety.")}
    assert len(safety) == len(EVENT_NAMES)
    assert all(v == 0 for v in safety.values()), safety

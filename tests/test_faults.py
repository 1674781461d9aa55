"""Fault injection: each fault does what it says; broken policies never reach the plant."""

import dataclasses

import numpy as np
import pytest
from pydrake.common import RandomGenerator
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput
from pydrake.systems.sensors import ImageRgba8U

from dipcom_drake.cell import build_cell, initial_action
from dipcom_drake.faults import (
    FAULT_KEYS, FaultConfig, FaultyPolicy, apply_sensor_faults, garbage_chunk, parse_faults,
)
from dipcom_drake.kinematics import make_arm_control_model, rpy_deg_transform, solve_ik
from dipcom_drake.layout import r6_to_matrix
from dipcom_drake.policies.config import Horizons
from dipcom_drake.scenario_load import load_scenario
from dipcom_drake.systems.action_interpolator import ActionInterpolator
from dipcom_drake.systems.camera_faults import CameraFaults
from dipcom_drake.systems.chunk_jitter import ChunkJitter
from dipcom_drake.systems.impedance_controller import CartesianImpedanceController
from dipcom_drake.systems.policy_system import PolicySystem
from dipcom_drake.systems.safety import EVENT_NAMES, SafetyLayer, safety_config_for
from dipcom_drake.systems.temporal_ensemble import EMPTY_CHUNK, ActionChunk, TemporalEnsemble
from dipcom_drake.tasks import TASKS

ACTION_PERIOD = 1.0 / 30.0


# ------------------------------------------------------------------------------------------------
# Parsing.


def test_parse_the_documented_example():
    f = parse_faults("noise=2,bias=5,drop=0.1,delay=0.033")
    assert (f.wrench_noise, f.wrench_bias, f.frame_drop, f.delay) == (2.0, 5.0, 0.1, 0.033)
    assert f.jitter == 0 and f.nan_chunks == 0 and f.freeze_at < 0
    assert parse_faults(" nan = 0.2 , garbage=0.1, jitter=0.05, freeze=1.5, freeze_for=0.5,"
                        " tnoise=0.1 ") == FaultConfig(
        nan_chunks=0.2, garbage_chunks=0.1, jitter=0.05, freeze_at=1.5, freeze_duration=0.5,
        torque_noise=0.1)
    assert parse_faults("wrench_noise=1").wrench_noise == 1.0  # field names work too
    for empty in ("", "none", "None", None):
        assert parse_faults(empty) == FaultConfig() and not parse_faults(empty).active
    assert set(FAULT_KEYS.values()) == {f.name for f in dataclasses.fields(FaultConfig)}


@pytest.mark.parametrize("text,message", [
    ("nosie=2", r"unknown key 'nosie' \(did you mean 'noise'\?\)"),
    ("noise=abc", r"noise='abc' is not a number"),
    ("noise=nan", r"noise='nan' is not a number"),
    ("noise", r"'noise' is not KEY=VALUE"),
    ("noise=-1", r"noise=-1: fault wrench_noise must be finite and >= 0"),
    ("drop=1.5", r"drop=1.5: fault frame_drop is a probability in \[0, 1\]"),
    ("nan=0.6,garbage=0.6", r"nan_chunks \+ garbage_chunks = 1.2 > 1"),
    ("delay=inf", r"delay=inf: fault delay must be finite"),
    ("noise=1,noise=2", r"key 'noise' given twice"),
    ("freeze_for=0", r"freeze_for=0: fault freeze_duration must be > 0"),
])
def test_parse_errors_name_the_bad_key_or_value(text, message):
    with pytest.raises(ValueError, match=message):
        parse_faults(text)


# ------------------------------------------------------------------------------------------------
# Sensors and run options.


def test_wrench_noise_and_bias_reach_the_station_reading():
    from dipcom_drake.station import make_station

    scenario = load_scenario("grinding")
    scenario.wrench_sensor.tare = False  # the raw reading (the tare is tested in test_station)
    readings = {}
    for text in ("none", "bias=5", "noise=2,tnoise=0.1"):
        faulty = apply_sensor_faults(scenario, parse_faults(text))
        station, _ = make_station(faulty, cameras=False)
        context = station.CreateDefaultContext()
        port = station.GetOutputPort("r1.wrench_measured")
        values = []
        for seed in range(200 if "noise" in text else 1):
            station.SetRandomContext(context, RandomGenerator(seed))
            values.append(port.Eval(context).copy())
        readings[text] = np.array(values)
    assert scenario.wrench_sensor.force_bias == [0.0, 0.0, 0.0]  # the input is not changed
    clean = readings["none"][0]
    assert np.allclose(readings["bias=5"][0] - clean, [0, 0, 5.0, 0, 0, 0], atol=1e-9)
    noisy = readings["noise=2,tnoise=0.1"] - clean
    assert np.allclose(noisy[:, :3].std(axis=0), 2.0, rtol=0.2)
    assert np.allclose(noisy[:, 3:].std(axis=0), 0.1, rtol=0.2)
    assert np.allclose(noisy.mean(axis=0), 0.0, atol=[0.5] * 3 + [0.025] * 3)


def test_sensor_noise_adds_in_quadrature_to_the_scenarios_own():
    scenario = load_scenario("peg")
    scenario.wrench_sensor.force_noise_std = 3.0
    out = apply_sensor_faults(scenario, FaultConfig(wrench_noise=4.0, wrench_bias=-2.0))
    assert out.wrench_sensor.force_noise_std == pytest.approx(5.0)
    assert out.wrench_sensor.force_bias == [0.0, 0.0, -2.0]
    assert scenario.wrench_sensor.force_noise_std == 3.0


def test_the_fault_delay_adds_to_the_drivers_delay():
    scenario = load_scenario("grinding")
    a0 = initial_action(scenario)
    scenario.driver.kind, scenario.driver.delay = "policy", 0.01
    scenario.faults = FaultConfig(delay=0.033)
    policy = _DriftPolicy(a0, Tp=8, Ta=2)
    policy.spec = type("Spec", (), {"arms": ("r1",), "cameras": (), "action_dim": 16})()
    cell = build_cell(scenario, cameras=False, policy=policy)
    assert cell.systems["driver"].delay_steps == 2  # ceil(0.043 s / (1 / 30 s))
    assert cell.scenario.driver.delay == 0.01 and cell.scenario.faults.delay == 0.033
    assert "chunk_jitter" not in cell.systems  # no chunk faults: nothing else inserted
    assert not isinstance(cell.systems["driver"].policy, FaultyPolicy)


# ------------------------------------------------------------------------------------------------
# Broken policies.


class _DriftPolicy:
    """A policy stand-in: chunks that slowly move every arm's target in +x."""

    name = "drift"

    def __init__(self, a0, Tp=8, Ta=4, as_torch=False):
        self.a0 = np.asarray(a0, float)
        self.horizons = Horizons(To=2, Tp=Tp, Ta=Ta)
        self.calls = 0
        self.as_torch = as_torch
        self.was_reset = False

    def reset(self):
        self.was_reset = True

    def predict_action_chunk(self, obs, **kwargs):
        self.calls += 1
        chunk = np.tile(self.a0, (1, self.horizons.Tp, 1))
        for o in range(0, chunk.shape[-1], 16):
            chunk[0, :, o] += 1e-3 * np.arange(self.horizons.Tp)
        if self.as_torch:
            import torch
            return torch.as_tensor(chunk, dtype=torch.float32)
        return chunk


def test_faulty_policy_fractions_are_as_configured_and_seeded():
    a0 = initial_action(load_scenario("peg"))
    config = FaultConfig(nan_chunks=0.2, garbage_chunks=0.3)
    policy = FaultyPolicy(_DriftPolicy(a0), config, seed=7)
    chunks = [policy.predict_action_chunk({}) for _ in range(1000)]
    assert policy.wrapped.calls == 1000  # the wrapped policy is always queried
    nan = sum(np.isnan(c).all() for c in chunks)
    garbage = sum(np.isfinite(c).all() and not np.allclose(c[0, 0], a0) for c in chunks)
    assert policy.counts == {"ok": 1000 - nan - garbage, "nan": nan, "garbage": garbage}
    assert abs(nan - 200) < 40 and abs(garbage - 300) < 45
    # Deterministic in (seed, call index); reset restarts the sequence.
    kinds = [policy.chunk_kind(i) for i in range(20)]
    policy.reset()
    assert policy.wrapped.was_reset
    again = [policy.predict_action_chunk({}) for _ in range(20)]
    assert [("nan" if np.isnan(c).all() else "ok" if np.allclose(c[0, 0], a0) else "garbage")
            for c in again] == kinds
    assert np.array_equal(again[kinds.index("garbage")], chunks[kinds.index("garbage")])
    other = FaultyPolicy(_DriftPolicy(a0), config, seed=8)
    assert [other.chunk_kind(i) for i in range(20)] != kinds
    # Attributes are the wrapped policy's.
    assert policy.horizons.Tp == 8 and policy.name == "drift"


def test_faulty_policy_answers_torch_with_torch():
    import torch

    a0 = initial_action(load_scenario("grinding"))
    policy = FaultyPolicy(_DriftPolicy(a0, as_torch=True), FaultConfig(nan_chunks=1.0), seed=0)
    chunk = policy.predict_action_chunk({})
    assert isinstance(chunk, torch.Tensor) and chunk.dtype == torch.float32
    assert torch.isnan(chunk).all() and chunk.shape == (1, 8, 16)


def test_garbage_chunks_are_finite_and_wild():
    rng = np.random.default_rng(0)
    g = garbage_chunk((1, 48, 32), rng)
    assert np.isfinite(g).all() and np.abs(g).max() > 1e5


# ------------------------------------------------------------------------------------------------
# Camera frames.


def _image(value: int) -> ImageRgba8U:
    image = ImageRgba8U(4, 3)
    image.mutable_data[:] = value
    return image


def _run_camera(config, seed=0, frames=60, offset=0.0):
    """Frame k's input has every pixel = k; returns the delivered values, frame by frame."""
    system = CameraFaults(config, fps=30.0, seed=seed, offset=offset)
    simulator = Simulator(system)
    context = simulator.get_mutable_context()
    system.image_input.FixValue(context, _image(0))
    simulator.Initialize()
    delivered = []
    for k in range(frames):
        system.image_input.FixValue(context, _image(k % 256))
        simulator.AdvanceTo(k / 30.0 + offset + 1e-6)  # (runs the update of frame k)
        delivered.append(int(system.image_output.Eval(context).data[0, 0, 0]))
    return delivered, int(system.faulty_output.Eval(context)[0])


def test_camera_without_faults_passes_frames_through_without_delay():
    delivered, faulty = _run_camera(FaultConfig())
    assert delivered == list(range(60)) and faulty == 0


def test_camera_drops_repeat_the_last_delivered_frame():
    delivered, faulty = _run_camera(FaultConfig(frame_drop=0.3), seed=3, frames=300)
    dropped = [k for k in range(1, 300) if delivered[k] != k % 256]
    assert faulty == len(dropped)
    assert abs(len(dropped) - 90) < 25
    for k in dropped:  # a dropped frame shows the frame delivered before it
        assert delivered[k] == delivered[k - 1]
    assert delivered[0] == 0  # the first frame always arrives
    again, _ = _run_camera(FaultConfig(frame_drop=0.3), seed=3, frames=300)
    assert again == delivered
    other, _ = _run_camera(FaultConfig(frame_drop=0.3), seed=4, frames=300)
    assert other != delivered


def test_camera_faults_follow_the_readers_offset():
    # The cell's policy reads one plant step after each tick (when the first frame exists).
    plain, _ = _run_camera(FaultConfig(frame_drop=0.3), seed=3, frames=100)
    shifted, _ = _run_camera(FaultConfig(frame_drop=0.3), seed=3, frames=100, offset=1e-3)
    assert shifted == plain  # the same frames dropped, each read at k T + offset
    with pytest.raises(ValueError, match="offset"):
        CameraFaults(FaultConfig(), fps=30.0, offset=0.05)


def test_camera_freeze_holds_one_frame_for_its_duration():
    delivered, faulty = _run_camera(FaultConfig(freeze_at=0.5, freeze_duration=0.5))
    # Frames 15..29 (t in [0.5, 1.0)) show frame 14; from frame 30 on the camera is live again.
    assert delivered[:15] == list(range(15))
    assert delivered[15:30] == [14] * 15
    assert delivered[30:] == list(range(30, 60))
    assert faulty == 15
    forever, _ = _run_camera(FaultConfig(freeze_at=1.0))
    assert forever[30:] == [29] * 30


# ------------------------------------------------------------------------------------------------
# Chunk timing.


class _ChunkEveryStep(LeafSystem):
    """A PolicySystem stand-in: a new chunk starting at step n every `every` steps, as state."""

    def __init__(self, every=2):
        super().__init__()
        self._every = every
        self._index = self.DeclareAbstractState(AbstractValue.Make(EMPTY_CHUNK))
        self.DeclarePeriodicUnrestrictedUpdateEvent(ACTION_PERIOD, 0.0, self.Update)
        self.chunk_output = self.DeclareStateOutputPort("chunk", self._index)

    def Update(self, context, state):
        step = int(round(context.get_time() / ACTION_PERIOD))
        if step % self._every == 0:
            state.get_mutable_abstract_state(self._index).set_value(
                ActionChunk(step, np.full((8, 16), float(step))))


def _run_jitter(jitter, steps=60, seed=0):
    builder = DiagramBuilder()
    source = builder.AddSystem(_ChunkEveryStep())
    system = builder.AddSystem(ChunkJitter(jitter, ACTION_PERIOD, seed=seed))
    builder.Connect(source.chunk_output, system.chunk_input)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    source_context = source.GetMyContextFromRoot(simulator.get_context())
    simulator.Initialize()
    seen, upstream = [], []
    for n in range(steps):
        # What a reader's update at step n gets: the jitter output from the states before
        # step n's updates (read just before them), and the chunk the source had then.
        upstream.append(source.chunk_output.Eval(source_context).start_step)
        simulator.AdvanceTo(n * ACTION_PERIOD + 1e-6)  # (runs the updates of step n)
        context = system.GetMyContextFromRoot(simulator.get_context())
        seen.append(context.get_abstract_state(0).get_value().released.start_step)
    return seen, upstream, system


def test_jitter_zero_changes_nothing():
    seen, upstream, _ = _run_jitter(0.0)
    assert seen == upstream


def test_jitter_delays_each_chunk_by_its_seeded_extra_steps():
    seen, upstream, system = _run_jitter(0.1)  # up to 3 extra action steps
    extras = {}
    for n, start in enumerate(upstream):
        if start >= 0 and start not in extras:
            extras[start] = n  # the step the chunk arrived at the jitter system
    for start, arrival in extras.items():
        release = arrival + system.extra_steps(start)
        if release < len(seen) and all(
                not (s > start and arrival_s + system.extra_steps(s) <= release)
                for s, arrival_s in extras.items()):
            assert seen[release] == start  # shown exactly at its release step
            assert start not in seen[:release]
    assert {system.extra_steps(s) for s in extras} <= {0, 1, 2, 3}
    assert len({system.extra_steps(s) for s in extras}) > 1
    # Never goes back to an older chunk.
    assert all(b >= a for a, b in zip(seen, seen[1:]))


# ------------------------------------------------------------------------------------------------
# A garbage-emitting policy, through the safety layer and the controllers: never a bad command.


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_garbage_policy_through_safety_never_commands_out_of_bounds():
    scenario = load_scenario("peg")
    arms = scenario.active_arms
    a0 = initial_action(scenario)
    config = FaultConfig(nan_chunks=0.2, garbage_chunks=0.5, jitter=0.05)
    policy = FaultyPolicy(_DriftPolicy(a0, Tp=8, Ta=2), config, seed=1)
    safety = safety_config_for(scenario, TASKS[scenario.task].workspace)
    models = {a: make_arm_control_model(scenario.arms_by_name[a], scenario.plant.gravity,
                                        scenario.objects) for a in arms}

    builder = DiagramBuilder()
    policy_system = builder.AddSystem(PolicySystem(policy, arms, [], ACTION_PERIOD, 2, 2))
    jitter = builder.AddSystem(ChunkJitter(config.jitter, ACTION_PERIOD, seed=1))
    ensemble = builder.AddSystem(TemporalEnsemble(len(a0), ACTION_PERIOD, a0))
    interpolator = builder.AddSystem(ActionInterpolator(arms, ACTION_PERIOD, a0))
    layer = builder.AddSystem(SafetyLayer(arms, models, safety, a0))
    builder.Connect(policy_system.chunk_output, jitter.chunk_input)
    builder.Connect(jitter.chunk_output, ensemble.chunk_input)
    builder.Connect(ensemble.action_output, interpolator.action_input)
    builder.Connect(interpolator.action_output, layer.action_input)
    loggers = {"safe": LogVectorOutput(layer.action_output, builder, publish_period=1e-3),
               "raw": LogVectorOutput(interpolator.action_output, builder, publish_period=1e-3)}
    for i, arm in enumerate(arms):
        X = rpy_deg_transform(scenario.arm(arm).initial_tcp_rpy_deg,
                              scenario.arm(arm).initial_tcp_position)
        q = solve_ik(models[arm], X, scenario.arm(arm).seed_q)
        pose = np.asarray(a0[16 * i:16 * i + 9])
        measured = {"state_estimated": np.concatenate([q, np.zeros(6)]), "pose_measured": pose,
                    "wrench_measured": np.array([0.0, 0.0, 3.0, 0.0, 0.0, 0.0]),
                    "gripper_width_measured": [0.02]}
        for name, value in measured.items():
            source = builder.AddSystem(ConstantVectorSource(np.asarray(value, float)))
            if name != "gripper_width_measured":
                builder.Connect(source.get_output_port(), layer.inputs[f"{arm}.{name}"])
            if name != "state_estimated":
                builder.Connect(source.get_output_port(), policy_system.inputs[f"{arm}.{name}"])
        controller = builder.AddSystem(CartesianImpedanceController(
            models[arm], scenario.controller, q, a0[16 * i:16 * i + 9], a0[16 * i + 10:16 * i + 16]))
        builder.Connect(layer.ports[f"{arm}.target_pose"], controller.target_input)
        builder.Connect(layer.ports[f"{arm}.stiffness"], controller.stiffness_input)
        state = builder.AddSystem(ConstantVectorSource(np.concatenate([q, np.zeros(6)])))
        builder.Connect(state.get_output_port(), controller.state_input)
        loggers[f"{arm}.tau"] = LogVectorOutput(controller.actuation_output, builder,
                                                publish_period=1e-3)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.Initialize()
    simulator.AdvanceTo(1.0)
    root = simulator.get_context()
    logs = {k: v.FindLog(root).data().T for k, v in loggers.items()}

    assert policy.counts["garbage"] > 3 and policy.counts["nan"] > 1
    assert np.abs(logs["raw"]).max() > 1e3  # garbage did reach the safety layer
    safe = logs["safe"]
    assert len(safe) > 990 and np.isfinite(safe).all()
    for i, arm in enumerate(arms):
        a = safe[:, 16 * i:16 * (i + 1)]
        box = safety.workspace[arm]
        assert (a[:, :3] >= np.asarray(box.lower) - 1e-12).all()
        assert (a[:, :3] <= np.asarray(box.upper) + 1e-12).all()
        steps = np.linalg.norm(np.diff(a[:, :3], axis=0), axis=1)
        assert steps.max() <= safety.max_target_speed * 1e-3 * (1 + 1e-9)
        assert ((a[:, 10:] >= safety.stiffness_lower) & (a[:, 10:] <= safety.stiffness_upper)).all()
        assert ((a[:, 9] >= 0) & (a[:, 9] <= 0.085)).all()
        for row in a[::50]:
            R = r6_to_matrix(row[3:9])
            assert np.allclose(R[:, :2].ravel(order="F"), row[3:9], atol=1e-9)
        tau = logs[f"{arm}.tau"]
        assert np.isfinite(tau).all()
        assert (np.abs(tau) <= models[arm].effort_limits + 1e-9).all()
    events = dict(zip(EVENT_NAMES, layer.events_output.Eval(layer.GetMyContextFromRoot(root))))
    assert events["workspace_clamped"] > 0 and events["stiffness_clamped"] > 0


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_garbage_policy_in_the_cell_stays_safe_for_half_a_second():
    from dipcom_drake.rollout import run_episode

    scenario = load_scenario("grinding")
    a0 = initial_action(scenario)
    drift = _DriftPolicy(a0, Tp=8, Ta=2)
    drift.spec = type("Spec", (), {"arms": ("r1",), "cameras": (), "action_dim": 16})()
    scenario.driver.kind = "policy"  # the safety layer's default: on for a learned driver
    scenario.random_seed = 2
    scenario.faults = FaultConfig(nan_chunks=0.3, garbage_chunks=0.5)
    log = run_episode(scenario, duration=0.5, cameras=False, policy=drift)
    policy = log.cell.systems["driver"].policy
    assert isinstance(policy, FaultyPolicy) and policy.counts["garbage"] > 0
    assert log.scenario.safety.enabled is True
    for arm in scenario.active_arms:
        assert np.isfinite(log.obs[f"{arm}.pose"]).all()
    assert log.events["safety.workspace_clamped"] > 0


@pytest.mark.parametrize("text", ["none", "drop=0.5,jitter=0.1"])
def test_build_cell_inserts_the_fault_systems_the_scenario_asks_for(text):
    scenario = load_scenario("grinding")
    camera = scenario.cameras[0].name
    a0 = initial_action(scenario)
    scenario.driver.kind = "policy"
    scenario.faults = parse_faults(text)
    policy = _DriftPolicy(a0, Tp=8, Ta=2)
    policy.spec = type("Spec", (), {"arms": ("r1",), "cameras": (camera,), "action_dim": 16})()
    cell = build_cell(scenario, cameras=True, policy=policy)
    fault_systems = {name for name in cell.systems
                     if name.endswith("camera_faults") or name == "chunk_jitter"}
    expected = set() if text == "none" else {f"{camera}.camera_faults", "chunk_jitter"}
    assert fault_systems == expected
    simulator = Simulator(cell.diagram)
    simulator.AdvanceTo(0.5)
    assert policy.calls == 8  # queried every 2 action steps: the chain is connected
    if text != "none":
        system = cell.systems[f"{camera}.camera_faults"]
        context = system.GetMyContextFromRoot(simulator.get_context())
        assert system.faulty_output.Eval(context)[0] > 0

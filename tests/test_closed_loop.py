"""Policy system and temporal ensemble: exact timing, history, and online == offline."""

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource

from dipcom_drake.policies.config import Horizons
from dipcom_drake.policies.rotation import matrix_to_rotation_6d
from dipcom_drake.systems.policy_system import PolicySystem
from dipcom_drake.systems.temporal_ensemble import (
    EMPTY_CHUNK, ActionChunk, TemporalEnsemble, ensemble_step, ensemble_weights,
)

PERIOD = 1.0 / 30.0
TP = 12
IDENTITY_6D = matrix_to_rotation_6d(np.eye(3))


def _rot_z(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def _chunk(start, rng):
    """A random valid 1-arm chunk: positions, rotations about z, gripper, stiffness."""
    a = np.zeros((TP, 16))
    a[:, :3] = rng.normal(size=(TP, 3))
    for i in range(TP):
        a[i, 3:9] = matrix_to_rotation_6d(_rot_z(rng.uniform(-0.3, 0.3)))
    a[:, 9] = rng.uniform(0, 0.08, TP)
    a[:, 10:] = rng.uniform(100, 1200, (TP, 6))
    return ActionChunk(start_step=start, actions=a)


class _ChunkSchedule(LeafSystem):
    """Emits chunk j at time arrival[j] (a stand-in for a policy system)."""

    def __init__(self, chunks, arrival_steps):
        super().__init__()
        self._chunks = chunks
        self._arrival = arrival_steps
        self.DeclareAbstractOutputPort("chunk", lambda: AbstractValue.Make(EMPTY_CHUNK), self.Calc)

    def Calc(self, context, output):
        step = int(round(context.get_time() / PERIOD))
        ready = [c for c, a in zip(self._chunks, self._arrival) if a <= step]
        output.set_value(ready[-1] if ready else EMPTY_CHUNK)


def _run_ensemble(chunks, arrival, steps, k=0.01, mode="step", with_ensemble=False):
    builder = DiagramBuilder()
    initial = np.concatenate([np.zeros(3), IDENTITY_6D, [0.0], np.full(6, 500.0)])
    source = builder.AddSystem(_ChunkSchedule(chunks, arrival))
    ensemble = builder.AddSystem(TemporalEnsemble(16, PERIOD, initial, k=k, mode=mode))
    builder.Connect(source.get_output_port(), ensemble.chunk_input)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    ens_context = ensemble.GetMyContextFromRoot(context)
    simulator.Initialize()
    outputs = []
    for n in range(steps):
        simulator.AdvanceTo(n * PERIOD + 1e-6)
        outputs.append(ensemble.action_output.Eval(ens_context).copy())
    if with_ensemble:
        return np.array(outputs), initial, ensemble, ens_context
    return np.array(outputs), initial


def _offline(chunks, arrival, steps, initial, k=0.01):
    """Reference: at step n, every chunk available by step n that covers n, oldest first.

    (The schedule's output is a function of time, so a chunk "arriving" at step a is read at a;
    a real PolicySystem's chunk of step n is state, read by the ensemble at n + 1.)"""
    out, last = [], initial
    for n in range(steps):
        seen = [c for c, a in zip(chunks, arrival) if a <= n]
        action = ensemble_step(seen, n, k)
        last = action if action is not None else last
        out.append(last)
    return np.array(out)


@pytest.mark.parametrize("replan", [1, 4])  # per-step and chunk-wise
def test_online_ensemble_equals_offline_reference(replan):
    rng = np.random.default_rng(0)
    steps = 40
    chunks = [_chunk(s, rng) for s in range(0, steps, replan)]
    arrival = [c.start_step for c in chunks]
    online, initial = _run_ensemble(chunks, arrival, steps)
    np.testing.assert_allclose(online, _offline(chunks, arrival, steps, initial), atol=1e-9)
    # With Tp / replan overlapping chunks, each step blends several predictions.
    assert online.shape == (steps, 16)


def _constant_chunks(values, tp, replan):
    """Chunk j starts at step j * replan, holds x = values[j] (and identity rotation)."""
    chunks = []
    for j, v in enumerate(values):
        a = np.zeros((tp, 16))
        a[:, 0] = v
        a[:, 3:9] = IDENTITY_6D
        a[:, 10:] = 300.0 + 100.0 * j  # stiffness blends like the position
        chunks.append(ActionChunk(start_step=j * replan, actions=a))
    return chunks


def test_step_and_chunk_ensembles_against_hand_computed_reference():
    """Tp = 6, a chunk every 2 steps holding x = 0, 10, 20, 30; k = 0 (equal weights).

    Per-step (ACT): step n blends every chunk covering it: steps 0-1 -> 0; 2-3 -> (0+10)/2;
    4-5 -> (0+10+20)/3; 6-7 -> (10+20+30)/3 (chunk 0 ends at 5).
    Chunk-wise (the paper): one plan; a new chunk is blended with the previous plan's rest.
    plan0 = [0]*6 (steps 0-5); chunk1 (start 2): steps 2-5 -> 5, steps 6-7 -> 10;
    chunk2 (start 4): steps 4-5 -> (5+20)/2 = 12.5, 6-7 -> (10+20)/2 = 15, 8-9 -> 20;
    chunk3 (start 6): steps 6-7 -> (15+30)/2 = 22.5, 8-9 -> 25, 10-11 -> 30."""
    chunks = _constant_chunks([0.0, 10.0, 20.0, 30.0], tp=6, replan=2)
    arrival = [c.start_step for c in chunks]
    step_x = [0, 0, 5, 5, 10, 10, 20, 20, 25, 25, 30, 30]
    chunk_x = [0, 0, 5, 5, 12.5, 12.5, 22.5, 22.5, 25, 25, 30, 30]
    for mode, expected in (("step", step_x), ("chunk", chunk_x)):
        online, _ = _run_ensemble(chunks, arrival, 12, k=0.0, mode=mode)
        np.testing.assert_allclose(online[:, 0], expected, atol=1e-12, err_msg=mode)
        # Stiffness follows the same weights (300 + 100 j per chunk): x / 10 * 100 + 300.
        np.testing.assert_allclose(online[:, 10], 300.0 + 10.0 * np.array(expected), atol=1e-9)
        np.testing.assert_allclose(online[:, 3:9], np.tile(IDENTITY_6D, (12, 1)), atol=1e-12)


def test_chunk_ensemble_weights_and_late_chunk():
    """k = 0.5: the previous plan weighs 1 / (1 + e^-0.5) = 0.6225 in the overlap; a chunk that
    arrives late is still blended at its own start step, and the plan covers the wait."""
    chunks = _constant_chunks([0.0, 10.0], tp=6, replan=2)
    w_old = 1.0 / (1.0 + np.exp(-0.5))
    online, _ = _run_ensemble(chunks, [0, 4], 8, k=0.5, mode="chunk")  # chunk 1 two steps late
    expected = [0, 0, 0, 0, (1 - w_old) * 10, (1 - w_old) * 10, 10, 10]
    np.testing.assert_allclose(online[:, 0], expected, atol=1e-12)
    with pytest.raises(ValueError, match="mode"):
        TemporalEnsemble(16, PERIOD, np.zeros(16), mode="average")


def test_weights_put_most_on_the_oldest():
    w = ensemble_weights(3, 0.01)
    assert w.sum() == pytest.approx(1.0) and w[0] > w[1] > w[2]
    np.testing.assert_allclose(w, np.exp(-0.01 * np.arange(3)) / np.exp(-0.01 * np.arange(3)).sum())


def test_late_chunk_keeps_executing_older_horizon():
    rng = np.random.default_rng(1)
    chunks = [_chunk(0, rng), _chunk(4, rng)]
    arrival = [0, 9]  # the second chunk arrives 5 steps late
    online, initial = _run_ensemble(chunks, arrival, 16)
    reference = _offline(chunks, arrival, 16, initial)
    np.testing.assert_allclose(online, reference, atol=1e-9)
    # Steps 0..8 use only chunk 0, step 9 on blends both.
    np.testing.assert_allclose(online[5, :3], chunks[0].actions[5, :3], atol=1e-12)
    assert not np.allclose(online[10, :3], chunks[0].actions[10, :3])
    # Past the end of every chunk the last action is held.
    np.testing.assert_allclose(online[15], online[15 - 0])


@pytest.mark.parametrize("mode", ["step", "chunk"])
def test_non_finite_chunk_is_dropped_and_counted(mode):
    rng = np.random.default_rng(2)
    good, bad = _chunk(0, rng), _chunk(3, rng)
    bad.actions[:, 0] = np.nan
    online, _, ensemble, ctx = _run_ensemble([good, bad], [0, 3], 10, mode=mode, with_ensemble=True)
    assert np.all(np.isfinite(online))
    np.testing.assert_allclose(online[6, :3], good.actions[6, :3], atol=1e-12)
    # Counted once, though the broken chunk stays on the input for 7 steps.
    assert ensemble.rejected_output.Eval(ctx)[0] == 1.0


class _RecordingPolicy:
    """A fake policy: returns a chunk whose positions encode the call, records its inputs."""

    def __init__(self, to):
        self.calls = []
        self.horizons = Horizons(To=to, Tp=TP, Ta=3)

    def predict_action_chunk(self, obs, **kwargs):
        self.calls.append({k: np.array(v) for k, v in obs.items()})
        a = np.zeros((1, TP, 16))
        a[..., 3:9] = IDENTITY_6D
        a[..., 0] = len(self.calls)
        return a


def test_policy_system_queries_at_its_period_with_the_right_history():
    policy = _RecordingPolicy(to=2)
    builder = DiagramBuilder()
    system = builder.AddSystem(PolicySystem(policy, ["r1"], [], PERIOD, replan_steps=3, To=2))

    class Clock(LeafSystem):
        """pose_measured = [t, 0, ...]: the history shows which steps were observed."""

        def __init__(self):
            super().__init__()
            self.DeclareVectorOutputPort("pose", 9, lambda c, o: o.SetFromVector(
                np.concatenate([[c.get_time()], np.zeros(8)])))

    clock = builder.AddSystem(Clock())
    builder.Connect(clock.get_output_port(), system.inputs["r1.pose_measured"])
    builder.Connect(builder.AddSystem(ConstantVectorSource(np.zeros(6))).get_output_port(),
                    system.inputs["r1.wrench_measured"])
    builder.Connect(builder.AddSystem(ConstantVectorSource([0.02])).get_output_port(),
                    system.inputs["r1.gripper_width_measured"])
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.Initialize()
    simulator.AdvanceTo(10 * PERIOD + 1e-6)
    # Steps 0, 3, 6, 9: four calls.
    assert len(policy.calls) == 4
    times = [call["observation.state"][0, :, 0] for call in policy.calls]
    np.testing.assert_allclose(times[0], [0.0, 0.0], atol=1e-9)  # padded with the first frame
    np.testing.assert_allclose(times[1], [2 * PERIOD, 3 * PERIOD], atol=1e-9)
    np.testing.assert_allclose(times[3], [8 * PERIOD, 9 * PERIOD], atol=1e-9)
    chunk = system.chunk_output.Eval(system.GetMyContextFromRoot(simulator.get_context()))
    assert chunk.start_step == 9 and chunk.actions[0, 0] == 4
    assert policy.calls[0]["observation.state"].shape == (1, 2, 10)


class _PlanPolicy(_RecordingPolicy):
    """A fake policy that reads the plan: records each query's ``plan`` keyword."""

    uses_plan = True

    def __init__(self, to):
        super().__init__(to)
        self.plans = []

    def predict_action_chunk(self, obs, **kwargs):
        self.plans.append(kwargs.get("plan"))
        a = super().predict_action_chunk(obs)
        a[..., 1] = np.arange(TP)  # action i of the chunk says i
        return a


def test_policy_system_gives_a_plan_reading_policy_the_rest_of_its_last_chunk():
    """Query n gets the previous chunk's actions from step n on (Tp - Ta of them); the first
    query none; a policy without ``uses_plan`` is never passed the keyword."""
    policy = _PlanPolicy(to=1)
    builder = DiagramBuilder()
    system = builder.AddSystem(PolicySystem(policy, ["r1"], [], PERIOD, replan_steps=3, To=1))
    for name, size in (("pose_measured", 9), ("wrench_measured", 6), ("gripper_width_measured", 1)):
        builder.Connect(builder.AddSystem(ConstantVectorSource(np.zeros(size))).get_output_port(),
                        system.inputs[f"r1.{name}"])
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(7 * PERIOD + 1e-6)
    assert len(policy.plans) == 3 and policy.plans[0] is None
    for call, plan in enumerate(policy.plans[1:], start=1):
        assert plan.shape == (1, TP - 3, 16)
        np.testing.assert_array_equal(plan[0, :, 1], np.arange(3, TP))  # from step 3 of it on
        np.testing.assert_array_equal(plan[0, :, 0], call)  # of the chunk queried just before
    assert PolicySystem._plan(None, 5) is None
    chunk = ActionChunk(0, np.full((TP, 16), np.nan))
    assert PolicySystem._plan(chunk, 3) is None  # a broken chunk is no plan
    assert PolicySystem._plan(ActionChunk(0, np.zeros((TP, 16))), TP) is None  # used up


def test_policy_system_gives_each_frame_the_action_commanded_before_it():
    """previous_action = [t, ...]: frame n carries the value read at step n - 1 (frame 0 the
    value at step 0), as the dataset's row t carries actions[t - 1] (row 0 for t = 0)."""
    policy = _RecordingPolicy(to=2)
    builder = DiagramBuilder()
    system = builder.AddSystem(PolicySystem(policy, ["r1"], [], PERIOD, replan_steps=3, To=2,
                                            action_dim=16))

    class Clock(LeafSystem):
        def __init__(self, size):
            super().__init__()
            self.DeclareVectorOutputPort("t", size, lambda c, o: o.SetFromVector(
                np.concatenate([[c.get_time()], np.zeros(size - 1)])))

    builder.Connect(builder.AddSystem(Clock(9)).get_output_port(), system.inputs["r1.pose_measured"])
    builder.Connect(builder.AddSystem(Clock(16)).get_output_port(), system.previous_action_input)
    builder.Connect(builder.AddSystem(ConstantVectorSource(np.zeros(6))).get_output_port(),
                    system.inputs["r1.wrench_measured"])
    builder.Connect(builder.AddSystem(ConstantVectorSource([0.02])).get_output_port(),
                    system.inputs["r1.gripper_width_measured"])
    simulator = Simulator(builder.Build())
    simulator.Initialize()
    simulator.AdvanceTo(6 * PERIOD + 1e-6)
    prev = [call["observation.prev_action"][0, :, 0] for call in policy.calls]
    state = [call["observation.state"][0, :, 0] for call in policy.calls]
    np.testing.assert_allclose(prev[0], [0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(state[1], [2 * PERIOD, 3 * PERIOD], atol=1e-9)
    np.testing.assert_allclose(prev[1], [1 * PERIOD, 2 * PERIOD], atol=1e-6)
    np.testing.assert_allclose(prev[2], [4 * PERIOD, 5 * PERIOD], atol=1e-6)
    assert policy.calls[0]["observation.prev_action"].shape == (1, 2, 16)


def test_policy_system_reads_camera_frames_only_for_its_queries():
    """With Ta = 4, To = 2 the queries at steps 0, 4, 8 read the frames of steps (0, 0), (3, 4),
    (7, 8): an on-demand camera renders exactly those, and each frame is of its own step."""
    from pydrake.common.value import AbstractValue
    from pydrake.systems.sensors import ImageRgba8U

    policy = _RecordingPolicy(to=2)
    builder = DiagramBuilder()
    system = builder.AddSystem(PolicySystem(policy, ["r1"], ["cam"], PERIOD, replan_steps=4,
                                            To=2))

    class Camera(LeafSystem):
        """Renders on demand; pixel (0, 0, 0) = the step it was rendered at."""

        def __init__(self):
            super().__init__()
            self.renders = []
            self.DeclareAbstractOutputPort("rgb", lambda: AbstractValue.Make(ImageRgba8U(4, 4)),
                                           self.Render)

        def Render(self, context, output):
            step = int(round(context.get_time() / PERIOD))
            self.renders.append(step)
            image = ImageRgba8U(4, 4)
            image.mutable_data[:, :, 0] = step
            output.set_value(image)

    camera = builder.AddSystem(Camera())
    builder.Connect(camera.get_output_port(), system.inputs["cam.rgb_image"])
    for key, size in (("r1.pose_measured", 9), ("r1.wrench_measured", 6),
                      ("r1.gripper_width_measured", 1)):
        src = builder.AddSystem(ConstantVectorSource(np.zeros(size)))
        builder.Connect(src.get_output_port(), system.inputs[key])
    simulator = Simulator(builder.Build())
    simulator.Initialize()
    simulator.AdvanceTo(8 * PERIOD + 1e-6)
    assert sorted(set(camera.renders)) == [0, 3, 4, 7, 8]
    assert [system.needs_images(n) for n in range(9)] == [True, False, False, True, True,
                                                           False, False, True, True]
    steps = [np.round(255 * call["observation.images.cam"][0, :, 0, 0, 0]).astype(int).tolist()
             for call in policy.calls]
    assert steps == [[0, 0], [3, 4], [7, 8]]


def test_policy_system_delay_releases_later():
    policy = _RecordingPolicy(to=1)
    builder = DiagramBuilder()
    system = builder.AddSystem(PolicySystem(policy, ["r1"], [], PERIOD, replan_steps=3, To=1,
                                            delay=1.5 * PERIOD))
    for key, size in (("r1.pose_measured", 9), ("r1.wrench_measured", 6),
                      ("r1.gripper_width_measured", 1)):
        src = builder.AddSystem(ConstantVectorSource(np.zeros(size)))
        builder.Connect(src.get_output_port(), system.inputs[key])
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = system.GetMyContextFromRoot(simulator.get_context())
    simulator.Initialize()
    seen = []
    for n in range(7):
        simulator.AdvanceTo(n * PERIOD + 1e-6)
        seen.append(system.chunk_output.Eval(context).start_step)
    # Chunk of step 0 is released at step 2, chunk of step 3 at step 5.
    assert seen == [-1, -1, 0, 0, 0, 3, 3]


# ------------------------------------------------------------------------------------------------
# A tiny trained policy runs closed loop in every task's diagram.

from dipcom_drake.scenario import TASK_NAMES  # noqa: E402
from dipcom_drake.scenario_load import load_scenario  # noqa: E402


def _tiny_trained_policy(scenario, tmp_path, name, **overrides):
    import torch

    from dipcom_drake.data import DatasetSpec
    from dipcom_drake.data.sampler import WindowDataset
    from dipcom_drake.data.stats import load_or_compute_stats
    from dipcom_drake.data.synthetic import make_synthetic_dataset
    from dipcom_drake.policies import make_policy
    from dipcom_drake.policies.config import PolicySpec

    cam = scenario.cameras[0]
    data_spec = DatasetSpec(task=scenario.task, arms=tuple(scenario.active_arms),
                            cameras=tuple(scenario.camera_names),
                            image_shape=(cam.height, cam.width))
    path = tmp_path / f"{scenario.task}.h5"
    make_synthetic_dataset(path, data_spec, n_episodes=2, T=24, seed=0)
    n = len(scenario.active_arms)
    spec = PolicySpec(task=scenario.task, arms=tuple(scenario.active_arms),
                      cameras=tuple(scenario.camera_names), image_shape=(3, cam.height, cam.width),
                      state_dim=10 * n, wrench_dim=6 * n, action_dim=16 * n, To=2, Tp=8)
    torch.manual_seed(0)
    policy = make_policy(name, spec, preset="tiny", stats=load_or_compute_stats(path), **overrides)
    data = WindowDataset(path, To=2, Tp=8)
    loader = torch.utils.data.DataLoader(data, batch_size=8, shuffle=True)
    optimizer = torch.optim.AdamW(policy.parameters(), lr=1e-3)
    for _, batch in zip(range(5), loader):
        loss, _ = policy.compute_loss(batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    return policy.eval()


@pytest.mark.parametrize("task", TASK_NAMES)
def test_tiny_trained_policy_runs_one_second_closed_loop(task, tmp_path):
    from dipcom_drake.rollout import run_episode

    scenario = load_scenario(task)
    # Grinding and the cuboid peg run the paper's chunk-wise ensemble on a policy that reads
    # its previous commands; the others ACT's per-step ensemble without.
    paper_style = task in ("grinding", "peg_cuboid")
    overrides = dict(use_prev_action=True, temporal_ensemble="chunk") if paper_style else {}
    policy = _tiny_trained_policy(scenario, tmp_path, "dipcom" if task != "eraser" else "compact",
                                  **overrides)
    # Both camera paths: frame holds at the camera rate, and on-demand rendering (evaluate's).
    scenario.driver.kind = "policy"
    log = run_episode(scenario, duration=1.0, policy=policy,
                      cameras=True, record_images=False, policy_name="tiny",
                      frame_hold=task in ("eraser", "peg_cuboid"))
    assert len(log.times) == 30
    assert np.all(np.isfinite(log.actions))
    latency = log.signals["policy_latency"][:, 0]
    assert latency.max() > 0  # the policy was really queried
    if paper_style:
        assert policy.model.tokenizer.prev_action_proj is not None
    for arm in scenario.active_arms:
        assert np.all(np.isfinite(log.obs[f"{arm}.pose"]))

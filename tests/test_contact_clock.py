"""The contact clock (dipcom_drake.contact_clock): by hand, in the dataset sampler, in
PolicySystem at run time (the same values), in the policies' state tokens, and ``train
--init-from`` widening a checkpoint's state token with it."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
import torch
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource

from dipcom_drake import train
from dipcom_drake.contact_clock import (CLOCK_LIMIT, CLOCK_MAX, DEBOUNCE_STEPS, OFF_FORCE, ON_FORCE,
                                        contact_clock_series, normalize_clock)
from dipcom_drake.data.sampler import WindowDataset
from dipcom_drake.data.schema import DatasetSpec
from dipcom_drake.data.synthetic import make_synthetic_dataset
from dipcom_drake.policies import load_policy, make_policy
from dipcom_drake.policies.config import Horizons
from dipcom_drake.systems.policy_system import PolicySystem

DT = 1.0 / 30.0


def _wrench(forces, n_arms=1):
    """Wrench rows whose force is (0, 0, f) for each f (one arm) or each row of f (arms)."""
    f = np.asarray(forces, float).reshape(len(forces), -1)
    rows = np.zeros((len(f), 6 * n_arms))
    for i in range(n_arms):
        rows[:, 6 * i + 2] = f[:, i if f.shape[1] > 1 else 0]
    return rows


def test_clock_by_hand():
    """Free for 4 steps, pressed 20 N (one 1 N reading inside the press does not end it), free
    again: the switch happens on the DEBOUNCE_STEPS-th reading, dated from the first."""
    assert DEBOUNCE_STEPS == 3 and 2.0 < OFF_FORCE < ON_FORCE < 20.0
    forces = [2, 2, 2, 2, 20, 20, 20, 20, 1, 20, 20, 2, 2, 2, 2]
    clock = contact_clock_series(_wrench(forces), DT)
    t_contact, t_free = clock[:, 0] / DT, clock[:, 1] / DT  # in steps
    # Steps 0-5 free (step 0 starts at 0 s; the press is confirmed by its third reading, step 6).
    np.testing.assert_allclose(t_free[:6], [0, 1, 2, 3, 4, 5], atol=1e-4)
    np.testing.assert_allclose(t_contact[:6], 0, atol=1e-6)
    # From step 6 in contact, dated from step 4; the dip at step 8 is one reading: no switch.
    np.testing.assert_allclose(t_contact[6:13], [2, 3, 4, 5, 6, 7, 8], atol=1e-4)
    np.testing.assert_allclose(t_free[6:13], 0, atol=1e-6)
    # Free readings from step 11: confirmed at step 13, dated from step 11.
    np.testing.assert_allclose(t_free[13:], [2, 3], atol=1e-4)
    np.testing.assert_allclose(t_contact[13:], 0, atol=1e-6)


def test_clock_clips_and_normalizes_and_keeps_arms_apart():
    steps = int(20.0 / DT)
    forces = np.stack([np.full(steps, 20.0), np.full(steps, 2.0)], axis=1)  # r1 presses, r2 free
    clock = contact_clock_series(_wrench(forces, n_arms=2), DT)
    assert clock.shape == (steps, 4) and clock.dtype == np.float32
    # r1: contact confirmed at step 3, dated from step 1; r2 free from the start. The clock
    # reports seconds (a policy saturates them at its contact_clock_max, below).
    assert clock[-1, 0] == pytest.approx((steps - 2) * DT, abs=1e-4)
    assert clock[-1, 3] == pytest.approx((steps - 1) * DT, abs=1e-4)
    assert (clock[:, 1] == 0).sum() == steps - 2 and (clock[:, 2] == 0).all()  # free 0, 1, 2
    np.testing.assert_allclose(normalize_clock(np.array([0.0, CLOCK_MAX / 2, CLOCK_MAX])), [-1, 0, 1])
    assert CLOCK_LIMIT >= 60 * CLOCK_MAX
    # A NaN reading keeps the state and the streak, and the time runs on.
    nan = contact_clock_series(_wrench([2, 20, 20, np.nan, 20, 2]), DT)
    np.testing.assert_allclose(nan[4] / DT, [3, 0], atol=1e-4)  # confirmed at step 4, from step 1
    assert np.isfinite(nan).all()


def test_sampler_serves_the_clock_of_the_recorded_wrench(tmp_path):
    spec = DatasetSpec(task="test_task", arms=("r1",), cameras=("wrist",), image_shape=(16, 16))
    path = make_synthetic_dataset(tmp_path / "d.h5", spec, n_episodes=2, T=30, seed=0)
    data = WindowDataset(path, To=2, Tp=4)
    for position in range(2):
        wrench = data._wrench[position]
        wrench[:, 2] = np.where(np.arange(len(wrench)) % 20 < 10, 25.0, 0.0)  # press 10, free 10
        expected = contact_clock_series(wrench, DT)
        data._clock[position] = expected
    data._flat["observation.contact_clock"] = np.concatenate(data._clock)
    t = 12
    sample = data[data.sample_index(1, t)]
    np.testing.assert_array_equal(sample["observation.contact_clock"].numpy(), data._clock[1][[t - 1, t]])
    batch = data.get_batch([data.sample_index(1, t), data.sample_index(0, 0)])
    np.testing.assert_array_equal(batch["observation.contact_clock"][0].numpy(), data._clock[1][[t - 1, t]])
    np.testing.assert_array_equal(batch["observation.contact_clock"][1].numpy(), data._clock[0][[0, 0]])
    # The real series of the file's own rows: what the sampler computed when it opened it.
    fresh = WindowDataset(path, To=2, Tp=4)
    np.testing.assert_array_equal(fresh._clock[0], contact_clock_series(fresh._wrench[0], DT))


class _RecordingPolicy:
    def __init__(self):
        self.calls = []
        self.horizons = Horizons(To=2, Tp=6, Ta=1)

    def predict_action_chunk(self, obs, **kwargs):
        self.calls.append({k: np.array(v) for k, v in obs.items()})
        a = np.zeros((1, 6, 16))
        a[..., 3] = a[..., 7] = 1.0
        return a


def test_policy_system_clock_equals_the_datasets_series():
    """A recorded force profile played into PolicySystem: the clock of every frame equals
    contact_clock_series of the same readings, as the sampler computes it for training."""
    rng = np.random.default_rng(0)
    forces = np.concatenate([np.full(8, 2.0), np.full(14, 18.0), [3.0], np.full(6, 18.0),
                             np.full(9, 1.5)]) + rng.normal(0, 0.3, 38)
    rows = _wrench(forces)
    policy = _RecordingPolicy()
    builder = DiagramBuilder()
    system = builder.AddSystem(PolicySystem(policy, ["r1"], [], DT, replan_steps=1, To=2,
                                            offset=0.002))

    class Playback(LeafSystem):
        def __init__(self):
            super().__init__()
            self.DeclareVectorOutputPort("wrench", 6, lambda c, o: o.SetFromVector(
                rows[min(int(round((c.get_time() - 0.002) / DT)), len(rows) - 1)]))

    builder.Connect(builder.AddSystem(Playback()).get_output_port(), system.inputs["r1.wrench_measured"])
    builder.Connect(builder.AddSystem(ConstantVectorSource(np.zeros(9))).get_output_port(),
                    system.inputs["r1.pose_measured"])
    builder.Connect(builder.AddSystem(ConstantVectorSource([0.02])).get_output_port(),
                    system.inputs["r1.gripper_width_measured"])
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(0.002 + (len(rows) - 1) * DT + 1e-6)
    assert len(policy.calls) == len(rows)
    online = np.stack([call["observation.contact_clock"][0, -1] for call in policy.calls])
    expected = contact_clock_series(rows, DT)
    np.testing.assert_allclose(online, expected, atol=1e-5)
    assert expected[:, 0].max() > 0.5  # the profile did press long enough to be a test


def _fake(spec_obj, n=8, seed=0):
    from test_policies import fake_samples

    return fake_samples(spec_obj, n, seed)


@pytest.mark.parametrize("name", ["dipcom", "compact"])
def test_policy_reads_the_clock_only_when_configured(name, tmp_path):
    from test_policies import observation, stats_of, tiny_spec

    torch.manual_seed(0)
    spec = tiny_spec()
    data = _fake(spec)
    clock = torch.rand(8, spec.To, 2) * CLOCK_MAX  # within the default saturation
    policy = make_policy(name, spec, "tiny", stats_of(data), use_contact_clock=True)
    assert policy.model.tokenizer.state_proj[0].in_features == 12
    batch = dict(data, **{"observation.contact_clock": clock})
    loss, _ = policy.compute_loss(batch)
    loss.backward()
    assert policy.model.tokenizer.state_proj[0].weight.grad[:, 10:].abs().sum() > 0
    policy.eval()
    obs = observation(batch)
    kwargs = {"noise": torch.zeros(8, spec.Tp, spec.action_dim)} if name == "dipcom" else {}
    a = policy.predict_action_chunk(obs, **kwargs)
    later = dict(obs, **{"observation.contact_clock": clock + 3.0})
    assert not torch.allclose(a, policy.predict_action_chunk(later, **kwargs))
    # Saturated at contact_clock_max: any longer press reads the same.
    m = policy.config.contact_clock_max
    at_max = policy.predict_action_chunk(dict(obs, **{"observation.contact_clock": clock * 0 + m}), **kwargs)
    beyond = policy.predict_action_chunk(dict(obs, **{"observation.contact_clock": clock * 0 + 5 * m}), **kwargs)
    torch.testing.assert_close(at_max, beyond)
    with pytest.raises(KeyError, match="observation.contact_clock"):
        policy.predict_action_chunk(observation(data))
    policy.save(tmp_path / "ckpt")
    assert json.loads((tmp_path / "ckpt" / "config.json").read_text())["config"]["use_contact_clock"]
    torch.testing.assert_close(load_policy(tmp_path / "ckpt").predict_action_chunk(obs, **kwargs), a)
    plain = make_policy(name, spec, "tiny", stats_of(data)).eval()
    assert plain.model.tokenizer.state_proj[0].in_features == 10
    plain.predict_action_chunk(obs, **kwargs)  # ignores the key


@pytest.mark.parametrize("policy_name", ["dipcom", "compact"])
def test_init_from_widens_the_state_token_and_starts_where_the_checkpoint_was(policy_name, tmp_path,
                                                                              capsys):
    torch.set_num_threads(1)
    spec = DatasetSpec(task="test_task", arms=("r1",), cameras=("wrist",), image_shape=(32, 32))
    dataset = make_synthetic_dataset(tmp_path / "tiny.h5", spec, n_episodes=3, T=20, seed=0)
    common = ["--policy", policy_name, "--dataset", str(dataset), "--preset", "tiny", "--batch", "4",
              "--val-batches", "1", "--device", "cpu", "--no-progress", "--threads", "1"]
    assert train.main(common + ["--out", str(tmp_path / "base"), "--steps", "3"]) == 0
    base = load_policy(tmp_path / "base" / "last").eval()
    # One optimizer step at a negligible learning rate: the widened model as initialized.
    assert train.main(common + ["--out", str(tmp_path / "ft"), "--steps", "1", "--lr", "1e-12",
                                "--init-from", str(tmp_path / "base" / "last"),
                                "--set", "use_contact_clock=true"]) == 0
    tuned = load_policy(tmp_path / "ft" / "last").eval()
    assert tuned.config.use_contact_clock and not base.config.use_contact_clock
    w = tuned.model.tokenizer.state_proj[0].weight
    assert w.shape[1] == 12 and w[:, 10:].abs().max() < 1e-9
    torch.testing.assert_close(w[:, :10], base.model.tokenizer.state_proj[0].weight, atol=1e-9, rtol=0)
    rng = np.random.default_rng(1)
    obs = {"observation.images.wrist": torch.rand(1, 2, 3, 32, 32),
           "observation.state": torch.as_tensor(rng.normal(0, 0.1, (1, 2, 10)), dtype=torch.float32),
           "observation.wrench": torch.as_tensor(rng.normal(0, 1, (1, 2, 6)), dtype=torch.float32),
           "observation.contact_clock": torch.tensor([[[4.0, 0.0], [4.1, 0.0]]])}
    kwargs = {"noise": torch.zeros(1, base.horizons.Tp, 16)} if policy_name == "dipcom" else {}
    torch.testing.assert_close(tuned.predict_action_chunk(obs, **kwargs),
                               base.predict_action_chunk(obs, **kwargs), atol=1e-5, rtol=1e-5)
    meta = json.loads((tmp_path / "ft" / "last" / "train_meta.json").read_text())
    assert meta["init_from"]["step"] == 3
    # Another policy's checkpoint, or one that cannot be widened, is refused by name.
    other = "compact" if policy_name == "dipcom" else "dipcom"
    capsys.readouterr()
    assert train.main(common[:1] + [other] + common[2:] + [
        "--out", str(tmp_path / "x"), "--steps", "1",
        "--init-from", str(tmp_path / "base" / "last")]) == 2
    assert "holds policy" in capsys.readouterr().err
    assert train.main(common + ["--out", str(tmp_path / "y"), "--steps", "1", "--set", "d_model=48",
                                "--init-from", str(tmp_path / "base" / "last")]) == 2
    assert re.search("shapes differ|do not fit", capsys.readouterr().err)

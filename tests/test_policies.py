"""Tests of dipcom_drake.policies: rotations, normalizer, horizons, DIPCOM, Comp-ACT, checkpoints.

Everything runs on the CPU with the ``tiny`` preset and an in-memory fake dataset that yields
the dicts of the data contract.
"""

from __future__ import annotations

import json
import math
import pathlib
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest
import torch

from dipcom_drake.policies import (
    POLICY_REGISTRY,
    PRESETS,
    CheckpointError,
    CheckpointMismatchError,
    CompactPolicy,
    DipcomPolicy,
    Horizons,
    MinMaxNormalizer,
    PolicySpec,
    TorchPolicy,
    load_policy,
    make_config,
    make_policy,
)
from dipcom_drake.policies.ema import EMA
from dipcom_drake.policies.rotation import (
    matrix_to_rotation_6d,
    orthonormalize_rotation_6d,
    rotation_6d_to_matrix,
)

POLICIES = sorted(POLICY_REGISTRY)


# ---------------------------------------------------------------------------------------------
# A small fake dataset with the data contract's keys, shapes and plausible magnitudes.


def _random_rotations(rng: np.random.Generator, n: int) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], axis=-2)


def fake_samples(spec: PolicySpec, n: int, seed: int = 0) -> dict[str, torch.Tensor]:
    """n samples (stacked) where the action chunk is a function of the observation."""
    rng = np.random.default_rng(seed)
    To, Tp, A = spec.To, spec.Tp, spec.n_arms
    state = np.zeros((n, To, 10 * A))
    wrench = np.zeros((n, To, 6 * A))
    action = np.zeros((n, Tp, 16 * A))
    for a in range(A):
        pos = np.array([0.45, 0.2 * a, 0.1]) + rng.normal(0, 0.02, (n, 1, 3))
        vel = rng.normal(0, 0.002, (n, 1, 3))
        rot6 = matrix_to_rotation_6d(_random_rotations(rng, n))[:, None, :]
        grip = 0.02 + rng.uniform(0, 0.01, (n, 1, 1))
        force = rng.normal(0, 5.0, (n, 1, 3))
        s = np.concatenate([pos + vel * np.arange(To)[None, :, None], np.repeat(rot6, To, 1),
                            np.repeat(grip, To, 1)], axis=-1)
        state[..., 10 * a: 10 * a + 10] = s
        wrench[..., 6 * a: 6 * a + 3] = np.repeat(force, To, 1)
        wrench[..., 6 * a + 3: 6 * a + 6] = 0.1 * np.repeat(force, To, 1)
        k = np.arange(1, Tp + 1)[None, :, None]
        stiff_t = np.where(force[..., 2:3] > 0, 800.0, 300.0) * np.ones((n, Tp, 3))
        stiff_r = np.full((n, Tp, 3), 100.0)  # constant dimensions
        action[..., 16 * a: 16 * a + 16] = np.concatenate(
            [pos + vel * (To - 1 + k), np.repeat(rot6, Tp, 1), np.repeat(grip, Tp, 1), stiff_t, stiff_r], -1)
    g = torch.Generator().manual_seed(seed)
    out = {k: torch.rand(n, To, *spec.image_shape, generator=g) for k in spec.image_keys}
    out["observation.state"] = torch.as_tensor(state, dtype=torch.float32)
    out["observation.wrench"] = torch.as_tensor(wrench, dtype=torch.float32)
    out["action"] = torch.as_tensor(action, dtype=torch.float32)
    pad = torch.zeros(n, Tp, dtype=torch.bool)
    pad[0, -2:] = True  # the first sample ends an episode
    out["action_is_pad"] = pad
    return out


def stats_of(samples: dict[str, torch.Tensor]) -> dict[str, dict[str, np.ndarray]]:
    out = {}
    for key in ("observation.state", "observation.wrench", "action"):
        x = samples[key].reshape(-1, samples[key].shape[-1]).double().numpy()
        out[key] = {"min": x.min(0), "max": x.max(0), "mean": x.mean(0), "std": x.std(0)}
    return out


class FakeWindowDataset(torch.utils.data.Dataset):
    """Yields single-sample dicts like dipcom_drake.data.sampler.WindowDataset."""

    def __init__(self, spec: PolicySpec, n: int = 8, seed: int = 0):
        self.spec = spec
        self.samples = fake_samples(spec, n, seed)
        self.episode_ids = list(range(n))

    def __len__(self):
        return next(iter(self.samples.values())).shape[0]

    def __getitem__(self, i):
        return {k: v[i] for k, v in self.samples.items()}


def tiny_spec(task="fake_task", arms=("r1",), cameras=("wrist",), hw=(32, 32), preset="tiny") -> PolicySpec:
    h = make_config("dipcom", preset).horizons
    return PolicySpec.make(task=task, arms=arms, cameras=cameras, image_shape=(3, *hw), To=h.To, Tp=h.Tp)


def observation(samples):
    return {k: v for k, v in samples.items() if k.startswith("observation.")}


@pytest.fixture(autouse=True)
def one_thread():
    """Tiny models run best on one thread, and do not stall when other jobs share the cores."""
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


@pytest.fixture(scope="module")
def spec():
    return tiny_spec()


@pytest.fixture(scope="module")
def data(spec):
    return fake_samples(spec, 8, seed=0)


# ---------------------------------------------------------------------------------------------
# Rotations


def _rz(deg):
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def test_rotation_6d_column_convention_numpy_and_torch():
    R = _rz(90)
    expected = np.array([0.0, 1.0, 0.0, -1.0, 0.0, 0.0])
    np.testing.assert_allclose(matrix_to_rotation_6d(R), expected, atol=1e-12)
    t = matrix_to_rotation_6d(torch.tensor(R, dtype=torch.float32))
    assert isinstance(t, torch.Tensor) and t.dtype == torch.float32
    torch.testing.assert_close(t, torch.tensor(expected, dtype=torch.float32), atol=1e-6, rtol=0)
    # Columns, not rows (pytorch3d's convention would give [0, -1, 0, 1, 0, 0] here).
    assert not np.allclose(matrix_to_rotation_6d(R), np.concatenate([R[0], R[1]]))
    np.testing.assert_allclose(rotation_6d_to_matrix(expected), R, atol=1e-12)
    # Identity and a rotation about x.
    np.testing.assert_allclose(matrix_to_rotation_6d(np.eye(3)), [1, 0, 0, 0, 1, 0])
    Rx = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], dtype=float)  # Rx(90 deg)
    np.testing.assert_allclose(matrix_to_rotation_6d(Rx), [1, 0, 0, 0, 0, 1])


def test_rotation_round_trips_batched():
    rng = np.random.default_rng(1)
    R = _random_rotations(rng, 20).reshape(4, 5, 3, 3)
    r6 = matrix_to_rotation_6d(R)
    assert r6.shape == (4, 5, 6)
    np.testing.assert_allclose(rotation_6d_to_matrix(r6), R, atol=1e-12)
    Rt = torch.tensor(R, dtype=torch.float64)
    torch.testing.assert_close(rotation_6d_to_matrix(matrix_to_rotation_6d(Rt)), Rt)
    Rf = torch.tensor(R, dtype=torch.float32)
    torch.testing.assert_close(rotation_6d_to_matrix(matrix_to_rotation_6d(Rf)), Rf, atol=1e-5, rtol=0)


def test_gram_schmidt_decoding_and_orthonormalize():
    rng = np.random.default_rng(2)
    raw = rng.normal(size=(50, 6)) * 3
    R = rotation_6d_to_matrix(raw)
    np.testing.assert_allclose(R.swapaxes(-1, -2) @ R, np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    # b1 is the normalized first vector; b2 lies in the plane of a1, a2.
    np.testing.assert_allclose(R[:, :, 0], raw[:, :3] / np.linalg.norm(raw[:, :3], axis=1, keepdims=True))
    np.testing.assert_allclose(np.einsum("ni,ni->n", np.cross(raw[:, :3], raw[:, 3:]), R[:, :, 1]), 0, atol=1e-9)
    o = orthonormalize_rotation_6d(raw)
    np.testing.assert_allclose(orthonormalize_rotation_6d(o), o, atol=1e-12)
    ot = orthonormalize_rotation_6d(torch.tensor(raw))
    np.testing.assert_allclose(ot.numpy(), o, atol=1e-12)
    before = raw.copy()
    rotation_6d_to_matrix(raw)
    np.testing.assert_array_equal(raw, before)  # inputs are not modified
    with pytest.raises(ValueError):
        rotation_6d_to_matrix(np.zeros(5))


# ---------------------------------------------------------------------------------------------
# Normalizer, horizons, configs


def test_normalizer_round_trip_and_constant_dims():
    x = torch.tensor([[0.0, 5.0, -2.0], [10.0, 5.0, 2.0], [2.5, 5.0, 0.0]])
    stats = {"v": {"min": x.min(0).values.numpy(), "max": x.max(0).values.numpy(),
                   "mean": x.mean(0).numpy(), "std": x.std(0).numpy()}}
    norm = MinMaxNormalizer(stats)
    y = norm.normalize("v", x)
    torch.testing.assert_close(y, torch.tensor([[-1.0, 0.0, -1.0], [1.0, 0.0, 1.0], [-0.5, 0.0, 0.0]]))
    torch.testing.assert_close(norm.unnormalize("v", y), x)
    # A constant dimension maps to 0 for any input and back to the constant.
    assert torch.all(norm.normalize("v", torch.tensor([[1.0, 123.0, 0.0]]))[:, 1] == 0)
    assert torch.all(norm.unnormalize("v", torch.tensor([[0.3, -0.7, 0.2]]))[:, 1] == 5.0)
    # Buffers are not in the state dict; statistics round trip through tensors.
    assert norm.state_dict() == {}
    again = MinMaxNormalizer(MinMaxNormalizer.stats_from_tensors(norm.stats_tensors()))
    torch.testing.assert_close(again.normalize("v", x), y)
    batch = {"v": x, "other": torch.ones(2)}
    out = norm.normalize_batch(batch)
    assert out["other"] is batch["other"] and batch["v"] is x
    with pytest.raises(KeyError, match="missing"):
        MinMaxNormalizer(stats, keys=("v", "w"))


def test_normalizer_range_floors_per_kind(spec, data):
    """A near-constant 6-D rotation component (range 0.0066, as grinding's) made 1 degree of yaw
    about 5 normalized units; floored to 0.2 it is 0.17. Exact constants stay constant."""
    from dipcom_drake.policies.normalizer import floor_ranges

    stats = stats_of(data)
    rot = stats["observation.state"]
    rot["min"][4], rot["max"][4] = 0.0, 0.0066  # r21 of a tcp that hardly yaws
    rot["min"][9] = rot["max"][9] = 0.02  # gripper width constant in the data
    stats["observation.wrench"]["min"][5], stats["observation.wrench"]["max"][5] = -0.05, 0.1
    one_degree = math.sin(math.radians(1.0))

    def normalized_step(policy, dim, delta):
        x = torch.zeros(1, 1, spec.state_dim if dim < 100 else spec.wrench_dim)
        key = "observation.state" if dim < 100 else "observation.wrench"
        d = dim % 100
        x[..., d] = float(stats[key]["min"][d])
        y = x.clone()
        y[..., d] += delta
        n = policy.normalizer
        return float((n.normalize(key, y) - n.normalize(key, x))[..., d])

    plain = make_policy("dipcom", spec, "tiny", stats, norm_range_floors=None)
    floored = make_policy("dipcom", spec, "tiny", stats)
    assert normalized_step(plain, 4, one_degree) > 5.0
    assert normalized_step(floored, 4, one_degree) == pytest.approx(2 * one_degree / 0.2, rel=1e-5)
    assert normalized_step(plain, 105, 1.0) > 13  # 1 N m on a torque axis of range 0.15
    assert normalized_step(floored, 105, 1.0) == pytest.approx(2.0, rel=1e-5)
    # Constant stays constant; wide dimensions (the random rotations) keep their range.
    assert normalized_step(floored, 9, 0.01) == 0.0
    np.testing.assert_array_equal(floored.normalizer.stats["observation__state"].max[3].numpy(),
                                  np.float32(stats["observation.state"]["max"][3]))
    twice = floor_ranges(floor_ranges(stats, floored.config.norm_range_floors),
                         floored.config.norm_range_floors)
    np.testing.assert_allclose(twice["observation.state"]["max"],
                               floor_ranges(stats, floored.config.norm_range_floors)["observation.state"]["max"])
    with pytest.raises(ValueError, match="norm_range_floors"):
        make_config("dipcom", "tiny", norm_range_floors=(1.0, 2.0))


def test_checkpoints_from_before_the_floors_load_unfloored(tmp_path):
    # A checkpoint whose config.json predates norm_range_floors, timestep_spacing and
    # temporal_ensemble (as the 0.1.0 and 0.1.1 checkpoints did): the shipped peg DIPCOM with those
    # fields taken out of its config.
    shipped = pathlib.Path(__file__).resolve().parents[1] / "models" / "policies" / "peg_dipcom"
    old = tmp_path / "old"
    shutil.copytree(shipped, old)
    saved = json.loads((old / "config.json").read_text())
    for key in ("norm_range_floors", "timestep_spacing", "temporal_ensemble"):
        saved["config"].pop(key, None)
    (old / "config.json").write_text(json.dumps(saved))
    policy = load_policy(old)
    assert policy.config.norm_range_floors is None
    assert policy.config.timestep_spacing == "trailing"
    assert policy.config.temporal_ensemble == "step" and policy.config.horizons.Ta == 8
    assert load_policy(shipped).config.temporal_ensemble == "chunk"  # as saved


def test_horizons_validation():
    h = Horizons()
    assert (h.To, h.Tp, h.Ta) == (2, 48, 8)
    with pytest.raises(ValueError, match="Ta"):
        Horizons(To=2, Tp=8, Ta=9)
    with pytest.raises(ValueError, match="To"):
        Horizons(To=0)
    with pytest.raises(ValueError, match="Ta"):
        Horizons(Ta=0)
    with pytest.raises(TypeError):
        Horizons(To=2.0)


def test_config_validation_and_overrides():
    cfg = make_config("dipcom", "cpu", Ta=4, num_inference_steps=16)
    assert cfg.horizons == Horizons(To=2, Tp=48, Ta=4) and cfg.num_inference_steps == 16
    with pytest.raises(ValueError, match="actions_per_token"):
        make_config("dipcom", "cpu", actions_per_token=5)
    with pytest.raises(ValueError, match="unknown override"):
        make_config("compact", "cpu", no_such_field=1)
    with pytest.raises(ValueError, match="prediction_type"):
        make_config("dipcom", "tiny", prediction_type="v_prediction")
    with pytest.raises(KeyError, match="preset"):
        make_config("dipcom", "huge")
    with pytest.raises(KeyError, match="unknown policy"):
        make_config("nope")
    # JSON round trip is strict and exact.
    d = json.loads(json.dumps(cfg.to_dict()))
    assert type(cfg).from_dict(d) == cfg
    with pytest.raises(ValueError, match="unknown field"):
        type(cfg).from_dict({**d, "extra": 1})


def test_spec_validation():
    with pytest.raises(ValueError, match="action_dim"):
        PolicySpec(task="t", arms=("r1",), cameras=("c",), image_shape=(3, 8, 8), state_dim=10,
                   wrench_dim=6, action_dim=32, To=2, Tp=8)
    two = PolicySpec.make("t", ("r1", "r2"), ("c",), (3, 8, 8), To=2, Tp=8)
    assert (two.state_dim, two.wrench_dim, two.action_dim) == (20, 12, 32)
    assert PolicySpec.from_dict(json.loads(json.dumps(two.to_dict()))) == two


@pytest.mark.parametrize("name", POLICIES)
@pytest.mark.parametrize("preset", ["tiny", "cpu", "paper"])
def test_every_preset_builds(name, preset):
    cfg = make_config(name, preset)
    spec = PolicySpec.make("t", ("r1",), ("wrist",), (3, 96, 96), To=cfg.horizons.To, Tp=cfg.horizons.Tp)
    policy = make_policy(name, spec, preset, stats_of(fake_samples(spec, 2)))
    n = sum(p.numel() for p in policy.parameters())
    assert n > 0
    if preset == "cpu":
        cnn = policy.model.tokenizer.image_encoders[0].backbone
        assert 0.2e6 < sum(p.numel() for p in cnn.parameters()) < 0.35e6
    if preset == "paper":
        assert cfg.backbone == "resnet18" and cfg.d_model == 256 and cfg.horizons.Tp == 48
        assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in policy.modules())


def test_make_policy_checks_spec_against_config(data):
    spec48 = PolicySpec.make("t", ("r1",), ("wrist",), (3, 32, 32), To=2, Tp=48)
    with pytest.raises(ValueError, match="horizons"):
        make_policy("dipcom", spec48, "tiny", stats_of(data))
    small = PolicySpec.make("t", ("r1",), ("wrist",), (3, 16, 16), To=2, Tp=8)
    with pytest.raises(ValueError, match="crop_shape"):
        make_policy("dipcom", small, "tiny", stats_of(data), resize_shape=None)
    with pytest.raises(ValueError, match="stats"):
        make_policy("dipcom", small, "tiny")


def test_random_and_centre_crops():
    from dipcom_drake.policies.vision import crop_images

    n, t, c, H, W = 5, 2, 3, 12, 10
    rows, cols = torch.meshgrid(torch.arange(H), torch.arange(W), indexing="ij")
    images = (rows * 100 + cols).float().expand(n, t, c, H, W).clone()
    images += torch.arange(n).view(n, 1, 1, 1, 1) * 10_000  # tell samples apart
    torch.manual_seed(0)
    out = crop_images(images, (7, 6), random=True)
    assert out.shape == (n, t, c, 7, 6)
    tops = set()
    for i in range(n):
        v = int(out[i, 0, 0, 0, 0]) - i * 10_000
        top, left = divmod(v, 100)
        tops.add((top, left))
        assert torch.equal(out[i], images[i, :, :, top:top + 7, left:left + 6])  # same window for its frames
    assert len(tops) > 1  # per-sample windows
    centre = crop_images(images, (8, 6), random=False)
    assert torch.equal(centre, images[..., 2:10, 2:8])


def test_policies_do_not_import_pydrake():
    root = pathlib.Path(__file__).resolve().parents[1] / "dipcom_drake"
    files = list((root / "policies").rglob("*.py")) + [root / "train.py"]
    pattern = re.compile(r"^\s*(import|from)\s+pydrake", re.MULTILINE)
    for f in files:
        if f.exists() and not f.name.startswith("scripted"):
            assert not pattern.search(f.read_text()), f"{f} imports pydrake"
    code = ("import sys, dipcom_drake.policies, dipcom_drake.policies.timing, dipcom_drake.train; "
            "bad = [m for m in sys.modules if m.startswith('pydrake')]; assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=root.parent)


# ---------------------------------------------------------------------------------------------
# Policies


def _train(policy, data, steps, lr=3e-3):
    opt = torch.optim.AdamW(policy.parameters(), lr=lr, weight_decay=0.0)
    policy.train()
    losses = []
    for _ in range(steps):
        loss, info = policy.compute_loss(data)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(info["loss"])
    policy.eval()
    return losses


@pytest.mark.parametrize("name", POLICIES)
def test_policy_overfits_tiny_dataset(name, spec, data):
    torch.manual_seed(0)
    policy = make_policy(name, spec, "tiny", stats_of(data))
    losses = _train(policy, data, steps=250)
    first, last = np.mean(losses[:5]), np.mean(losses[-10:])
    assert last < first / 10, f"{name}: loss {first:.4f} -> {last:.4f}"
    # The predicted chunk follows the data (positions within a few cm, valid rotations).
    chunk = policy.predict_action_chunk(observation(data), generator=torch.Generator().manual_seed(0))
    assert chunk.shape == data["action"].shape
    assert (chunk[..., :3] - data["action"][..., :3]).abs().mean() < 0.02
    R = rotation_6d_to_matrix(chunk[..., 3:9])
    torch.testing.assert_close(R.transpose(-1, -2) @ R, torch.eye(3).expand_as(R), atol=1e-5, rtol=0)
    assert torch.all(chunk[..., 13:16] == 100.0)  # constant stiffness dims come back exactly


@pytest.mark.parametrize("name", POLICIES)
def test_save_load_bit_identical(name, spec, data, tmp_path):
    torch.manual_seed(1)
    policy = make_policy(name, spec, "tiny", stats_of(data))
    _train(policy, data, steps=3)
    obs = observation(data)
    noise = torch.randn(8, spec.Tp, spec.action_dim, generator=torch.Generator().manual_seed(3))
    before = policy.predict_action_chunk(obs, noise=noise)
    policy.save(tmp_path / "ckpt", train_meta={"steps": 3})
    assert sorted(p.name for p in (tmp_path / "ckpt").iterdir()) == [
        "config.json", "model.safetensors", "normalizer.safetensors", "train_meta.json"]
    loaded = type(policy).load(tmp_path / "ckpt", expected_task=spec.task, expected_spec=spec)
    assert not loaded.training
    assert torch.equal(loaded.predict_action_chunk(obs, noise=noise), before)
    generic = load_policy(tmp_path / "ckpt")
    assert type(generic) is type(policy)
    assert torch.equal(generic.predict_action_chunk(obs, noise=noise), before)
    meta = json.loads((tmp_path / "ckpt" / "config.json").read_text())
    assert meta["policy"] == name and meta["preset"] == "tiny" and meta["task"] == spec.task
    assert meta["spec"]["cameras"] == ["wrist"] and meta["spec"]["image_shape"] == [3, 32, 32]
    import dipcom_drake

    assert meta["versions"]["dipcom_drake"] == dipcom_drake.__version__  # not the install's metadata


def test_load_refuses_other_task_spec_or_policy(spec, data, tmp_path):
    policy = make_policy("dipcom", spec, "tiny", stats_of(data))
    d = policy.save(tmp_path / "ckpt")
    with pytest.raises(CheckpointMismatchError, match=r"config\.json: field 'spec\.task' is 'fake_task', expected task 'grinding'"):
        load_policy(d, expected_task="grinding")
    other = tiny_spec(cameras=("front",))
    with pytest.raises(CheckpointMismatchError, match=r"config\.json: field 'spec\.cameras' is \('wrist',\), expected \('front',\)"):
        load_policy(d, expected_spec=other)
    with pytest.raises(CheckpointMismatchError, match="spec.arms"):
        load_policy(d, expected_spec={"arms": ("r1", "r2")})
    with pytest.raises(CheckpointMismatchError, match=r"field 'policy' is 'dipcom' but CompactPolicy\.load expects 'compact'"):
        CompactPolicy.load(d)
    (d / "normalizer.safetensors").unlink()
    with pytest.raises(CheckpointError, match="missing normalizer.safetensors"):
        load_policy(d)
    with pytest.raises(CheckpointError, match="no such checkpoint directory"):
        load_policy(tmp_path / "nothing")


def test_load_refuses_weights_of_another_model(spec, data, tmp_path):
    small = make_policy("dipcom", spec, "tiny", stats_of(data)).save(tmp_path / "a")
    big = make_policy("dipcom", spec, "tiny", stats_of(data), d_model=64).save(tmp_path / "b")
    (small / "model.safetensors").write_bytes((big / "model.safetensors").read_bytes())
    with pytest.raises(CheckpointError, match=r"model\.safetensors: tensor shapes differ"):
        load_policy(small)
    cfg = json.loads((big / "config.json").read_text())
    cfg["config"]["n_decoder_layers"] = 2
    (big / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(CheckpointError, match=r"model\.safetensors: weights do not fit.*missing \['model\.decoder\.layers\.1"):
        load_policy(big)
    cfg["config"]["bogus"] = 1
    (big / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(CheckpointError, match=r"config\.json: field 'config' is invalid.*bogus"):
        load_policy(big)


def test_ddim_deterministic_with_fixed_noise_or_generator(spec, data):
    torch.manual_seed(2)
    policy = make_policy("dipcom", spec, "tiny", stats_of(data)).eval()
    obs = observation(data)
    noise = torch.randn(8, spec.Tp, spec.action_dim, generator=torch.Generator().manual_seed(0))
    a = policy.predict_action_chunk(obs, noise=noise)
    b = policy.predict_action_chunk(obs, noise=noise.clone())
    assert torch.equal(a, b)
    g1 = policy.predict_action_chunk(obs, generator=torch.Generator().manual_seed(5))
    g2 = policy.predict_action_chunk(obs, generator=torch.Generator().manual_seed(5))
    g3 = policy.predict_action_chunk(obs, generator=torch.Generator().manual_seed(6))
    assert torch.equal(g1, g2) and not torch.equal(g1, g3)
    c = policy.predict_action_chunk(obs, noise=noise, num_inference_steps=2)
    assert c.shape == a.shape and not torch.equal(a, c)
    with pytest.raises(ValueError, match="noise"):
        policy.predict_action_chunk(obs, noise=noise[:, :4])


def test_init_noise_scale_scales_the_sampled_start(spec, data):
    """init_noise_scale s: a generated start equals the given noise s * N(0, I) of the same draw;
    s = 0 gives one chunk whatever the generator; s outside [0, 1] is refused."""
    torch.manual_seed(2)
    policy = make_policy("dipcom", spec, "tiny", stats_of(data)).eval()
    obs = observation(data)
    batch = next(iter(obs.values())).shape[0]
    noise = torch.randn(batch, spec.Tp, spec.action_dim, generator=torch.Generator().manual_seed(5))
    policy.config.init_noise_scale = 0.5
    scaled = policy.predict_action_chunk(obs, generator=torch.Generator().manual_seed(5))
    torch.testing.assert_close(scaled, policy.predict_action_chunk(obs, noise=0.5 * noise))
    policy.config.init_noise_scale = 0.0
    a = policy.predict_action_chunk(obs, generator=torch.Generator().manual_seed(5))
    b = policy.predict_action_chunk(obs, generator=torch.Generator().manual_seed(6))
    torch.testing.assert_close(a, b)
    with pytest.raises(ValueError, match="init_noise_scale"):
        make_config("dipcom", "tiny", init_noise_scale=1.5)


def _model_units(policy, chunk, obs):
    """A chunk (B, Tp, Da) in the units the sampler works in (normalized, tcp-relative)."""
    return policy._plan_in_model_units(chunk, obs)[0]


def test_plan_is_ignored_unless_warm_start_or_best_of(spec, data):
    """Sampled as trained (warm_start 0, best_of 1) a plan changes nothing, bit for bit."""
    torch.manual_seed(2)
    policy = make_policy("dipcom", spec, "tiny", stats_of(data)).eval()
    obs = observation(data)
    plan = policy.predict_action_chunk(obs, generator=torch.Generator().manual_seed(1))[:, 2:]
    assert not policy.uses_plan
    a = policy.predict_action_chunk(obs, generator=torch.Generator().manual_seed(5))
    b = policy.predict_action_chunk(obs, generator=torch.Generator().manual_seed(5), plan=plan)
    assert torch.equal(a, b)


def test_warm_start_pulls_the_chunk_toward_the_plan(spec, data):
    """warm_start s: the chunk starts from the plan noised to step round(s * steps), so it lies
    nearer the plan than fresh samples do, the nearer the larger s; the first chunk (no plan)
    is the as-trained sample; a plan of the wrong shape or with NaN is refused."""
    torch.manual_seed(2)
    policy = make_policy("dipcom", spec, "tiny", stats_of(data), num_inference_steps=10).eval()
    obs = observation(data)
    batch = next(iter(obs.values())).shape[0]
    # A plan far from what the untrained model predicts: every action at the range's edge.
    plan = policy.normalizer.unnormalize("action", torch.full((batch, spec.Tp, spec.action_dim), 0.9))
    target = _model_units(policy, plan, obs)
    fresh = policy.predict_action_chunk(obs, generator=torch.Generator().manual_seed(5))

    def distance(s):
        policy.config.warm_start = s
        chunk = policy.predict_action_chunk(obs, generator=torch.Generator().manual_seed(5), plan=plan)
        return float((_model_units(policy, chunk, obs) - target).square().mean())

    d_fresh = float((_model_units(policy, fresh, obs) - target).square().mean())
    d3, d9 = distance(0.3), distance(0.9)
    assert d9 < d3 < d_fresh
    assert policy.uses_plan
    torch.testing.assert_close(policy.predict_action_chunk(
        obs, generator=torch.Generator().manual_seed(5)), fresh)  # no plan: as trained
    with pytest.raises(ValueError, match="plan has shape"):
        policy.predict_action_chunk(obs, plan=plan[:, :, :3])
    with pytest.raises(ValueError, match="non-finite"):
        policy.predict_action_chunk(obs, plan=torch.full_like(plan, float("nan")))
    with pytest.raises(ValueError, match="warm_start"):
        make_config("dipcom", "tiny", warm_start=1.0)


def test_best_of_keeps_the_draw_nearest_the_plan(spec, data):
    """best_of K: K chunks from one (B K)-row noise draw, the one nearest the plan's L actions
    kept; each returned chunk is one of the K, and no other is nearer the plan."""
    torch.manual_seed(2)
    policy = make_policy("dipcom", spec, "tiny", stats_of(data)).eval()
    obs = observation(data)
    batch, k = next(iter(obs.values())).shape[0], 4
    plan = policy.predict_action_chunk(obs, generator=torch.Generator().manual_seed(1))[:, 3:]
    length = spec.Tp - 3
    eps = torch.randn(batch * k, spec.Tp, spec.action_dim, generator=torch.Generator().manual_seed(5))
    candidates = torch.stack([policy.predict_action_chunk(obs, noise=eps[j::k]) for j in range(k)], 1)
    policy.config.best_of = k
    chosen = policy.predict_action_chunk(obs, generator=torch.Generator().manual_seed(5), plan=plan)
    norm = policy.normalizer.normalize
    for b in range(batch):
        errors = [float((norm("action", candidates[b, j, :length]) - norm("action", plan[b])
                         ).square().mean()) for j in range(k)]
        match = [j for j in range(k) if torch.allclose(candidates[b, j], chosen[b], atol=1e-5)]
        assert match == [int(np.argmin(errors))], (b, errors)
    with pytest.raises(ValueError, match="best_of"):
        make_config("dipcom", "tiny", best_of=0)


@pytest.mark.parametrize("preset", sorted(PRESETS["dipcom"]))
def test_ddim_first_inference_step_is_pure_noise(preset, spec, data, tmp_path):
    """The sampler starts from Gaussian noise, so the first DDIM step must be t = N - 1 (alpha_bar
    ~ 0) at every step count the config allows; diffusers' default "leading" spacing starts at
    N - N / steps (t = 90 of 100 at 10 steps: 14 % of the clean chunk expected in the input)."""
    cfg = make_config("dipcom", preset)
    assert cfg.timestep_spacing == "trailing"
    policy = make_policy("dipcom", spec, "tiny", stats_of(data), timestep_spacing=cfg.timestep_spacing,
                         num_train_timesteps=cfg.num_train_timesteps)
    n = cfg.num_train_timesteps
    for steps in range(1, n + 1):
        scheduler = policy.set_inference_timesteps(steps)
        assert int(scheduler.timesteps[0]) == n - 1, (preset, steps, scheduler.timesteps[:3])
        assert len(scheduler.timesteps) == steps and int(scheduler.timesteps.min()) >= 0
    assert float(policy.noise_scheduler.alphas_cumprod[n - 1]) < 1e-4
    # The spacing travels with the checkpoint.
    policy.save(tmp_path / "ckpt")
    saved = json.loads((tmp_path / "ckpt" / "config.json").read_text())["config"]
    assert saved["timestep_spacing"] == "trailing"
    assert load_policy(tmp_path / "ckpt").noise_scheduler.config.timestep_spacing == "trailing"


@pytest.mark.parametrize("name", POLICIES)
def test_previous_action_observation(name, spec, data, tmp_path):
    """With use_prev_action the policy needs observation.prev_action (normalized with the action
    statistics), its prediction depends on it, and the flag travels with the checkpoint."""
    torch.manual_seed(0)
    policy = make_policy(name, spec, "tiny", stats_of(data), use_prev_action=True)
    batch = dict(data)
    batch["observation.prev_action"] = data["action"][:, :spec.To]
    loss, _ = policy.compute_loss(batch)
    loss.backward()
    assert policy.model.tokenizer.prev_action_proj[0].weight.grad.abs().sum() > 0
    policy.eval()
    obs = observation(batch)
    noise = torch.zeros(8, spec.Tp, spec.action_dim)
    kwargs = {"noise": noise} if name == "dipcom" else {}
    a = policy.predict_action_chunk(obs, **kwargs)
    shifted = dict(obs, **{"observation.prev_action": obs["observation.prev_action"] + 0.05})
    assert not torch.allclose(a, policy.predict_action_chunk(shifted, **kwargs))
    with pytest.raises(KeyError, match="observation.prev_action"):
        policy.predict_action_chunk(observation(data))
    policy.save(tmp_path / "ckpt")
    loaded = load_policy(tmp_path / "ckpt")
    assert loaded.config.use_prev_action
    torch.testing.assert_close(loaded.predict_action_chunk(obs, **kwargs), a)
    # A policy without the flag ignores the key.
    plain = make_policy(name, spec, "tiny", stats_of(data)).eval()
    assert plain.model.tokenizer.prev_action_proj is None
    plain.predict_action_chunk(obs, **kwargs)


def test_noise_draws_encode_once_and_average_the_loss(spec, data):
    """K noise draws: the observation is encoded once per window and the decoder denoises K
    (noise, step) pairs of it; the loss is the mean over the K B pairs."""
    torch.manual_seed(0)
    policy = make_policy("dipcom", spec, "tiny", stats_of(data), noise_draws=3)
    calls = {"tokenizer": [], "decoder": []}
    for name in calls:
        getattr(policy.model, name).register_forward_hook(
            lambda m, args, out, n=name: calls[n].append(out.shape[0]))
    g = torch.Generator().manual_seed(0)
    loss, _ = policy.compute_loss(data, generator=g)
    assert calls["tokenizer"] == [8] and calls["decoder"] == [24]
    # Same (noise, step) draws by hand, on the model with the memory repeated: the same loss.
    policy.eval()
    b = policy.prepare_batch(data)
    g = torch.Generator().manual_seed(0)
    a0 = b["action"].repeat_interleave(3, 0)
    memory = policy.model.encode(b).repeat_interleave(3, 0)
    noise = torch.randn(a0.shape, generator=g)
    n = torch.randint(0, policy.config.num_train_timesteps, (24,), generator=g)
    pred = policy.model.denoise(policy.noise_scheduler.add_noise(a0, noise, n), n, memory)
    loss_eval, _ = policy.compute_loss(data, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(loss_eval, torch.nn.functional.mse_loss(pred, a0))
    with pytest.raises(ValueError, match="noise_draws"):
        make_config("dipcom", "tiny", noise_draws=0)


def test_uint8_frames_are_scaled_like_float_images(spec, data):
    policy = make_policy("dipcom", spec, "tiny", stats_of(data), small_cnn_activation="silu").eval()
    assert isinstance(policy.model.tokenizer.image_encoders[0].backbone.net[2], torch.nn.SiLU)
    obs = observation(data)
    frames = {k: (v * 255).round().to(torch.uint8) if k.startswith("observation.images.") else v
              for k, v in obs.items()}
    scaled = {k: v.float() / 255 if v.dtype == torch.uint8 else v for k, v in frames.items()}
    noise = torch.zeros(8, spec.Tp, spec.action_dim)
    torch.testing.assert_close(policy.predict_action_chunk(frames, noise=noise),
                               policy.predict_action_chunk(scaled, noise=noise))
    with pytest.raises(ValueError, match="float images in \\[0, 1\\] or uint8"):
        policy.predict_action_chunk({**obs, spec.image_keys[0]: obs[spec.image_keys[0]].to(torch.int32)})


def test_dipcom_epsilon_prediction_trains(spec, data):
    torch.manual_seed(0)
    policy = make_policy("dipcom", spec, "tiny", stats_of(data), prediction_type="epsilon")
    losses = _train(policy, data, steps=30)
    assert np.mean(losses[-5:]) < np.mean(losses[:5])
    assert torch.isfinite(policy.predict_action_chunk(observation(data))).all()


def test_observation_encoded_once_per_chunk(spec, data):
    policy = make_policy("dipcom", spec, "tiny", stats_of(data)).eval()
    calls = {"tokenizer": 0, "decoder": 0}
    for name in calls:
        getattr(policy.model, name).register_forward_hook(lambda *a, n=name: calls.__setitem__(n, calls[n] + 1))
    policy.predict_action_chunk(observation(data), num_inference_steps=5)
    assert calls == {"tokenizer": 1, "decoder": 5}


def test_dipcom_causal_decoder(spec, data):
    policy = make_policy("dipcom", spec, "tiny", stats_of(data)).eval()
    m = policy.model
    with torch.no_grad():
        memory = m.encode(policy.prepare_observation(observation(data)))
        x = torch.randn(8, spec.Tp, spec.action_dim)
        y = x.clone()
        y[:, -2:] += 1.0  # change only the last decoder token (2 actions per token)
        t = torch.full((8,), 7)
        a, b = m.denoise(x, t, memory), m.denoise(y, t, memory)
    assert torch.equal(a[:, :-2], b[:, :-2]) and not torch.equal(a[:, -2:], b[:, -2:])


def test_compact_is_deterministic_and_masks_padding(spec, data):
    policy = make_policy("compact", spec, "tiny", stats_of(data)).eval()
    obs = observation(data)
    assert torch.equal(policy.predict_action_chunk(obs), policy.predict_action_chunk(obs))
    # Padded actions do not change the loss (given the same latent noise).
    changed = dict(data)
    changed["action"] = data["action"].clone()
    changed["action"][0, -2:] += 10.0
    g = lambda: torch.Generator().manual_seed(0)  # noqa: E731
    l1 = policy.compute_loss(data, generator=g())[1]["l1"]
    l2 = policy.compute_loss(changed, generator=g())[1]["l1"]
    assert l1 == pytest.approx(l2, abs=1e-6)


def test_compact_latent_scale_samples_z_from_the_scaled_prior(spec, data):
    """latent_scale 0: z = 0 whatever the generator (ACT); s > 0: z = s * the generator's
    N(0, I) draw, so chunks vary with the seed and equal a given noise's chunk; s > 1 refused."""
    torch.manual_seed(3)
    policy = make_policy("compact", spec, "tiny", stats_of(data)).eval()
    obs = observation(data)
    batch = next(iter(obs.values())).shape[0]
    g = lambda seed: torch.Generator().manual_seed(seed)  # noqa: E731
    zero = policy.predict_action_chunk(obs, generator=g(1))
    assert torch.equal(zero, policy.predict_action_chunk(obs, generator=g(2)))
    policy.config.latent_scale = 0.5
    a, b = policy.predict_action_chunk(obs, generator=g(1)), policy.predict_action_chunk(obs, generator=g(2))
    assert not torch.allclose(a, b) and not torch.allclose(a, zero)
    eps = torch.randn(batch, policy.config.latent_dim, generator=g(1))
    torch.testing.assert_close(a, policy.predict_action_chunk(obs, noise=eps))
    with pytest.raises(ValueError, match="latent_scale"):
        make_config("compact", "tiny", latent_scale=1.5)


@pytest.mark.parametrize("name", POLICIES)
def test_two_arms_two_cameras_through_a_dataloader(name):
    spec = tiny_spec(arms=("r1", "r2"), cameras=("front", "wrist_r1"), hw=(40, 36))
    ds = FakeWindowDataset(spec, n=6)
    policy = make_policy(name, spec, "tiny", stats_of(ds.samples))
    batch = next(iter(torch.utils.data.DataLoader(ds, batch_size=4, shuffle=True)))
    loss, info = policy.compute_loss(batch)
    loss.backward()
    assert math.isfinite(info["loss"])
    policy.eval()
    obs = {k: v.numpy() for k, v in observation(batch).items()}  # numpy inputs are accepted
    chunk = policy.predict_action_chunk(obs)
    assert chunk.shape == (4, spec.Tp, 32)
    R = rotation_6d_to_matrix(chunk.unflatten(-1, (2, 16))[..., 3:9])
    torch.testing.assert_close(torch.linalg.det(R), torch.ones(R.shape[:-2]), atol=1e-5, rtol=0)


def test_observation_checks(spec, data):
    policy = make_policy("compact", spec, "tiny", stats_of(data)).eval()
    obs = observation(data)
    with pytest.raises(KeyError, match="observation.images.wrist"):
        policy.predict_action_chunk({k: v for k, v in obs.items() if "images" not in k})
    with pytest.raises(ValueError, match="observation.state"):
        policy.predict_action_chunk({**obs, "observation.state": obs["observation.state"][:, :1]})
    with pytest.raises(ValueError, match="float images"):  # uint8 frames are accepted, other ints not
        policy.predict_action_chunk({**obs, "observation.images.wrist": (obs["observation.images.wrist"] * 255).to(torch.int16)})


def test_policy_interface_and_registry():
    assert POLICY_REGISTRY == {"dipcom": DipcomPolicy, "compact": CompactPolicy}
    assert set(PRESETS["dipcom"]) == set(PRESETS["compact"]) == {"tiny", "cpu", "paper"}
    for cls in POLICY_REGISTRY.values():
        assert issubclass(cls, TorchPolicy)
        for method in ("reset", "predict_action_chunk", "compute_loss", "save", "load"):
            assert callable(getattr(cls, method))


def test_ema():
    model = torch.nn.Linear(2, 1)
    ema = EMA(model, decay=0.5)
    with torch.no_grad():
        model.weight.fill_(1.0)
    ema.update(model)  # warm-up: decay min(0.5, 1/10) = 0.1
    w0 = ema.module.weight.detach().clone()
    assert ema.current_decay() == pytest.approx(2 / 11)
    assert not ema.module.weight.requires_grad
    ema.update(model)
    assert torch.all((ema.module.weight - 1).abs() < (w0 - 1).abs() + 1e-12)


def test_bench_smoke():
    from dipcom_drake.policies.timing import benchmark_policy, synthetic_spec

    r = benchmark_policy("dipcom", "tiny", spec=synthetic_spec(To=2, Tp=8, image_hw=(32, 32)),
                         reps=3, warmup=1, train_steps=2, train_batch_size=4)
    assert r.latency_median_ms > 0 and r.latency_p95_ms >= r.latency_median_ms
    assert r.train_samples_per_s > 0 and r.num_inference_steps == 5


def test_the_controllers_and_the_policies_6d_rotation_agree():
    """layout.r6_to_matrix / matrix_to_r6 (numpy fast paths of the controller side) and
    policies.rotation (numpy / torch, the policies' side) are one convention: Zhou et al.'s
    first two columns, Gram-Schmidt back."""
    from dipcom_drake.layout import matrix_to_r6, r6_to_matrix
    from dipcom_drake.policies.rotation import matrix_to_rotation_6d, rotation_6d_to_matrix
    from pydrake.math import RollPitchYaw

    rng = np.random.default_rng(0)
    for _ in range(20):
        R = RollPitchYaw(rng.uniform(-np.pi, np.pi, 3)).ToRotationMatrix().matrix()
        np.testing.assert_allclose(matrix_to_r6(R), matrix_to_rotation_6d(R), atol=1e-12)
        noisy = matrix_to_r6(R) + rng.normal(0.0, 0.05, 6)  # not orthonormal, as predicted
        np.testing.assert_allclose(r6_to_matrix(noisy), rotation_6d_to_matrix(noisy), atol=1e-9)
        np.testing.assert_allclose(r6_to_matrix(matrix_to_r6(R)), R, atol=1e-12)


def test_sensor_fault_augmentation_statistics_and_modes(spec):
    """Bias is constant over a window and within its bound, noise has the std its uniform law
    gives, frames repeat at the drop rate, the batch itself is untouched, and only training
    mode augments."""
    from dipcom_drake.policies.base import augment_observation

    torch.manual_seed(0)
    n = 4000
    samples = fake_samples(spec, 8, seed=1)
    batch = {k: v.repeat(n // 8, *([1] * (v.dim() - 1))) for k, v in samples.items()}
    original = {k: v.clone() for k, v in batch.items()}
    cfg = make_config("dipcom", "tiny", aug_force_bias=6.0)
    out = augment_observation(batch, cfg, spec.image_keys)
    delta = (out["observation.wrench"] - batch["observation.wrench"]).reshape(n, spec.To, -1, 2, 3)
    assert torch.allclose(delta[:, 0], delta[:, -1])  # one bias per sample, over the window
    assert delta[..., 1, :].abs().max() == 0  # torques untouched
    assert 5.5 < delta[..., 0, :].abs().max() <= 6.0
    assert abs(float(delta[:, 0, :, 0, :].std()) - 6.0 / math.sqrt(3)) < 0.15  # U[-6, 6]
    cfg = make_config("dipcom", "tiny", aug_force_noise=3.0, aug_frame_drop=0.25)
    out = augment_observation(batch, cfg, spec.image_keys)
    delta = (out["observation.wrench"] - batch["observation.wrench"]).reshape(n, spec.To, -1, 2, 3)
    # std uniform in [0, 3] -> E[std^2] = 3, so the pooled std is 3 / sqrt(3) = sqrt(3).
    assert abs(float(delta[..., 0, :].std()) - math.sqrt(3.0)) < 0.1
    key = spec.image_keys[0]
    repeated = (out[key][:, 1] == out[key][:, 0]).flatten(1).all(1).float().mean()
    assert abs(float(repeated) - 0.25) < 0.03
    for k, v in batch.items():
        assert torch.equal(v, original[k]), k
    # Off by default; a policy augments in train() mode only.
    assert augment_observation(batch, make_config("dipcom", "tiny"), spec.image_keys) is batch
    policy = make_policy("dipcom", spec, "tiny", stats_of(samples), aug_force_bias=6.0)
    obs = policy.eval().prepare_batch(samples)["observation.wrench"]
    assert torch.equal(obs, policy.prepare_observation(samples)["observation.wrench"])
    policy.train()
    assert not torch.equal(policy.prepare_batch(samples)["observation.wrench"], obs)
    with pytest.raises(ValueError, match="aug_frame_drop"):
        make_config("dipcom", "tiny", aug_frame_drop=1.5)
    with pytest.raises(ValueError, match="aug_force_bias"):
        make_config("dipcom", "tiny", aug_force_bias=-1.0)


def test_action_tokens_know_their_index_from_the_start():
    """With fixed_position_encoding the decoder's action tokens of one chunk differ by their
    index by a fifth of their content or more at initialization (with the learned embeddings
    alone, std 0.02, the same noisy input at two indices looked the same and chunks came out as
    4-step fragments at random phases); the observation steps likewise. Off: as before."""
    from dipcom_drake.policies.layers import sinusoidal_table

    table = sinusoidal_table(12, 128)
    np.testing.assert_allclose(table.norm(dim=-1).numpy(), np.sqrt(64.0), rtol=1e-5)
    assert float(torch.cdist(table, table).fill_diagonal_(1e9).min()) > 1.0  # every pair apart
    from dipcom_drake.policies.dipcom.modeling_dipcom import DipcomModel

    spec = PolicySpec(task="grinding", arms=("r1",), cameras=("wrist",), image_shape=(3, 96, 96),
                      state_dim=10, wrench_dim=6, action_dim=16, To=2, Tp=48)
    for fixed, lo, hi in ((True, 0.2, None), (False, None, 0.1)):
        cfg = make_config("dipcom", "cpu", fixed_position_encoding=fixed)
        model = DipcomModel(cfg, spec)
        x = torch.zeros(1, 48, spec.action_dim)  # the same (zero) noisy input at every index
        emb = model.action_in(x.reshape(1, 12, -1)) + model.action_pos + model.action_pos_fixed
        content = model.action_in(torch.randn(64, 12, 4 * spec.action_dim)).norm(dim=-1).mean()
        gap = (emb[0, 1:] - emb[0, :-1]).norm(dim=-1).min() / content
        if lo is not None:
            assert gap > lo
        if hi is not None:
            assert gap < hi
        obs_fixed = model.tokenizer.pos_fixed.expand(1, 2, -1, -1)  # off: one zero row for all
        assert bool((obs_fixed[0, 0] != obs_fixed[0, 1]).any()) == fixed  # the two steps differ


def _two_arm_relative_setup():
    spec = PolicySpec(task="peg", arms=("r1", "r2"), cameras=("wrist",), image_shape=(3, 32, 32),
                      state_dim=20, wrench_dim=12, action_dim=32, To=2, Tp=8)
    lo, hi = np.zeros(32), np.full(32, 2.0)  # action x in [0, 2] -> x - 1
    stats = {"action": {"min": lo, "max": hi},
             "observation.state": {"min": np.full(20, -1.0), "max": np.full(20, 1.0)},
             "observation.wrench": {"min": np.full(12, -1.0), "max": np.full(12, 1.0)}}
    state = torch.zeros(1, 2, 20)
    state[0, -1, 0:3] = torch.tensor([0.5, 1.0, 1.5])  # r1 tcp
    state[0, -1, 10:13] = torch.tensor([0.2, 0.4, 0.6])  # r2 tcp
    state[0, 0] = 9.0  # the older observation step is not used
    return spec, stats, state


@pytest.mark.parametrize("name", ["dipcom", "compact"])
def test_relative_positions_reference_is_each_arms_tcp_in_action_units(name):
    """relative_positions: the reference is each arm's last tcp position, normalized with the
    action statistics, at the position dimensions only (two arms, by hand); off: None."""
    spec, stats, state = _two_arm_relative_setup()
    klass = POLICY_REGISTRY[name]
    extra = {"clip_sample_range": 2.0} if name == "dipcom" else {}
    policy = klass(make_config(name, "tiny", relative_positions=True, norm_range_floors=None, **extra),
                   spec, stats)
    ref = policy.position_reference(state)
    assert ref.shape == (1, 1, 32)
    expected = torch.zeros(32)
    expected[0:3] = torch.tensor([-0.5, 0.0, 0.5])
    expected[16:19] = torch.tensor([-0.8, -0.6, -0.4])
    torch.testing.assert_close(ref[0, 0], expected)
    off = klass(make_config(name, "tiny", norm_range_floors=None), spec, stats)
    assert off.position_reference(state) is None


@pytest.mark.parametrize("name", ["dipcom", "compact"])
@pytest.mark.parametrize("relative", [False, True])
def test_relative_positions_are_added_back_and_taken_out_of_the_target(name, relative):
    """A network that outputs 0 (its output layer zeroed): with relative_positions the chunk's
    positions are each arm's current tcp and a chunk that stays at the tcp costs no loss; without
    it they are the middle of the action range (1 here) and that chunk costs its offset."""
    spec, stats, state = _two_arm_relative_setup()
    extra = {"clip_sample_range": 2.0} if name == "dipcom" else {}
    policy = POLICY_REGISTRY[name](make_config(name, "tiny", relative_positions=relative,
                                              norm_range_floors=None, dropout=0.0, **extra), spec, stats)
    with torch.no_grad():
        policy.model.action_out.weight.zero_()
        policy.model.action_out.bias.zero_()
    policy.eval()
    obs = {"observation.state": state, "observation.wrench": torch.zeros(1, 2, 12),
           "observation.images.wrist": torch.zeros(1, 2, 3, 32, 32)}
    chunk = policy.predict_action_chunk(obs, generator=torch.Generator().manual_seed(0))
    tcp = {0: state[0, -1, 0:3], 16: state[0, -1, 10:13]}
    for start, p in tcp.items():
        expected = p if relative else torch.ones(3)
        torch.testing.assert_close(chunk[0, :, start:start + 3], expected.expand(spec.Tp, 3))
    if name == "compact":  # L1 of a chunk at the tcp (positions) and mid-range (the rest)
        action = torch.ones(1, spec.Tp, 32)
        for start, p in tcp.items():
            action[0, :, start:start + 3] = p
        with torch.no_grad():
            policy.model.vae_out.weight.zero_()  # mu = log var = 0: z ~ N(0, I), KL = 0
            policy.model.vae_out.bias.zero_()
            _, info = policy.compute_loss({**obs, "action": action})
        offset = sum(float((p - 1.0).abs().sum()) for p in tcp.values()) / (32 * 1)  # per dim
        assert info["kl"] == pytest.approx(0.0, abs=1e-6)
        assert info["l1"] == pytest.approx(0.0 if relative else offset, abs=1e-5)


@pytest.mark.parametrize("name", ["dipcom", "compact"])
@pytest.mark.parametrize("relative", [False, True])
def test_previous_action_positions_share_the_chunks_frame(name, relative):
    """use_prev_action with relative_positions: the commanded positions enter the model relative
    to each arm's current tcp, in the action statistics' units (a command at the tcp reads 0 at
    its position dimensions, the rest as normalized); without relative_positions they stay
    absolute (two arms, by hand)."""
    spec, stats, state = _two_arm_relative_setup()
    extra = {"clip_sample_range": 2.0} if name == "dipcom" else {}
    policy = POLICY_REGISTRY[name](make_config(name, "tiny", relative_positions=relative, use_prev_action=True,
                                              norm_range_floors=None, **extra), spec, stats)
    prev = torch.full((1, 2, 32), 1.5)
    prev[0, :, 0:3] = state[0, -1, 0:3]  # commanded at r1's tcp, both steps
    prev[0, :, 16:19] = state[0, -1, 10:13] + 0.25  # r2's command 0.25 beyond its tcp
    obs = {"observation.state": state, "observation.wrench": torch.zeros(1, 2, 12),
           "observation.images.wrist": torch.zeros(1, 2, 3, 32, 32), "observation.prev_action": prev}
    out = policy.prepare_observation(obs)["observation.prev_action"]
    absolute = policy.normalizer.normalize("action", prev)
    torch.testing.assert_close(out[0, :, 3:16], absolute[0, :, 3:16])  # not positions: as normalized
    if relative:
        torch.testing.assert_close(out[0, :, 0:3], torch.zeros(2, 3))
        torch.testing.assert_close(out[0, :, 16:19], torch.full((2, 3), 0.25))  # range 2: 0.25 m -> 0.25
    else:
        torch.testing.assert_close(out, absolute)

"""The per-arm layout and the 6-D rotation of dipcom_drake.layout: the slices every part reads,
pack / unpack, the three numpy decoders against each other and against the torch version, and
a scripted simulation that never imports torch."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from dipcom_drake.data.schema import DatasetSpec
from dipcom_drake.layout import (
    ACTION_DIM_PER_ARM, ACTION_TARGETS, GRIPPER, POSE, POSITION, ROT6D, STATE_DIM_PER_ARM,
    STIFFNESS, WRENCH_DIM_PER_ARM, arm_block, arm_slice, is_orthonormal_r6, matrix_to_r6,
    matrix_to_rotation_6d, orthonormalize_rotation_6d, pack_action, pack_arm_action,
    r6_to_matrix, robust_r6_to_matrix, rotation_6d_to_matrix, unpack_action, unpack_arm_action,
)

from test_policies import _random_rotations  # noqa: E402  (one uniform-rotation sampler)

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_slices_of_one_arm_and_of_the_flat_vectors():
    assert (ACTION_DIM_PER_ARM, STATE_DIM_PER_ARM, WRENCH_DIM_PER_ARM) == (16, 10, 6)
    assert (POSITION, ROT6D, POSE, GRIPPER, STIFFNESS) == (
        slice(0, 3), slice(3, 9), slice(0, 9), 9, slice(10, 16))
    assert ACTION_TARGETS == {"target_pose": slice(0, 9), "gripper_width": slice(9, 10),
                              "stiffness": slice(10, 16)}
    assert arm_slice(1) == slice(16, 32) and arm_slice(2, STATE_DIM_PER_ARM) == slice(20, 30)
    # The dataset's named layouts are these slices.
    spec = DatasetSpec(task="peg", arms=("r1", "r2"), cameras=())
    for i, arm in enumerate(spec.arms):
        o = arm_slice(i).start
        for name, part in (("pose", POSE), ("gripper_width", slice(GRIPPER, GRIPPER + 1)),
                           ("stiffness", STIFFNESS)):
            assert spec.action_layout()[f"{arm}.{name}"] == slice(o + part.start, o + part.stop)
    assert spec.state_layout()["r2.pose"] == slice(10, 19)
    # The policies' dimensions are these sizes.
    from dipcom_drake.policies.config import PolicySpec

    p = PolicySpec.make(task="peg", arms=("r1", "r2"), cameras=(), image_shape=(3, 8, 8), To=2,
                       Tp=4)
    assert (p.action_dim, p.state_dim, p.wrench_dim) == (32, 20, 12)


def test_pack_and_unpack():
    pose = np.arange(9.0)
    stiffness = np.arange(100.0, 106.0)
    a = pack_arm_action(pose, 0.04, stiffness)
    assert a.shape == (16,) and a[GRIPPER] == 0.04
    p, w, k = unpack_arm_action(a)
    np.testing.assert_array_equal(p, pose)
    np.testing.assert_array_equal(k, stiffness)
    assert w == 0.04
    b = pack_arm_action(pose + 1, 0.02, stiffness + 1)
    flat = pack_action([a, b])
    np.testing.assert_array_equal(arm_block(flat, 1), b)
    first, second = unpack_action(flat)
    np.testing.assert_array_equal(first, a)
    second[GRIPPER] = 0.5  # views: the flat vector sees it
    assert flat[16 + GRIPPER] == 0.5
    with pytest.raises(ValueError):
        unpack_action(np.zeros(17))
    with pytest.raises(ValueError):
        unpack_arm_action(np.zeros(15))
    with pytest.raises(ValueError):
        pack_action([np.zeros(16), np.zeros(10)])


def test_the_three_numpy_decoders_agree():
    rng = np.random.default_rng(0)
    R = _random_rotations(rng, 30)
    r6 = matrix_to_rotation_6d(R)
    noisy = r6 + rng.normal(0.0, 0.05, r6.shape)  # not orthonormal, as a policy predicts
    batched = rotation_6d_to_matrix(noisy)
    for i in range(len(R)):
        np.testing.assert_array_equal(matrix_to_r6(R[i]), r6[i])
        np.testing.assert_allclose(r6_to_matrix(r6[i]), R[i], atol=1e-12)
        np.testing.assert_allclose(r6_to_matrix(noisy[i]), batched[i], atol=1e-12)
        np.testing.assert_allclose(robust_r6_to_matrix(noisy[i]), batched[i], atol=1e-12)
        np.testing.assert_allclose(robust_r6_to_matrix(1e200 * noisy[i]), batched[i], atol=1e-12)
        assert is_orthonormal_r6(r6[i]) and not is_orthonormal_r6(1.1 * r6[i])
    np.testing.assert_allclose(orthonormalize_rotation_6d(noisy), matrix_to_rotation_6d(batched))
    # Degenerate input: None, nan, or (batched) a finite matrix.
    zero = np.zeros(6)
    parallel = np.array([1.0, 0.0, 0.0, 2.0, 0.0, 0.0])
    for bad in (zero, parallel):
        assert robust_r6_to_matrix(bad) is None
        assert not np.isfinite(r6_to_matrix(bad)).all()
        assert np.isfinite(rotation_6d_to_matrix(bad)).all()
    assert robust_r6_to_matrix(np.full(6, np.nan)) is None


def test_the_torch_version_agrees_with_the_numpy_one():
    import torch

    from dipcom_drake.policies import rotation

    rng = np.random.default_rng(1)
    R = _random_rotations(rng, 40).reshape(4, 10, 3, 3)
    raw = matrix_to_rotation_6d(R) + rng.normal(0.0, 0.3, (4, 10, 6))
    raw[0, 0] = 0.0  # degenerate: both clamp the norm at EPS
    for dtype, tol in ((torch.float64, 1e-12), (torch.float32, 1e-5)):
        t = torch.tensor(raw, dtype=dtype)
        np.testing.assert_allclose(rotation.rotation_6d_to_matrix(t).numpy(),
                                   rotation_6d_to_matrix(raw), atol=tol)
        np.testing.assert_allclose(rotation.orthonormalize_rotation_6d(t).numpy(),
                                   orthonormalize_rotation_6d(raw), atol=tol)
        np.testing.assert_allclose(
            rotation.matrix_to_rotation_6d(torch.tensor(R, dtype=dtype)).numpy(),
            matrix_to_rotation_6d(R), atol=tol)
    # numpy in, numpy out, through the same function.
    assert isinstance(rotation.rotation_6d_to_matrix(raw), np.ndarray)
    np.testing.assert_array_equal(rotation.rotation_6d_to_matrix(raw), rotation_6d_to_matrix(raw))


def test_layout_imports_neither_torch_nor_pydrake():
    code = ("import sys, dipcom_drake.layout; "
            "print(sorted(m for m in ('torch', 'pydrake') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True,
                         env={**os.environ, "PYTHONPATH": REPO}, check=True)
    assert out.stdout.strip() == "[]"


def test_a_scripted_simulation_does_not_import_torch():
    """`simulate --policy scripted` (cameras and task systems included) runs a few steps without
    torch, torchvision or diffusers ever being imported: they load only for a learned policy."""
    code = textwrap.dedent("""
        import sys
        from dipcom_drake.simulate import main
        rc = main(["--task", "peg", "--policy", "scripted", "--duration", "0.07",
                   "--no-meshcat"])
        loaded = sorted(m for m in ("torch", "torchvision", "diffusers") if m in sys.modules)
        print("RESULT", rc, loaded)
    """)
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True,
                         env={**os.environ, "PYTHONPATH": REPO}, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "RESULT 0 []" in out.stdout, out.stdout[-2000:]

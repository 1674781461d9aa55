"""Continuous 6-D rotation representation of Zhou et al. (CVPR 2019).

Convention (used everywhere in dipcom_drake): the 6-D vector is the first two COLUMNS of the
rotation matrix, concatenated column 1 then column 2::

    R = [c1 c2 c3]   ->   r6 = [c1_x, c1_y, c1_z, c2_x, c2_y, c2_z]

(pytorch3d's ``matrix_to_rotation_6d`` takes the first two ROWS instead; do not mix them.)
Decoding is Gram-Schmidt: b1 = N(a1), b2 = N(a2 - (b1 . a2) b1), b3 = b1 x b2, R = [b1 b2 b3].

Every function is batched over leading dimensions and accepts numpy arrays or torch tensors,
returning the same kind (and dtype/device) it was given. Inputs are never modified.
"""

from __future__ import annotations

import numpy as np
import torch

EPS = 1e-8


def _is_torch(x) -> bool:
    return isinstance(x, torch.Tensor)


def _normalize(v, eps: float = EPS):
    if _is_torch(v):
        return v / v.norm(dim=-1, keepdim=True).clamp_min(eps)
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), eps)


def _dot(a, b):
    """Inner product over the last axis, keeping it (size 1) for broadcasting."""
    if _is_torch(a):
        return (a * b).sum(dim=-1, keepdim=True)
    return (a * b).sum(axis=-1, keepdims=True)


def _cross(a, b):
    if _is_torch(a):
        return torch.linalg.cross(a, b, dim=-1)
    return np.cross(a, b, axis=-1)


def _stack_columns(b1, b2, b3):
    if _is_torch(b1):
        return torch.stack((b1, b2, b3), dim=-1)
    return np.stack((b1, b2, b3), axis=-1)


def _cat(a, b):
    if _is_torch(a):
        return torch.cat((a, b), dim=-1)
    return np.concatenate((a, b), axis=-1)


def _as_float(x):
    """numpy inputs that are not floating point become float64; tensors are kept as they are."""
    if _is_torch(x):
        return x if x.is_floating_point() else x.float()
    x = np.asarray(x)
    return x if np.issubdtype(x.dtype, np.floating) else x.astype(np.float64)


def matrix_to_rotation_6d(R):
    """(..., 3, 3) rotation matrices -> (..., 6) = [column 1, column 2]."""
    R = _as_float(R)
    if R.shape[-2:] != (3, 3):
        raise ValueError(f"matrix_to_rotation_6d expects (..., 3, 3), got {tuple(R.shape)}")
    return _cat(R[..., :, 0], R[..., :, 1])


def rotation_6d_to_matrix(r6):
    """(..., 6) -> (..., 3, 3) by Gram-Schmidt on the two columns (any non-degenerate input)."""
    r6 = _as_float(r6)
    if r6.shape[-1] != 6:
        raise ValueError(f"rotation_6d_to_matrix expects (..., 6), got {tuple(r6.shape)}")
    a1, a2 = r6[..., 0:3], r6[..., 3:6]
    b1 = _normalize(a1)
    b2 = _normalize(a2 - _dot(b1, a2) * b1)
    b3 = _cross(b1, b2)
    return _stack_columns(b1, b2, b3)


def orthonormalize_rotation_6d(r6):
    """Project an arbitrary (..., 6) vector onto the nearest valid 6-D rotation (Gram-Schmidt)."""
    return matrix_to_rotation_6d(rotation_6d_to_matrix(r6))

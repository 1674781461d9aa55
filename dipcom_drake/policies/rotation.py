"""The 6-D rotation of :mod:`dipcom_drake.layout`, for torch tensors as well as numpy arrays.

The convention (first two COLUMNS of R, decoded by Gram-Schmidt) is defined in
:mod:`dipcom_drake.layout`, which also holds the numpy version; the functions here take numpy
arrays (handed to that version) or torch tensors (the same arithmetic in torch), batched over
leading dimensions, and return the same kind (and dtype/device) they were given. Inputs are
never modified. tests/test_layout.py checks that the torch and numpy results agree.
"""

from __future__ import annotations

import torch

from dipcom_drake import layout
from dipcom_drake.layout import EPS


def _as_float(x: torch.Tensor) -> torch.Tensor:
    return x if x.is_floating_point() else x.float()


def matrix_to_rotation_6d(R):
    """(..., 3, 3) rotation matrices -> (..., 6) = [column 1, column 2]."""
    if not isinstance(R, torch.Tensor):
        return layout.matrix_to_rotation_6d(R)
    R = _as_float(R)
    if R.shape[-2:] != (3, 3):
        raise ValueError(f"matrix_to_rotation_6d expects (..., 3, 3), got {tuple(R.shape)}")
    return torch.cat((R[..., :, 0], R[..., :, 1]), dim=-1)


def rotation_6d_to_matrix(r6):
    """(..., 6) -> (..., 3, 3) by Gram-Schmidt on the two columns (any non-degenerate input)."""
    if not isinstance(r6, torch.Tensor):
        return layout.rotation_6d_to_matrix(r6)
    r6 = _as_float(r6)
    if r6.shape[-1] != 6:
        raise ValueError(f"rotation_6d_to_matrix expects (..., 6), got {tuple(r6.shape)}")
    a1, a2 = r6[..., 0:3], r6[..., 3:6]
    b1 = a1 / a1.norm(dim=-1, keepdim=True).clamp_min(EPS)
    b2 = a2 - (b1 * a2).sum(dim=-1, keepdim=True) * b1
    b2 = b2 / b2.norm(dim=-1, keepdim=True).clamp_min(EPS)
    b3 = torch.linalg.cross(b1, b2, dim=-1)
    return torch.stack((b1, b2, b3), dim=-1)


def orthonormalize_rotation_6d(r6):
    """Project an arbitrary (..., 6) vector onto the nearest valid 6-D rotation (Gram-Schmidt)."""
    return matrix_to_rotation_6d(rotation_6d_to_matrix(r6))

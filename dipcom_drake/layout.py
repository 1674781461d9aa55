"""The per-arm layout of the flat vectors and the 6-D rotation, defined once (numpy only).

Every flat vector is one block per arm, in the order of the arms it is for (the scenario's
active arms, ``DatasetSpec.arms``, ``PolicySpec.arms``)::

    one arm's block    0   3         9   10           16
    pose      (9)     [ p | r6      ]                       p: position [m], r6: 6-D rotation
    state     (10)    [ p | r6      | w ]                   w: gripper width [m]
    action    (16)    [ p | r6      | w | k          ]      k: stiffness diagonal (3 N/m, 3 N m/rad)
    wrench    (6)     [ f   | t ]                           f: force [N], t: torque [N m]

The action's pose is the target tcp pose; the state's is the measured one. The stiffness is
translational xyz then rotational xyz.

The 6-D rotation (Zhou et al., CVPR 2019) is the first two COLUMNS of the rotation matrix,
column 1 then column 2::

    R = [c1 c2 c3]   ->   r6 = [c1_x, c1_y, c1_z, c2_x, c2_y, c2_z]

(pytorch3d's ``matrix_to_rotation_6d`` takes the first two ROWS instead; do not mix them.)
Decoding is Gram-Schmidt: b1 = N(a1), b2 = N(a2 - (b1 . a2) b1), b3 = b1 x b2, R = [b1 b2 b3].
Three decoders, for three uses:

- ``rotation_6d_to_matrix``: batched over leading axes; a degenerate column is divided by at
  least 1e-8 (finite output), the policies' and the data's version;
- ``r6_to_matrix``: one rotation, scalar arithmetic for the 1 kHz loop (several times faster
  than small numpy ops); degenerate or non-finite input gives nan / inf as numpy would;
- ``robust_r6_to_matrix``: one rotation from any input (garbage included, huge values too);
  None when it is degenerate (the safety layer).

For a valid rotation all three agree (tests/test_layout.py); :mod:`dipcom_drake.policies.rotation`
has the torch version of the batched pair and agrees with it. Nothing here imports pydrake or
torch.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

# Sizes of the parts of one arm's block.
POSITION_DIM = 3
ROT6D_DIM = 6
POSE_DIM = POSITION_DIM + ROT6D_DIM  # 9
GRIPPER_DIM = 1
STIFFNESS_DIM = 6
WRENCH_DIM = 6  # force 3 + torque 3

# (part name, size) of one arm's block, in order.
STATE_PARTS = (("pose", POSE_DIM), ("gripper_width", GRIPPER_DIM))
ACTION_PARTS = (("pose", POSE_DIM), ("gripper_width", GRIPPER_DIM), ("stiffness", STIFFNESS_DIM))
WRENCH_PARTS = (("wrench", WRENCH_DIM),)

STATE_DIM_PER_ARM = sum(n for _, n in STATE_PARTS)  # 10
ACTION_DIM_PER_ARM = sum(n for _, n in ACTION_PARTS)  # 16
WRENCH_DIM_PER_ARM = WRENCH_DIM  # 6

# Slices within one arm's block (a pose, state and action start alike).
POSITION = slice(0, POSITION_DIM)
ROT6D = slice(POSITION_DIM, POSE_DIM)
# The 6-D rotation's two columns (rotation matrix columns 1 and 2) within a pose.
ROT6D_COLUMN_1 = slice(POSITION_DIM, POSITION_DIM + 3)
ROT6D_COLUMN_2 = slice(POSITION_DIM + 3, POSE_DIM)
POSE = slice(0, POSE_DIM)
GRIPPER = POSE_DIM  # index of the gripper width in a state or an action
GRIPPER_SLICE = slice(GRIPPER, GRIPPER + GRIPPER_DIM)
STIFFNESS = slice(GRIPPER + GRIPPER_DIM, ACTION_DIM_PER_ARM)
FORCE = slice(0, 3)
TORQUE = slice(3, WRENCH_DIM)

# The per-arm targets of an action that the action interpolator and the safety layer output
# as ports '<arm>.<name>': name -> slice of one arm's action.
ACTION_TARGETS = {"target_pose": POSE, "gripper_width": GRIPPER_SLICE, "stiffness": STIFFNESS}


def arm_slice(i: int, per_arm: int = ACTION_DIM_PER_ARM) -> slice:
    """Slice of arm i's block in a flat vector of `per_arm` values per arm (default: actions)."""
    return slice(per_arm * i, per_arm * (i + 1))


def arm_block(vector, i: int, per_arm: int = ACTION_DIM_PER_ARM):
    """Arm i's block of a flat vector (last axis), as a view."""
    return vector[..., arm_slice(i, per_arm)]


def named_slices(arms: Sequence[str], parts) -> dict[str, slice]:
    """'<arm>.<part>' -> slice of the flat vector, e.g. named_slices(("r1", "r2"), ACTION_PARTS)
    ['r2.stiffness'] == slice(26, 32)."""
    layout, start = {}, 0
    for arm in arms:
        for name, dim in parts:
            layout[f"{arm}.{name}"] = slice(start, start + dim)
            start += dim
    return layout


def pack_arm_action(pose, gripper_width, stiffness) -> np.ndarray:
    """One arm's (16,) action from its target pose (9), gripper width and stiffness (6)."""
    return np.concatenate([np.asarray(pose, dtype=float).reshape(POSE_DIM),
                           np.asarray(gripper_width, dtype=float).reshape(GRIPPER_DIM),
                           np.asarray(stiffness, dtype=float).reshape(STIFFNESS_DIM)])


def unpack_arm_action(action) -> tuple[np.ndarray, float, np.ndarray]:
    """(target pose 9, gripper width, stiffness 6) of one arm's (16,) action (views)."""
    if len(action) != ACTION_DIM_PER_ARM:
        raise ValueError(f"one arm's action has {ACTION_DIM_PER_ARM} values, got {len(action)}")
    return action[POSE], float(action[GRIPPER]), action[STIFFNESS]


def pack_action(arm_actions) -> np.ndarray:
    """The flat (16 n,) action from n arms' (16,) actions, in arm order."""
    blocks = [np.asarray(a, dtype=float) for a in arm_actions]
    for a in blocks:
        if a.shape != (ACTION_DIM_PER_ARM,):
            raise ValueError(f"one arm's action has {ACTION_DIM_PER_ARM} values, got {a.shape}")
    return np.concatenate(blocks)


def unpack_action(action) -> list[np.ndarray]:
    """The n arms' (16,) actions (views) of a flat (16 n,) action."""
    n, rest = divmod(len(action), ACTION_DIM_PER_ARM)
    if rest:
        raise ValueError(f"an action has {ACTION_DIM_PER_ARM} values per arm, got {len(action)}")
    return [action[arm_slice(i)] for i in range(n)]


# ------------------------------------------------------------------------------------------------
# 6-D rotation, batched (..., 6) <-> (..., 3, 3).

EPS = 1e-8  # smallest norm a column is divided by in rotation_6d_to_matrix


def _as_float(x) -> np.ndarray:
    """Inputs that are not floating point become float64."""
    x = np.asarray(x)
    return x if np.issubdtype(x.dtype, np.floating) else x.astype(np.float64)


def _normalize(v, eps: float = EPS):
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), eps)


def matrix_to_rotation_6d(R) -> np.ndarray:
    """(..., 3, 3) rotation matrices -> (..., 6) = [column 1, column 2]."""
    R = _as_float(R)
    if R.shape[-2:] != (3, 3):
        raise ValueError(f"matrix_to_rotation_6d expects (..., 3, 3), got {tuple(R.shape)}")
    return np.concatenate((R[..., :, 0], R[..., :, 1]), axis=-1)


def rotation_6d_to_matrix(r6) -> np.ndarray:
    """(..., 6) -> (..., 3, 3) by Gram-Schmidt on the two columns (any non-degenerate input)."""
    r6 = _as_float(r6)
    if r6.shape[-1] != ROT6D_DIM:
        raise ValueError(f"rotation_6d_to_matrix expects (..., 6), got {tuple(r6.shape)}")
    a1, a2 = r6[..., 0:3], r6[..., 3:6]
    b1 = _normalize(a1)
    b2 = _normalize(a2 - (b1 * a2).sum(axis=-1, keepdims=True) * b1)
    b3 = np.cross(b1, b2, axis=-1)
    return np.stack((b1, b2, b3), axis=-1)


def orthonormalize_rotation_6d(r6) -> np.ndarray:
    """Project an arbitrary (..., 6) vector onto the nearest valid 6-D rotation (Gram-Schmidt)."""
    return matrix_to_rotation_6d(rotation_6d_to_matrix(r6))


# ------------------------------------------------------------------------------------------------
# 6-D rotation, one at a time (the 1 kHz loop and the safety layer).


def matrix_to_r6(R: np.ndarray) -> np.ndarray:
    """One 3x3 rotation matrix -> its (6,) = [column 1, column 2]."""
    return np.concatenate((R[:, 0], R[:, 1]))


def r6_to_matrix(r6) -> np.ndarray:
    """One 6-D rotation [column 1, column 2] -> 3x3 matrix by Gram-Schmidt."""
    # Scalar arithmetic: for one rotation it is several times faster than small numpy ops.
    a1x, a1y, a1z, a2x, a2y, a2z = (float(x) for x in r6[0:6])
    n1 = math.sqrt(a1x * a1x + a1y * a1y + a1z * a1z)
    if n1 > 0.0 and math.isfinite(n1):
        b1x, b1y, b1z = a1x / n1, a1y / n1, a1z / n1
        dot = b1x * a2x + b1y * a2y + b1z * a2z
        b2x, b2y, b2z = a2x - dot * b1x, a2y - dot * b1y, a2z - dot * b1z
        n2 = math.sqrt(b2x * b2x + b2y * b2y + b2z * b2z)
        if n2 > 0.0 and math.isfinite(n2):
            b2x, b2y, b2z = b2x / n2, b2y / n2, b2z / n2
            return np.array([[b1x, b2x, b1y * b2z - b1z * b2y],
                             [b1y, b2y, b1z * b2x - b1x * b2z],
                             [b1z, b2z, b1x * b2y - b1y * b2x]])
    return _r6_to_matrix_numpy(r6)  # degenerate or non-finite: numpy's nan/inf semantics


def _r6_to_matrix_numpy(r6) -> np.ndarray:
    a1 = np.asarray(r6[0:3], dtype=float)
    a2 = np.asarray(r6[3:6], dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        b1 = a1 / math.sqrt(a1 @ a1)
        b2 = a2 - (b1 @ a2) * b1
        b2 = b2 / math.sqrt(b2 @ b2) if b2 @ b2 > 0 else b2 / 0.0
    b3 = np.cross(b1, b2)
    return np.column_stack((b1, b2, b3))


def robust_r6_to_matrix(r6) -> np.ndarray | None:
    """Gram-Schmidt of a 6-D rotation that survives huge values; None if degenerate."""
    x1, y1, z1, x2, y2, z2 = np.asarray(r6[0:6], dtype=float).tolist()
    s1 = max(abs(x1), abs(y1), abs(z1))
    s2 = max(abs(x2), abs(y2), abs(z2))
    if not (0.0 < s1 < math.inf and 0.0 < s2 < math.inf):
        return None
    x1, y1, z1 = x1 / s1, y1 / s1, z1 / s1
    x2, y2, z2 = x2 / s2, y2 / s2, z2 / s2
    n1 = math.sqrt(x1 * x1 + y1 * y1 + z1 * z1)
    x1, y1, z1 = x1 / n1, y1 / n1, z1 / n1
    d = x1 * x2 + y1 * y2 + z1 * z2
    x2, y2, z2 = x2 - d * x1, y2 - d * y1, z2 - d * z1
    n2 = math.sqrt(x2 * x2 + y2 * y2 + z2 * z2)
    if n2 < 1e-6:
        return None
    x2, y2, z2 = x2 / n2, y2 / n2, z2 / n2
    return np.array([[x1, x2, y1 * z2 - z1 * y2],
                     [y1, y2, z1 * x2 - x1 * z2],
                     [z1, z2, x1 * y2 - y1 * x2]])


def is_orthonormal_r6(r6, tol: float = 1e-3) -> bool:
    """Whether a finite 6-D rotation is orthonormal within `tol` (as a sensor reads it)."""
    x1, y1, z1, x2, y2, z2 = np.asarray(r6, dtype=float).tolist()
    return (abs(x1 * x1 + y1 * y1 + z1 * z1 - 1.0) < tol
            and abs(x2 * x2 + y2 * y2 + z2 * z2 - 1.0) < tol
            and abs(x1 * x2 + y1 * y2 + z1 * z2) < tol)

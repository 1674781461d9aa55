"""Generate the robot and object models under ``models/``.

Run ``python -m dipcom_drake.assets`` (or ``python -m dipcom_drake.assets --out DIR``) to
(re)write every generated model file. The output is deterministic: the same bytes on every
run, so the committed files can be checked against a fresh generation (tests/test_models.py).

All dimensions live in the constants below and in ``PART_DIMENSIONS``; code and tests read
them from here instead of repeating numbers. Lengths in metres, masses in kilograms.

Frame conventions (every object is one body whose body frame is its model frame):

* UR5e ``base_link``: DH base frame, z up. ``tool0``: UR flange frame (DH frame 6), z out
  of the flange. Link i's frame is DH frame i-1 rotated by q_i about its z axis.
* Gripper ``gripper_base``: flange mounting face, same axes as ``tool0`` (weld with the
  identity). Fingers open along +-y; ``tcp`` sits between the pads at
  ``PART_DIMENSIONS["gripper_tcp_offset"]`` along z. Width = left + right joint positions.
* Table: top surface is z = 0. Mortar: origin at the bottom of its base, z up.
* Pestle: origin at the grinding tip, z from tip to handle.
* Eraser: origin at the centre of the rubbing face, z into the eraser.
* Notepad: origin at the centre of its bottom face, z up.
* Pegs: origin at the centre of the insertion end, z along the axis toward the other end.
* Hole blocks: origin at the centre of the hole opening (top face), z out of the hole, so
  the inserted depth of a peg is -z of its tip in the block frame.
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Sequence

import numpy as np

REPO_ROOT = Path(__file__).resolve().parent.parent
MODELS_DIR = REPO_ROOT / "models"

# Model files relative to models/, one entry per model (an explicit registry).
MODEL_FILES = {
    "ur5e": "ur5e/ur5e.urdf",
    "gripper": "gripper/parallel_gripper.urdf",
    "table": "scene/table.sdf",
    "mortar": "grinding/mortar.sdf",
    "pestle": "grinding/pestle.sdf",
    "eraser": "eraser/eraser.sdf",
    "notepad": "eraser/notepad.sdf",
    "round_peg": "peg/round_peg.sdf",
    "round_hole_block": "peg/round_hole_block.sdf",
    "cuboid_peg": "peg/cuboid_peg.sdf",
    "cuboid_hole_block": "peg/cuboid_hole_block.sdf",
}
OBJ_DECIMALS = 7  # vertex coordinates in the OBJ files: 0.1 micrometre
# Generated meshes relative to models/.
MESH_FILES = {
    "mortar_bowl": "grinding/mortar_bowl.obj",
    "round_hole_block": "peg/round_hole_block.obj",
}
# Generated collision-only meshes (not watertight; see round_hole_block_collision_mesh).
COLLISION_MESH_FILES = {
    "round_hole_block": "peg/round_hole_block_collision.obj",
}

# ---------------------------------------------------------------------------------------
# UR5e: Universal Robots' published standard DH parameters and link data.
# ---------------------------------------------------------------------------------------
UR5E_DH_D = (0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996)
UR5E_DH_A = (0.0, -0.425, -0.3922, 0.0, 0.0, 0.0)
UR5E_DH_ALPHA = (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0)
UR5E_JOINT_NAMES = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint",
                    "wrist_1_joint", "wrist_2_joint", "wrist_3_joint")
UR5E_MOVING_LINKS = ("shoulder_link", "upper_arm_link", "forearm_link",
                     "wrist_1_link", "wrist_2_link", "wrist_3_link")
UR5E_LINK_MASSES = {
    "base_link": 4.0, "shoulder_link": 3.761, "upper_arm_link": 8.058,
    "forearm_link": 2.846, "wrist_1_link": 1.37, "wrist_2_link": 1.3, "wrist_3_link": 0.365,
}
# Centres of mass of the moving links, UR's published values in DH frame i (the frame at
# the distal end of link i).
UR5E_COM_DH = (
    (0.0, -0.02561, 0.00193), (0.2125, 0.0, 0.11336), (0.15, 0.0, 0.0265),
    (0.0, -0.0018, 0.01634), (0.0, 0.0018, 0.01634), (0.0, 0.0, -0.001159),
)
# Solid-cylinder stand-ins for the link inertias: (axis in the link frame, radius, length).
UR5E_INERTIA_CYLINDERS = (
    ("z", 0.060, 0.150), ("x", 0.054, 0.425), ("x", 0.040, 0.392),
    ("y", 0.045, 0.120), ("y", 0.045, 0.120), ("z", 0.0375, 0.0345),
)
UR5E_POSITION_LIMITS = (2 * math.pi, 2 * math.pi, math.pi, 2 * math.pi, 2 * math.pi,
                        2 * math.pi)
UR5E_VELOCITY_LIMIT = math.pi
UR5E_EFFORT_LIMITS = (150.0, 150.0, 150.0, 28.0, 28.0, 28.0)
UR5E_GEAR_RATIO = 101.0
# Reflected rotor inertia (rotor_inertia * gear_ratio^2) per joint [kg m^2]. This is what
# keeps the light wrist links stable under a 1 kHz Cartesian impedance controller.
UR5E_REFLECTED_INERTIA = (0.3, 0.3, 0.3, 0.08, 0.08, 0.08)
UR5E_JOINT_DAMPING = (1.0, 1.0, 1.0, 0.5, 0.5, 0.5)

UR_GREY = (0.72, 0.75, 0.78, 1.0)
UR_BLUE = (0.38, 0.55, 0.72, 1.0)
DARK_GREY = (0.22, 0.23, 0.25, 1.0)
BLACK = (0.08, 0.08, 0.09, 1.0)

# ---------------------------------------------------------------------------------------
# Key dimensions of the gripper and the task objects (one place for code and tests).
# ---------------------------------------------------------------------------------------
PART_DIMENSIONS = {
    # Gripper (Robotiq 2F-85 like). tcp offset along the flange z axis.
    "gripper_tcp_offset": 0.15,
    "gripper_finger_stroke": 0.0425,          # per finger; width = left + right
    "gripper_max_width": 0.085,
    "gripper_pad_size": (0.022, 0.008, 0.025),  # x (across), y (thickness), z (along tool)
    "gripper_base_mass": 0.9,                 # incl. the wrist F/T sensor housing
    "gripper_finger_mass": 0.05,
    "gripper_finger_effort": 40.0,            # [N] per finger
    "gripper_finger_velocity": 0.15,          # [m/s]
    # Table: top surface at z = 0.
    "table_size": (1.6, 1.4, 0.04),
    "table_height": 0.75,                     # floor to top, legs are visual only
    "table_mass": 30.0,
    # Mortar (origin at the bottom of its base).
    "mortar_inner_radius": 0.040,             # bowl radius at the rim = hemisphere radius
    "mortar_inner_floor_height": 0.012,       # lowest point of the bowl above the origin
    "mortar_depth": 0.046,                    # rim to inner floor
    "mortar_rim_height": 0.058,
    "mortar_outer_radius": 0.052,
    "mortar_base_radius": 0.046,
    "mortar_segments": 32,                    # around the axis
    "mortar_bowl_rings": 8,                   # rings on the hemisphere, equator to pole
    "mortar_density": 2300.0,                 # porcelain
    # Pestle (origin at the tip, z toward the handle).
    "pestle_radius": 0.012,
    "pestle_length": 0.12,                    # tip to handle end, capsule
    "pestle_mass": 0.2,
    "pestle_grasp_height": 0.085,             # suggested tcp position on the axis
    # Eraser (origin at the centre of the rubbing face, z into the eraser).
    "eraser_size": (0.05, 0.02, 0.012),       # x, y (grasp across), z (height)
    "eraser_mass": 0.03,
    "eraser_grasp_height": 0.0145,            # tcp on the z axis: pad lower edges 2 mm up
    # Notepad (origin at the centre of its bottom face).
    "notepad_size": (0.21, 0.15, 0.008),
    "notepad_top_height": 0.008,
    "notepad_mass": 0.2,
    # Pegs (origin at the insertion end, z toward the other end).
    "peg_length": 0.08,
    "peg_mass": 0.1,
    "round_peg_radius": 0.010,
    "cuboid_peg_side": 0.020,
    "peg_grasp_height": 0.06,                 # suggested tcp position on the axis
    # Hole blocks (origin at the centre of the opening, z out of the hole).
    "round_hole_radius": 0.011,               # INSCRIBED radius of the bore polygon
    "round_hole_polygon_sides": 24,
    "cuboid_hole_side": 0.022,
    "hole_depth": 0.038,
    "hole_block_size": (0.06, 0.06, 0.05),    # x, y, z; top face at z = 0
    "hole_block_mass": 0.3,
    "hole_block_grasp_height": -0.025,        # centre of the block sides
}

# Contact materials: (mu, Hunt-Crossley dissipation [s/m], hydroelastic modulus [Pa] or
# None for rigid, mesh resolution hint [m] or None). The pegs' hint is 5 mm (2.5 mm up to
# version 0.1.7): the round peg's contact surfaces were the largest cost of the peg tasks' plant
# step; at 5 mm the scripted peg episode runs 1.31x faster without cameras, its physics tests
# and the demonstrators' scores unchanged (benchmarks/realtime/README.md, version 0.1.8). Drake
# ignores the hint for a compliant box, so the cuboid peg is the same at any hint.
MATERIALS = {
    "table": (0.5, 5.0, None, None),
    "ceramic": (0.5, 3.0, None, None),
    "pestle": (0.5, 3.0, 2e7, 0.005),
    "finger_pad": (1.0, 8.0, 2e6, 0.005),
    "eraser": (0.9, 8.0, 3e6, 0.004),
    "notepad": (0.6, 5.0, 5e6, 0.015),
    "peg": (0.5, 5.0, 5e6, 0.005),
    "hole_block": (0.3, 3.0, None, None),
}


# ---------------------------------------------------------------------------------------
# Small pure functions (numpy only).
# ---------------------------------------------------------------------------------------
def rot_x(angle: float) -> np.ndarray:
    """3x3 rotation about x."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_z(angle: float) -> np.ndarray:
    """3x3 rotation about z."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def homogeneous(R: np.ndarray, p: Sequence[float]) -> np.ndarray:
    """4x4 homogeneous transform from a rotation and a translation."""
    X = np.eye(4)
    X[:3, :3] = R
    X[:3, 3] = p
    return X


def dh_transform(theta: float, d: float, a: float, alpha: float) -> np.ndarray:
    """Standard DH row: Rz(theta) Tz(d) Tx(a) Rx(alpha)."""
    return (homogeneous(rot_z(theta), (0.0, 0.0, 0.0))
            @ homogeneous(np.eye(3), (a, 0.0, d)) @ homogeneous(rot_x(alpha), (0.0, 0.0, 0.0)))


def ur5e_dh_forward_kinematics(q: Sequence[float]) -> np.ndarray:
    """Pose of ``tool0`` (DH frame 6) in ``base_link`` for joint angles q (6,), 4x4."""
    q = np.asarray(q, dtype=float).reshape(6)
    X = np.eye(4)
    for i in range(6):
        X = X @ dh_transform(q[i], UR5E_DH_D[i], UR5E_DH_A[i], UR5E_DH_ALPHA[i])
    return X


def ur5e_joint_origins() -> list[tuple[tuple[float, float, float], tuple[float, float, float]]]:
    """URDF (xyz, rpy) of the six joints and of the fixed tool0 joint (7 entries).

    Joint 1 sits at the base origin; joint i+1 (and tool0) is the constant part of DH row i,
    Tz(d_i) Tx(a_i) Rx(alpha_i) = translation (a_i, 0, d_i) then roll alpha_i."""
    origins = [((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))]
    for i in range(6):
        origins.append(((UR5E_DH_A[i], 0.0, UR5E_DH_D[i]), (UR5E_DH_ALPHA[i], 0.0, 0.0)))
    return origins


def cylinder_inertia(mass: float, radius: float, length: float, axis: str = "z") -> np.ndarray:
    """Rotational inertia (3x3, about the centre of mass) of a solid cylinder."""
    axial = 0.5 * mass * radius**2
    transverse = mass * (3 * radius**2 + length**2) / 12.0
    diag = [transverse] * 3
    diag["xyz".index(axis)] = axial
    return np.diag(diag)


def box_inertia(mass: float, size: Sequence[float]) -> np.ndarray:
    """Rotational inertia (3x3, about the centre) of a solid box of size (x, y, z)."""
    x, y, z = size
    return np.diag([mass * (y * y + z * z) / 12, mass * (x * x + z * z) / 12,
                    mass * (x * x + y * y) / 12])


def capsule_inertia(mass: float, radius: float, cylinder_length: float) -> np.ndarray:
    """Rotational inertia (about the centre) of a solid capsule along z.

    ``cylinder_length`` is the length of the straight part (total length + 2 radius)."""
    r, L = radius, cylinder_length
    v_cyl = math.pi * r * r * L
    v_hemi = 2.0 / 3.0 * math.pi * r**3
    m_cyl = mass * v_cyl / (v_cyl + 2 * v_hemi)
    m_hemi = mass * v_hemi / (v_cyl + 2 * v_hemi)
    izz = 0.5 * m_cyl * r * r + 2 * m_hemi * 0.4 * r * r
    ixx = m_cyl * (L * L / 12 + r * r / 4) + 2 * m_hemi * (0.4 * r * r + L * L / 4 + 3 * L * r / 8)
    return np.diag([ixx, ixx, izz])


def revolve_profile(profile: Sequence[tuple], segments: int) -> tuple[np.ndarray, np.ndarray]:
    """Closed triangle mesh of a profile revolved about z.

    Each profile entry is (r, z) for a circle of radius r, or (r, z, "square") for the
    outline of a square of half side r (axis aligned), sampled at the same angles as the
    circles. The profile runs from a point on the axis to a point on the axis with the
    material on its left (counter-clockwise in the r-z half plane), so faces point outward.
    Every ring uses the same angles, so there are no T-junctions; points with r = 0 become
    single pole vertices. Returns (vertices (V, 3), faces (F, 3) zero-based)."""
    assert profile[0][0] == 0.0 and profile[-1][0] == 0.0, "profile must start/end on axis"
    angles = [2 * math.pi * j / segments for j in range(segments)]
    vertices: list[tuple[float, float, float]] = []
    rings: list[list[int]] = []
    for entry in profile:
        r, z = entry[0], entry[1]
        square = len(entry) > 2 and entry[2] == "square"
        if r == 0.0:
            rings.append([len(vertices)] * segments)
            vertices.append((0.0, 0.0, z))
            continue
        rings.append(list(range(len(vertices), len(vertices) + segments)))
        for a in angles:
            c, s = math.cos(a), math.sin(a)
            rho = r / max(abs(c), abs(s)) if square else r
            vertices.append((rho * c, rho * s, z))
    faces: list[tuple[int, int, int]] = []
    for k in range(len(profile) - 1):
        lo, hi = rings[k], rings[k + 1]
        for j in range(segments):
            jn = (j + 1) % segments
            if profile[k][0] != 0.0:
                faces.append((lo[j], lo[jn], hi[j]))
            if profile[k + 1][0] != 0.0:
                faces.append((lo[jn], hi[jn], hi[j]))
    return np.round(np.array(vertices, dtype=float), OBJ_DECIMALS) + 0.0, np.array(faces, dtype=int)


def mesh_edge_use_counts(faces: np.ndarray) -> dict[tuple[int, int], int]:
    """How many faces use each undirected edge (a watertight mesh has all counts 2)."""
    counts: dict[tuple[int, int], int] = {}
    for f in np.asarray(faces):
        for a, b in ((f[0], f[1]), (f[1], f[2]), (f[2], f[0])):
            key = (int(min(a, b)), int(max(a, b)))
            counts[key] = counts.get(key, 0) + 1
    return counts


def mesh_is_watertight(faces: np.ndarray) -> bool:
    """True when every edge is shared by exactly two faces used in opposite directions."""
    directed: dict[tuple[int, int], int] = {}
    for f in np.asarray(faces):
        for a, b in ((f[0], f[1]), (f[1], f[2]), (f[2], f[0])):
            directed[(int(a), int(b))] = directed.get((int(a), int(b)), 0) + 1
    if any(n != 1 for n in directed.values()):
        return False
    return all((b, a) in directed for a, b in directed) and all(
        n == 2 for n in mesh_edge_use_counts(faces).values())


def mesh_signed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Signed volume of a closed triangle mesh (positive for outward-facing triangles)."""
    v = np.asarray(vertices)[np.asarray(faces)]
    return float(np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum() / 6.0)


def mesh_mass_properties(vertices: np.ndarray, faces: np.ndarray, density: float
                         ) -> tuple[float, np.ndarray, np.ndarray]:
    """(mass, centre of mass (3,), inertia about the centre of mass (3, 3)) of a closed,
    outward-oriented triangle mesh of uniform density (sum over origin tetrahedra)."""
    v = np.asarray(vertices)[np.asarray(faces)]
    a, b, c = v[:, 0], v[:, 1], v[:, 2]
    vol = np.einsum("ij,ij->i", a, np.cross(b, c)) / 6.0
    volume = vol.sum()
    com = (vol[:, None] * (a + b + c) / 4.0).sum(axis=0) / volume
    # Second moments: integral of x x^T over each tetrahedron (origin, a, b, c).
    second = np.zeros((3, 3))
    for t in range(len(vol)):
        p = np.stack([a[t], b[t], c[t]])
        s = p.sum(axis=0)
        second += vol[t] / 20.0 * (np.outer(s, s) + p.T @ p)
    second *= density
    mass = density * volume
    second_com = second - mass * np.outer(com, com)
    inertia = np.trace(second_com) * np.eye(3) - second_com
    return float(mass), com, inertia


def read_obj(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and zero-based triangle faces of a simple OBJ file (v and f lines)."""
    vertices, faces = [], []
    for line in Path(path).read_text().splitlines():
        parts = line.split()
        if not parts:
            continue
        if parts[0] == "v":
            vertices.append([float(x) for x in parts[1:4]])
        elif parts[0] == "f":
            faces.append([int(x.split("/")[0]) - 1 for x in parts[1:4]])
    return np.array(vertices), np.array(faces, dtype=int)


def mortar_profile() -> list[tuple[float, float]]:
    """(r, z) profile of the mortar, counter-clockwise from the bottom centre.

    Flat base, slightly flared outer wall, flat rim, a short vertical inner lip, then a
    hemispherical bowl (the spherical-cap inner surface) down to the inner floor."""
    d = PART_DIMENSIONS
    r_in, floor = d["mortar_inner_radius"], d["mortar_inner_floor_height"]
    rim, r_out, r_base = d["mortar_rim_height"], d["mortar_outer_radius"], d["mortar_base_radius"]
    equator = floor + r_in
    profile = [(0.0, 0.0), (r_base, 0.0), (0.050, 0.010), (r_out, 0.030), (r_out, rim),
               (r_in, rim)]
    n = d["mortar_bowl_rings"]
    for k in range(n + 1):
        beta = 0.5 * math.pi * k / n
        r = 0.0 if k == n else r_in * math.cos(beta)
        profile.append((r, equator - r_in * math.sin(beta)))
    return profile


def mortar_mesh() -> tuple[np.ndarray, np.ndarray]:
    """Watertight triangle mesh of the mortar, vertices rounded as written to the OBJ."""
    return revolve_profile(mortar_profile(), PART_DIMENSIONS["mortar_segments"])


def round_hole_block_mesh() -> tuple[np.ndarray, np.ndarray]:
    """Watertight triangle mesh of the round-hole block.

    A square block (top face z = 0) with a bore that is a regular N-gon whose INSCRIBED
    radius is ``round_hole_radius`` (vertices on the circumscribed circle), flat floor at
    z = -hole_depth, no chamfer. The square outline is sampled at the polygon's angles (N is a
    multiple of 8 so the corners are samples), so there are no T-junctions. One mesh ran
    about 3-4x faster than the same bore built from 16 tangent boxes (every box near the peg
    is a broadphase pair), about real time with a 10 mm peg resting on the floor."""
    d = PART_DIMENSIONS
    n = d["round_hole_polygon_sides"]
    assert n % 8 == 0
    half, height = 0.5 * d["hole_block_size"][0], d["hole_block_size"][2]
    assert d["hole_block_size"][0] == d["hole_block_size"][1]
    r_vertex = d["round_hole_radius"] / math.cos(math.pi / n)
    depth = d["hole_depth"]
    profile = [(0.0, -height), (half, -height, "square"), (half, 0.0, "square"),
               (r_vertex, 0.0), (r_vertex, -depth), (0.0, -depth)]
    vertices, faces = revolve_profile(profile, n)
    return square_centred_floor(vertices, faces, pole=len(vertices) - 1,
                                ring=range(len(vertices) - 1 - n, len(vertices) - 1))


def round_hole_block_collision_mesh() -> tuple[np.ndarray, np.ndarray]:
    """The round-hole block's collision surface: the visual mesh with the bore floor replaced by
    ONE square of two triangles that reaches under the walls into the block's material.

    Inside the bore it is the same surface as the visual mesh (the floor plane z = -hole_depth
    within the bore polygon, the same walls and outside), so the peg meets the same geometry.
    But a compliant part resting on the floor meets 2 rigid triangles instead of the 30 of
    ``square_centred_floor``: the hydroelastic contact surface has one polygon per
    (tetrahedron, triangle) pair, and the 28 thin triangles of the ring under the peg's rim
    cut its tetrahedra into many small pieces. The resting 10 mm peg's contact surface is 48
    faces here against 102 there, the same area and force. (The force is the same up to
    rounding: the pressure field is linear in each tetrahedron and each polygon's centroid
    integrates it exactly.) The parts of the square under the walls lie inside the material,
    where a peg never gets. The mesh is not watertight (the square's outer edges and the walls'
    bottom edges are each used by one face). That is fine for a rigid hydroelastic surface;
    the mass properties and the visual come from the watertight ``round_hole_block_mesh``."""
    d = PART_DIMENSIONS
    vertices, faces = round_hole_block_mesh()
    depth = d["hole_depth"]
    half = 0.5 * d["hole_block_size"][0]
    r_vertex = d["round_hole_radius"] / math.cos(math.pi / d["round_hole_polygon_sides"])
    on_floor = np.all(np.abs(vertices[faces][:, :, 2] + depth) < 1e-9, axis=1)
    faces = faces[~on_floor]
    used = np.unique(faces)  # drop the floor's own vertices (the centre square's corners)
    index = np.full(len(vertices), -1)
    index[used] = np.arange(len(used))
    vertices, faces = vertices[used], index[faces]
    h = 0.5 * (r_vertex + half)  # contains the bore polygon, inside the block outline
    base = len(vertices)
    square = np.array([(-h, -h, -depth), (h, -h, -depth), (h, h, -depth), (-h, h, -depth)])
    vertices = np.vstack([vertices, square])
    faces = np.vstack([faces, [(base, base + 1, base + 2), (base, base + 2, base + 3)]])  # up
    return np.round(vertices, OBJ_DECIMALS) + 0.0, faces


def square_centred_floor(vertices: np.ndarray, faces: np.ndarray, pole: int,
                         ring: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """The same flat floor, triangulated around a central square instead of a fan.

    ``revolve_profile`` closes a flat end with a fan of N triangles meeting at the axis. A
    compliant part resting on it (the released peg on the bore floor) overlaps all N of them
    near the axis, and the hydroelastic contact surface is clipped into a polygon for every
    (tetrahedron, triangle) pair: 283 contact faces for the resting peg, against about 100
    while it is carried. Here the middle of the floor is one square of two triangles (corners at
    45, 135, 225 and 315 degrees, at 95 % of the ring's inscribed radius), joined to the ring
    by one triangle per ring edge and one per square edge: the same surface (same plane, same
    outline), so the same contact physics, with far fewer faces. ``pole`` is the fan's centre
    vertex (dropped), ``ring`` the N vertices of the floor's outline in order of angle starting
    at angle 0 (N a multiple of 4). Returns (vertices, faces) without the pole."""
    ring = list(ring)
    n = len(ring)
    assert n % 4 == 0
    z = float(vertices[pole, 2])
    keep = ~np.any(faces == pole, axis=1)
    r_in = float(np.min(np.hypot(vertices[ring, 0], vertices[ring, 1]))) * math.cos(math.pi / n)
    # Reuse the pole's index for corner 0, append the other three corners.
    h = 0.95 * r_in
    corners = [pole] + [len(vertices) + i for i in range(3)]
    new_vertices = [(h * math.cos(math.pi / 4 + m * math.pi / 2),
                     h * math.sin(math.pi / 4 + m * math.pi / 2), z) for m in range(4)]
    vertices = vertices.copy()
    vertices[pole] = new_vertices[0]
    vertices = np.vstack([vertices, np.array(new_vertices[1:])])
    # Orientation: the fan's first face gives the floor's winding.
    fan = faces[~keep][0]
    sign = np.sign(np.cross(vertices[fan[1]] - vertices[fan[0]],
                            vertices[fan[2]] - vertices[fan[0]])[2])
    tri = []
    q = n // 4
    for m in range(4):
        c = corners[m]
        for j in range(m * q, (m + 1) * q):  # ring edges of corner m's quarter
            tri.append((ring[j], ring[(j + 1) % n], c))
        tri.append((corners[m - 1], ring[m * q], c))  # the square edge facing ring vertex m q
    tri += [(corners[0], corners[1], corners[2]), (corners[0], corners[2], corners[3])]
    out = []
    for a, b, c in tri:
        nz = np.cross(vertices[b] - vertices[a], vertices[c] - vertices[a])[2]
        out.append((a, b, c) if np.sign(nz) == sign else (a, c, b))
    faces = np.vstack([faces[keep], np.array(out, dtype=int)])
    return np.round(vertices, OBJ_DECIMALS) + 0.0, faces


def obj_text(vertices: np.ndarray, faces: np.ndarray, comment: Sequence[str]) -> str:
    """OBJ text with fixed number formatting (deterministic)."""
    lines = [f"# {HEADER}"] + [f"# {c}" for c in comment]
    lines += [f"v {x:.{OBJ_DECIMALS}f} {y:.{OBJ_DECIMALS}f} {z:.{OBJ_DECIMALS}f}"
              for x, y, z in vertices]
    # One normal per face (flat shading): Drake's renderers refuse OBJ files without normals.
    v = np.asarray(vertices)[np.asarray(faces)]
    normals = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    lines += [f"vn {x:.6f} {y:.6f} {z:.6f}" for x, y, z in np.round(normals, 6) + 0.0]
    lines += [f"f {a + 1}//{i + 1} {b + 1}//{i + 1} {c + 1}//{i + 1}"
              for i, (a, b, c) in enumerate(faces)]
    return "\n".join(lines) + "\n"


def cuboid_hole_boxes() -> list[tuple[str, tuple[float, float, float], float,
                                      tuple[float, float, float]]]:
    """Rigid boxes of the square-hole block (4 walls + floor, no overlaps)."""
    d = PART_DIMENSIONS
    sx, sy, sz = d["hole_block_size"]
    h, depth = 0.5 * d["cuboid_hole_side"], d["hole_depth"]
    wx = 0.5 * sx - h                          # thickness of the x walls
    wy = 0.5 * sy - h
    return [
        ("wall_px", (h + 0.5 * wx, 0.0, -0.5 * depth), 0.0, (wx, sy, depth)),
        ("wall_nx", (-h - 0.5 * wx, 0.0, -0.5 * depth), 0.0, (wx, sy, depth)),
        ("wall_py", (0.0, h + 0.5 * wy, -0.5 * depth), 0.0, (2 * h, wy, depth)),
        ("wall_ny", (0.0, -h - 0.5 * wy, -0.5 * depth), 0.0, (2 * h, wy, depth)),
        ("floor", (0.0, 0.0, -0.5 * (sz + depth)), 0.0, (sx, sy, sz - depth)),
    ]


# ---------------------------------------------------------------------------------------
# Text writers (fixed number formatting so the output is byte-for-byte deterministic).
# ---------------------------------------------------------------------------------------
def _f(x: float) -> str:
    x = float(x)
    if abs(x) < 1e-12:
        return "0"
    return f"{x:.12g}"


def _v(values: Sequence[float]) -> str:
    return " ".join(_f(x) for x in values)


HEADER = "Generated by `python -m dipcom_drake.assets`; edit dipcom_drake/assets.py, not this file."


def _urdf_inertial(mass: float, com: Sequence[float], inertia: np.ndarray, indent: str) -> str:
    I = inertia
    return (f'{indent}<inertial>\n'
            f'{indent}  <origin xyz="{_v(com)}" rpy="0 0 0"/>\n'
            f'{indent}  <mass value="{_f(mass)}"/>\n'
            f'{indent}  <inertia ixx="{_f(I[0, 0])}" ixy="{_f(I[0, 1])}" ixz="{_f(I[0, 2])}" '
            f'iyy="{_f(I[1, 1])}" iyz="{_f(I[1, 2])}" izz="{_f(I[2, 2])}"/>\n'
            f'{indent}</inertial>\n')


_AXIS_RPY = {"x": (0.0, math.pi / 2, 0.0), "y": (math.pi / 2, 0.0, 0.0), "z": (0.0, 0.0, 0.0)}


def _urdf_visual(name: str, geometry: str, xyz: Sequence[float], rgba: Sequence[float],
                 rpy: Sequence[float] = (0.0, 0.0, 0.0), indent: str = "    ") -> str:
    return (f'{indent}<visual name="{name}">\n'
            f'{indent}  <origin xyz="{_v(xyz)}" rpy="{_v(rpy)}"/>\n'
            f'{indent}  <geometry>{geometry}</geometry>\n'
            f'{indent}  <material name="{name}_color"><color rgba="{_v(rgba)}"/></material>\n'
            f'{indent}</visual>\n')


def _cyl(radius: float, length: float) -> str:
    return f'<cylinder radius="{_f(radius)}" length="{_f(length)}"/>'


def _box(size: Sequence[float]) -> str:
    return f'<box size="{_v(size)}"/>'


def _ur5e_visuals(link: str) -> str:
    """Cylinders roughly following the UR5e links, in each link frame (z = joint axis)."""
    d4, d5, d6 = UR5E_DH_D[3], UR5E_DH_D[4], UR5E_DH_D[5]
    a2, a3 = UR5E_DH_A[1], UR5E_DH_A[2]
    z_up, x_arm = (0.0, 0.0, 0.0), _AXIS_RPY["x"]
    y_ax = _AXIS_RPY["y"]
    vis = {
        "base_link": [
            ("base", _cyl(0.075, 0.05), (0, 0, 0.025), DARK_GREY, z_up),
            ("base_ring", _cyl(0.065, 0.01), (0, 0, 0.055), UR_BLUE, z_up)],
        "shoulder_link": [
            ("shoulder_body", _cyl(0.06, 0.10), (0, 0, 0.11), UR_GREY, z_up),
            ("shoulder_cap", _cyl(0.062, 0.13), (0, -0.005, 0.1625), UR_BLUE, y_ax)],
        "upper_arm_link": [
            ("shoulder_joint", _cyl(0.06, 0.12), (0, 0, 0.125), UR_GREY, z_up),
            ("upper_tube", _cyl(0.045, -a2), (0.5 * a2, 0, 0.135), UR_GREY, x_arm),
            ("elbow_cap", _cyl(0.05, 0.11), (a2, 0, 0.13), UR_BLUE, z_up)],
        "forearm_link": [
            ("elbow_joint", _cyl(0.05, 0.10), (0, 0, 0.03), UR_GREY, z_up),
            ("fore_tube", _cyl(0.038, -a3), (0.5 * a3, 0, 0.02), UR_GREY, x_arm)],
        "wrist_1_link": [
            ("wrist_1_body", _cyl(0.045, d4 + 0.005), (0, 0, 0.5 * (d4 - 0.005)), UR_GREY, z_up),
            ("wrist_1_cap", _cyl(0.046, 0.10), (0, -0.01, d4), UR_BLUE, y_ax)],
        "wrist_2_link": [
            ("wrist_2_body", _cyl(0.045, d5 - 0.02), (0, 0, 0.5 * (d5 + 0.02)), UR_GREY, z_up),
            ("wrist_2_cap", _cyl(0.046, 0.10), (0, -0.005, d5), UR_BLUE, y_ax)],
        "wrist_3_link": [
            ("wrist_3_body", _cyl(0.0375, d6 - 0.05), (0, 0, 0.5 * (d6 + 0.03)), UR_GREY, z_up),
            ("flange", _cyl(0.0315, 0.01), (0, 0, d6 - 0.005), DARK_GREY, z_up)],
    }[link]
    return "".join(_urdf_visual(n, g, xyz, c, rpy) for n, g, xyz, c, rpy in vis)


def ur5e_link_inertial(i: int) -> tuple[float, np.ndarray, np.ndarray]:
    """(mass, com, inertia) of moving link i (0-based) in its URDF link frame."""
    link = UR5E_MOVING_LINKS[i]
    mass = UR5E_LINK_MASSES[link]
    R = rot_x(UR5E_DH_ALPHA[i])
    com = np.array([UR5E_DH_A[i], 0.0, UR5E_DH_D[i]]) + R @ np.array(UR5E_COM_DH[i])
    axis, radius, length = UR5E_INERTIA_CYLINDERS[i]
    return mass, com, cylinder_inertia(mass, radius, length, axis)


def ur5e_urdf() -> str:
    origins = ur5e_joint_origins()
    out = [f'<?xml version="1.0"?>\n<!-- {HEADER} -->\n'
           '<!-- UR5e from Universal Robots\' published standard DH parameters.\n'
           '     Each link frame is DH frame i-1 rotated by q_i about z: joint i+1 (and the\n'
           '     fixed tool0 joint) sits at Tz(d_i) Tx(a_i) Rx(alpha_i) of link i, so the pose\n'
           '     of tool0 equals the DH forward kinematics exactly. Masses and centres of mass\n'
           '     are UR\'s published values (centres of mass moved from DH frame i into the\n'
           '     link frame); inertias are solid cylinders of roughly the link size.\n'
           '     No collision geometry on the arm: the tasks never touch the arm links, and\n'
           '     leaving them out keeps contact cheap. Actuators carry reflected rotor inertia\n'
           '     (rotor_inertia * gear_ratio^2), which keeps the wrist stable under a 1 kHz\n'
           '     Cartesian impedance controller; effort limits clamp actuation. -->\n'
           '<robot name="ur5e" xmlns:drake="http://drake.mit.edu">\n']
    out.append('  <link name="base_link">\n')
    out.append(_urdf_inertial(UR5E_LINK_MASSES["base_link"], (0.0, 0.0, 0.025),
                              cylinder_inertia(UR5E_LINK_MASSES["base_link"], 0.075, 0.05),
                              "    "))
    out.append(_ur5e_visuals("base_link"))
    out.append('  </link>\n')
    parents = ("base_link",) + UR5E_MOVING_LINKS
    for i, link in enumerate(UR5E_MOVING_LINKS):
        mass, com, inertia = ur5e_link_inertial(i)
        out.append(f'  <link name="{link}">\n')
        out.append(_urdf_inertial(mass, com, inertia, "    "))
        out.append(_ur5e_visuals(link))
        out.append('  </link>\n')
        xyz, rpy = origins[i]
        lim = UR5E_POSITION_LIMITS[i]
        out.append(
            f'  <joint name="{UR5E_JOINT_NAMES[i]}" type="revolute">\n'
            f'    <parent link="{parents[i]}"/>\n'
            f'    <child link="{link}"/>\n'
            f'    <origin xyz="{_v(xyz)}" rpy="{_v(rpy)}"/>\n'
            f'    <axis xyz="0 0 1"/>\n'
            f'    <limit lower="{_f(-lim)}" upper="{_f(lim)}" effort="{_f(UR5E_EFFORT_LIMITS[i])}" '
            f'velocity="{_f(UR5E_VELOCITY_LIMIT)}"/>\n'
            f'    <dynamics damping="{_f(UR5E_JOINT_DAMPING[i])}" friction="0"/>\n'
            f'  </joint>\n')
    xyz, rpy = origins[6]
    out.append('  <!-- UR flange frame: z out of the flange (massless). -->\n'
               '  <link name="tool0"/>\n'
               '  <joint name="wrist_3_link_tool0_fixed_joint" type="fixed">\n'
               '    <parent link="wrist_3_link"/>\n'
               '    <child link="tool0"/>\n'
               f'    <origin xyz="{_v(xyz)}" rpy="{_v(rpy)}"/>\n'
               '  </joint>\n')
    for i, joint in enumerate(UR5E_JOINT_NAMES):
        rotor = UR5E_REFLECTED_INERTIA[i] / UR5E_GEAR_RATIO**2
        motor = joint.replace("_joint", "_motor")
        out.append(
            f'  <transmission name="{joint.replace("_joint", "_trans")}">\n'
            '    <type>transmission_interface/SimpleTransmission</type>\n'
            f'    <joint name="{joint}">\n'
            '      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>\n'
            '    </joint>\n'
            f'    <actuator name="{motor}">\n'
            '      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>\n'
            '      <mechanicalReduction>1</mechanicalReduction>\n'
            f'      <drake:rotor_inertia value="{_f(rotor)}"/>\n'
            f'      <drake:gear_ratio value="{_f(UR5E_GEAR_RATIO)}"/>\n'
            '    </actuator>\n'
            '  </transmission>\n')
    out.append('</robot>\n')
    return "".join(out)


def _urdf_proximity(material: str, indent: str) -> str:
    mu, dissipation, modulus, hint = MATERIALS[material]
    lines = [f"{indent}<drake:proximity_properties>"]
    if modulus is None:
        lines.append(f"{indent}  <drake:rigid_hydroelastic/>")
    else:
        lines.append(f"{indent}  <drake:compliant_hydroelastic/>")
        lines.append(f'{indent}  <drake:hydroelastic_modulus value="{_f(modulus)}"/>')
    if hint is not None:
        lines.append(f'{indent}  <drake:mesh_resolution_hint value="{_f(hint)}"/>')
    lines.append(f'{indent}  <drake:hunt_crossley_dissipation value="{_f(dissipation)}"/>')
    lines.append(f'{indent}  <drake:mu_dynamic value="{_f(mu)}"/>')
    lines.append(f'{indent}  <drake:mu_static value="{_f(mu)}"/>')
    lines.append(f"{indent}</drake:proximity_properties>\n")
    return "\n".join(lines)


def gripper_urdf() -> str:
    d = PART_DIMENSIONS
    tcp_z = d["gripper_tcp_offset"]
    px, py, pz = d["gripper_pad_size"]
    stroke, effort = d["gripper_finger_stroke"], d["gripper_finger_effort"]
    m_base, m_finger = d["gripper_base_mass"], d["gripper_finger_mass"]
    out = [f'<?xml version="1.0"?>\n<!-- {HEADER} -->\n'
           '<!-- Parallel-jaw gripper like a Robotiq 2F-85, with the wrist F/T sensor housing\n'
           '     in gripper_base. gripper_base frame: the flange mounting face, z out of the\n'
           '     flange, the same axes as UR tool0 (weld tool0 to gripper_base with the\n'
           '     identity). The fingers slide on prismatic joints along +y (left) and -y\n'
           '     (right); each joint position is the distance of that pad\'s inner face from\n'
           '     the centre plane y = 0, from 0 (closed) to 0.0425 m.\n'
           '     WIDTH CONVENTION: opening width = left_finger_joint + right_finger_joint\n'
           '     positions (0 to 85 mm), the gap between the two pads.\n'
           '     The tcp frame is the centre between the pads. Only the finger pads have\n'
           '     collision geometry (compliant hydroelastic boxes). The finger joints are\n'
           '     actuated (effort limit 40 N) for the plant\'s built-in PD control. -->\n'
           '<robot name="parallel_gripper" xmlns:drake="http://drake.mit.edu">\n'
           '  <link name="gripper_base">\n']
    out.append(_urdf_inertial(m_base, (0.0, 0.0, 0.06), cylinder_inertia(m_base, 0.045, 0.11),
                              "    "))
    out.append(_urdf_visual("ft_sensor", _cyl(0.0375, 0.035), (0, 0, 0.0175), DARK_GREY))
    out.append(_urdf_visual("coupling", _cyl(0.033, 0.01), (0, 0, 0.04), BLACK))
    out.append(_urdf_visual("housing", _box((0.065, 0.09, 0.06)), (0, 0, 0.075), DARK_GREY))
    out.append(_urdf_visual("rail", _box((0.03, 0.13, 0.012)), (0, 0, 0.111), BLACK))
    out.append('  </link>\n')
    bar = (0.02, 0.008, 0.06)                  # finger bar behind the pad
    for side, sign in (("left", 1.0), ("right", -1.0)):
        pad_xyz = (0.0, sign * 0.5 * py, tcp_z)
        bar_xyz = (0.0, sign * (py + 0.5 * bar[1]), tcp_z + 0.0125 - 0.5 * bar[2])
        com = (0.0, sign * (py + 0.5 * bar[1]) * 0.8, tcp_z - 0.01)
        out.append(f'  <link name="{side}_finger">\n')
        out.append(_urdf_inertial(m_finger, com, box_inertia(m_finger, (0.022, 0.016, 0.06)),
                                  "    "))
        out.append(_urdf_visual(f"{side}_finger_bar", _box(bar), bar_xyz, DARK_GREY))
        out.append(_urdf_visual(f"{side}_pad", _box((px, py, pz)), pad_xyz, BLACK))
        out.append(f'    <collision name="{side}_pad_collision">\n'
                   f'      <origin xyz="{_v(pad_xyz)}" rpy="0 0 0"/>\n'
                   f'      <geometry>{_box((px, py, pz))}</geometry>\n')
        out.append(_urdf_proximity("finger_pad", "      "))
        out.append('    </collision>\n  </link>\n')
        out.append(
            f'  <joint name="{side}_finger_joint" type="prismatic">\n'
            '    <parent link="gripper_base"/>\n'
            f'    <child link="{side}_finger"/>\n'
            '    <origin xyz="0 0 0" rpy="0 0 0"/>\n'
            f'    <axis xyz="0 {_f(sign)} 0"/>\n'
            f'    <limit lower="0" upper="{_f(stroke)}" effort="{_f(effort)}" '
            f'velocity="{_f(d["gripper_finger_velocity"])}"/>\n'
            '  </joint>\n')
    out.append('  <!-- Tool centre point: between the finger pads (massless). -->\n'
               '  <link name="tcp"/>\n'
               '  <joint name="tcp_joint" type="fixed">\n'
               '    <parent link="gripper_base"/>\n'
               '    <child link="tcp"/>\n'
               f'    <origin xyz="0 0 {_f(tcp_z)}" rpy="0 0 0"/>\n'
               '  </joint>\n')
    for side in ("left", "right"):
        out.append(
            f'  <transmission name="{side}_finger_trans">\n'
            '    <type>transmission_interface/SimpleTransmission</type>\n'
            f'    <joint name="{side}_finger_joint">\n'
            '      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>\n'
            '    </joint>\n'
            f'    <actuator name="{side}_finger_motor">\n'
            '      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>\n'
            '      <mechanicalReduction>1</mechanicalReduction>\n'
            '    </actuator>\n'
            '  </transmission>\n')
    out.append('</robot>\n')
    return "".join(out)


# --- SDF -------------------------------------------------------------------------------
def _sdf_pose(xyz: Sequence[float], rpy: Sequence[float] = (0.0, 0.0, 0.0)) -> str:
    return f"<pose>{_v(xyz)} {_v(rpy)}</pose>"


def _sdf_inertial(mass: float, com: Sequence[float], I: np.ndarray) -> str:
    return ("      <inertial>\n"
            f"        {_sdf_pose(com)}\n"
            f"        <mass>{_f(mass)}</mass>\n"
            f"        <inertia><ixx>{_f(I[0, 0])}</ixx><ixy>{_f(I[0, 1])}</ixy>"
            f"<ixz>{_f(I[0, 2])}</ixz><iyy>{_f(I[1, 1])}</iyy><iyz>{_f(I[1, 2])}</iyz>"
            f"<izz>{_f(I[2, 2])}</izz></inertia>\n"
            "      </inertial>\n")


def _sdf_proximity(material: str) -> str:
    mu, dissipation, modulus, hint = MATERIALS[material]
    lines = ["        <drake:proximity_properties>"]
    if modulus is None:
        lines.append("          <drake:rigid_hydroelastic/>")
    else:
        lines.append("          <drake:compliant_hydroelastic/>")
        lines.append(f"          <drake:hydroelastic_modulus>{_f(modulus)}"
                     "</drake:hydroelastic_modulus>")
    if hint is not None:
        lines.append(f"          <drake:mesh_resolution_hint>{_f(hint)}"
                     "</drake:mesh_resolution_hint>")
    lines.append(f"          <drake:hunt_crossley_dissipation>{_f(dissipation)}"
                 "</drake:hunt_crossley_dissipation>")
    lines.append(f"          <drake:mu_dynamic>{_f(mu)}</drake:mu_dynamic>")
    lines.append(f"          <drake:mu_static>{_f(mu)}</drake:mu_static>")
    lines.append("        </drake:proximity_properties>\n")
    return "\n".join(lines)


def _sdf_geometry(shape: str, params) -> str:
    if shape == "box":
        return f"<box><size>{_v(params)}</size></box>"
    if shape == "cylinder":
        return f"<cylinder><radius>{_f(params[0])}</radius><length>{_f(params[1])}</length></cylinder>"
    if shape == "capsule":
        return f"<capsule><radius>{_f(params[0])}</radius><length>{_f(params[1])}</length></capsule>"
    if shape == "mesh":
        return f"<mesh><uri>{params}</uri></mesh>"
    raise ValueError(shape)


def _sdf_visual(name: str, shape: str, params, xyz, rgba, rpy=(0.0, 0.0, 0.0)) -> str:
    return (f'      <visual name="{name}">\n'
            f"        {_sdf_pose(xyz, rpy)}\n"
            f"        <geometry>{_sdf_geometry(shape, params)}</geometry>\n"
            f"        <material><diffuse>{_v(rgba)}</diffuse></material>\n"
            "      </visual>\n")


def _sdf_collision(name: str, shape: str, params, xyz, material: str,
                   rpy=(0.0, 0.0, 0.0)) -> str:
    return (f'      <collision name="{name}">\n'
            f"        {_sdf_pose(xyz, rpy)}\n"
            f"        <geometry>{_sdf_geometry(shape, params)}</geometry>\n"
            + _sdf_proximity(material) +
            "      </collision>\n")


def _sdf_model(name: str, comment: str, body: str) -> str:
    return (f'<?xml version="1.0"?>\n<!-- {HEADER} -->\n<!-- {comment} -->\n'
            '<sdf version="1.9" xmlns:drake="http://drake.mit.edu">\n'
            f'  <model name="{name}">\n'
            f'    <link name="{name}">\n'
            f"{body}"
            "    </link>\n"
            "  </model>\n"
            "</sdf>\n")


def table_sdf() -> str:
    d = PART_DIMENSIONS
    sx, sy, sz = d["table_size"]
    mass = d["table_mass"]
    top_xyz = (0.0, 0.0, -0.5 * sz)
    body = _sdf_inertial(mass, top_xyz, box_inertia(mass, (sx, sy, sz)))
    body += _sdf_visual("top_visual", "box", (sx, sy, sz), top_xyz, (0.78, 0.70, 0.58, 1.0))
    leg = d["table_height"] - sz
    for i, (lx, ly) in enumerate(((1, 1), (1, -1), (-1, 1), (-1, -1))):
        body += _sdf_visual(f"leg_{i}", "box", (0.05, 0.05, leg),
                            (lx * (0.5 * sx - 0.05), ly * (0.5 * sy - 0.05), -sz - 0.5 * leg),
                            (0.35, 0.35, 0.37, 1.0))
    body += _sdf_collision("top_collision", "box", (sx, sy, sz), top_xyz, "table")
    return _sdf_model("table_top", "Table top: top surface is z = 0 of the model frame, "
                      "rigid hydroelastic. Weld table_top to the world. Legs are visual only.",
                      body)


def mortar_obj() -> str:
    return obj_text(*mortar_mesh(), [
        "Mortar: watertight triangle mesh (each edge in exactly two faces), outward",
        "normals, model frame origin at the bottom of the base, z up. Units: m."])


def round_hole_block_obj() -> str:
    return obj_text(*round_hole_block_mesh(), [
        "Round-hole block: watertight triangle mesh, outward normals, origin at the centre",
        "of the hole opening (top face), z out of the hole. Units: m."])


def round_hole_block_collision_obj() -> str:
    return obj_text(*round_hole_block_collision_mesh(), [
        "Round-hole block, collision surface only (NOT watertight): the visual mesh with the",
        "bore floor as one square of two triangles reaching under the walls (see",
        "dipcom_drake.assets.round_hole_block_collision_mesh). Units: m."])


def mortar_sdf() -> str:
    d = PART_DIMENSIONS
    vertices, faces = mortar_mesh()
    mass, com, inertia = mesh_mass_properties(vertices, faces, d["mortar_density"])
    mesh = Path(MESH_FILES["mortar_bowl"]).name
    body = _sdf_inertial(mass, com, inertia)
    body += _sdf_visual("visual", "mesh", mesh, (0, 0, 0), (0.93, 0.92, 0.88, 1.0))
    body += _sdf_collision("collision", "mesh", mesh, (0, 0, 0), "ceramic")
    return _sdf_model(
        "mortar",
        "Ceramic mortar: rigid hydroelastic watertight OBJ (hemispherical bowl of radius "
        f"{_f(d['mortar_inner_radius'])} m, inner floor at z = {_f(d['mortar_inner_floor_height'])}"
        f" m, rim at z = {_f(d['mortar_rim_height'])} m). Origin at the bottom of the base, z up. "
        "Weld it to the table: a rigid mortar on the rigid table is a rigid-rigid pair "
        "(point contact on the convex hull).", body)


def pestle_sdf() -> str:
    d = PART_DIMENSIONS
    r, length, mass = d["pestle_radius"], d["pestle_length"], d["pestle_mass"]
    cyl = length - 2 * r
    centre = (0.0, 0.0, 0.5 * length)
    body = _sdf_inertial(mass, centre, capsule_inertia(mass, r, cyl))
    body += _sdf_visual("visual", "capsule", (r, cyl), centre, (0.86, 0.84, 0.78, 1.0))
    body += _sdf_collision("collision", "capsule", (r, cyl), centre, "pestle")
    return _sdf_model(
        "pestle",
        f"Ceramic pestle: capsule of radius {_f(r)} m, {_f(length)} m long, compliant "
        "hydroelastic (stiff). Origin at the grinding tip, z along the pestle from tip to "
        f"handle. Suggested grasp: tcp on the axis at z = {_f(d['pestle_grasp_height'])} m.",
        body)


def eraser_sdf() -> str:
    d = PART_DIMENSIONS
    size, mass = d["eraser_size"], d["eraser_mass"]
    centre = (0.0, 0.0, 0.5 * size[2])
    body = _sdf_inertial(mass, centre, box_inertia(mass, size))
    body += _sdf_visual("visual", "box", size, centre, (0.92, 0.45, 0.50, 1.0))
    body += _sdf_collision("collision", "box", size, centre, "eraser")
    return _sdf_model(
        "eraser",
        "Rubber eraser box, compliant hydroelastic. Origin at the centre of the rubbing face, "
        "z into the eraser. Grasp across y (20 mm) with the tcp at z = "
        f"{_f(d['eraser_grasp_height'])} m so the pad lower edges clear the paper by 2 mm.",
        body)


def notepad_sdf() -> str:
    d = PART_DIMENSIONS
    size, mass = d["notepad_size"], d["notepad_mass"]
    centre = (0.0, 0.0, 0.5 * size[2])
    body = _sdf_inertial(mass, centre, box_inertia(mass, size))
    body += _sdf_visual("visual", "box", size, centre, (0.96, 0.96, 0.92, 1.0))
    body += _sdf_collision("collision", "box", size, centre, "notepad")
    return _sdf_model(
        "notepad",
        "Paper notepad, compliant hydroelastic. Origin at the centre of its bottom face, "
        f"z up; top surface at z = {_f(d['notepad_top_height'])} m.", body)


def round_peg_sdf() -> str:
    d = PART_DIMENSIONS
    r, length, mass = d["round_peg_radius"], d["peg_length"], d["peg_mass"]
    centre = (0.0, 0.0, 0.5 * length)
    body = _sdf_inertial(mass, centre, cylinder_inertia(mass, r, length))
    body += _sdf_visual("visual", "cylinder", (r, length), centre, (0.80, 0.55, 0.20, 1.0))
    body += _sdf_collision("collision", "cylinder", (r, length), centre, "peg")
    return _sdf_model(
        "round_peg",
        f"Round peg: cylinder radius {_f(r)} m, length {_f(length)} m, compliant hydroelastic. "
        "Origin at the centre of the insertion end, z along the axis toward the other end. "
        f"Suggested grasp: tcp on the axis at z = {_f(d['peg_grasp_height'])} m.", body)


def cuboid_peg_sdf() -> str:
    d = PART_DIMENSIONS
    s, length, mass = d["cuboid_peg_side"], d["peg_length"], d["peg_mass"]
    size = (s, s, length)
    centre = (0.0, 0.0, 0.5 * length)
    body = _sdf_inertial(mass, centre, box_inertia(mass, size))
    body += _sdf_visual("visual", "box", size, centre, (0.20, 0.55, 0.80, 1.0))
    body += _sdf_collision("collision", "box", size, centre, "peg")
    return _sdf_model(
        "cuboid_peg",
        f"Square peg: {_f(s)} x {_f(s)} m section, length {_f(length)} m, compliant "
        "hydroelastic. Origin at the centre of the insertion end, z along the axis. "
        f"Suggested grasp: tcp on the axis at z = {_f(d['peg_grasp_height'])} m.", body)


def _hole_block_sdf(name: str, boxes, comment: str) -> str:
    d = PART_DIMENSIONS
    size, mass = d["hole_block_size"], d["hole_block_mass"]
    centre = (0.0, 0.0, -0.5 * size[2])
    body = _sdf_inertial(mass, centre, box_inertia(mass, size))
    colour = (0.70, 0.72, 0.75, 1.0)
    for box_name, xyz, yaw, box_size in boxes:
        body += _sdf_visual(f"{box_name}_visual", "box", box_size, xyz, colour, (0, 0, yaw))
    for box_name, xyz, yaw, box_size in boxes:
        body += _sdf_collision(box_name, "box", box_size, xyz, "hole_block", (0, 0, yaw))
    return _sdf_model(name, comment, body)


def round_hole_block_sdf() -> str:
    d = PART_DIMENSIONS
    vertices, faces = round_hole_block_mesh()
    volume = mesh_signed_volume(vertices, faces)
    mass, com, inertia = mesh_mass_properties(vertices, faces, d["hole_block_mass"] / volume)
    mesh = Path(MESH_FILES["round_hole_block"]).name
    collision_mesh = Path(COLLISION_MESH_FILES["round_hole_block"]).name
    body = _sdf_inertial(mass, com, inertia)
    body += _sdf_visual("visual", "mesh", mesh, (0, 0, 0), (0.70, 0.72, 0.75, 1.0))
    body += _sdf_collision("collision", "mesh", collision_mesh, (0, 0, 0), "hole_block")
    return _sdf_model(
        "round_hole_block",
        f"Round-hole block {_v(d['hole_block_size'])} m, rigid hydroelastic OBJ (visual and mass: "
        f"the watertight mesh; collision: the same surface with the floor as one square). The "
        f"bore is a regular {d['round_hole_polygon_sides']}-gon with INSCRIBED radius "
        f"{_f(d['round_hole_radius'])} m (1 mm radial clearance to the 10 mm peg), depth "
        f"{_f(d['hole_depth'])} m, flat floor, no chamfer (a compliant peg with 1 mm clearance "
        "needs none). Origin at the centre of the opening, z out of the hole. Grasp the 60 mm "
        "sides.", body)


def cuboid_hole_block_sdf() -> str:
    d = PART_DIMENSIONS
    return _hole_block_sdf(
        "cuboid_hole_block", cuboid_hole_boxes(),
        f"Square-hole block {_v(d['hole_block_size'])} m, rigid hydroelastic: 4 wall boxes and "
        f"a floor box (no overlaps), hole {_f(d['cuboid_hole_side'])} m square, depth "
        f"{_f(d['hole_depth'])} m, no chamfer. Origin at the centre of the opening, z out of "
        "the hole. Grasp the 60 mm sides.")


PACKAGE_XML = f"""<?xml version="1.0"?>
<!-- {HEADER} -->
<package format="2">
  <name>dipcom_models</name>
  <version>0.1.0</version>
  <description>Robot and object models of the dipcom_drake two-arm UR5e cell.</description>
  <maintainer email="dipcom@example.com">dipcom</maintainer>
  <license>BSD-3-Clause</license>
</package>
"""


def generate_all() -> dict[str, str]:
    """Every generated file: path relative to models/ -> text."""
    return {
        "package.xml": PACKAGE_XML,
        MODEL_FILES["ur5e"]: ur5e_urdf(),
        MODEL_FILES["gripper"]: gripper_urdf(),
        MODEL_FILES["table"]: table_sdf(),
        MESH_FILES["mortar_bowl"]: mortar_obj(),
        MESH_FILES["round_hole_block"]: round_hole_block_obj(),
        COLLISION_MESH_FILES["round_hole_block"]: round_hole_block_collision_obj(),
        MODEL_FILES["mortar"]: mortar_sdf(),
        MODEL_FILES["pestle"]: pestle_sdf(),
        MODEL_FILES["eraser"]: eraser_sdf(),
        MODEL_FILES["notepad"]: notepad_sdf(),
        MODEL_FILES["round_peg"]: round_peg_sdf(),
        MODEL_FILES["round_hole_block"]: round_hole_block_sdf(),
        MODEL_FILES["cuboid_peg"]: cuboid_peg_sdf(),
        MODEL_FILES["cuboid_hole_block"]: cuboid_hole_block_sdf(),
    }


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m dipcom_drake.assets",
        description="(Re)write the generated robot and object models, deterministically.")
    parser.add_argument("--out", type=Path, default=MODELS_DIR,
                        help="output folder (default: the repository's models/)")
    args = parser.parse_args(argv)
    for rel, text in generate_all().items():
        path = args.out / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "w", encoding="utf-8", newline="\n") as f:
            f.write(text)
    print(f"wrote {len(generate_all())} files under {args.out}")


if __name__ == "__main__":
    main()

"""Contact samples between two sets of geometries, and their footprint on a planar cell grid.

The task-state systems (:mod:`dipcom_drake.tasks.powder`, :mod:`dipcom_drake.tasks.pencil`) turn
the plant's ``ContactResults`` into local pressure and sliding speed, then into what happens to
the powder or the graphite in each cell of a grid. Two steps:

``contact_patches(contact_results, inspector, ids_a, ids_b, plant, kinematics)``
    One sample per face of every hydroelastic contact surface between a geometry of set A (the
    tool: pestle, eraser) and one of set B (mortar, notepad), plus one per point contact:

    ============== ======= ====================================================================
    field          shape   meaning
    ============== ======= ====================================================================
    centroid_W     (N, 3)  face centroid in the world [m]
    pressure       (N,)    hydroelastic pressure at the centroid [Pa] (point contact: normal
                           force / ``point_contact_area``)
    area           (N,)    face area [m^2]
    normal_W       (N, 3)  unit normal pointing from B into A
    slip_velocity_W (N, 3) velocity of A relative to B at the centroid, tangential part [m/s]
    slip_speed     (N,)    its norm [m/s]
    normal_force   float   sum of pressure * area [N] (the pressure part of the normal force:
                           no Hunt-Crossley damping, no friction)
    force_on_a_W   (3,)    total contact force on A (Drake's F_Ac_W / contact_force) [N]
    ============== ======= ====================================================================

    plus each face cut into a fan of triangles (``triangles_W``, with the pressure at their
    corners) so that the patch can be rasterized exactly. Drake's contact surface is either a
    polygon mesh (the default for discrete SAP) or a triangle mesh
    (``contact_surface_representation="triangle"``); both are read. The pressure field is linear
    on each face, so the centroid pressure is the area mean of the corner values (equal to
    ``poly_e_MN().EvaluateCartesian(f, centroid)``; tests check it).

``sample_patches_on_grid(patches, grid, supersample)``
    Points of a regular lattice (``supersample`` x ``supersample`` per cell) of a planar grid
    that fall inside the projection of a contact face onto the grid plane, with the pressure and
    the slip speed interpolated at the 3-D point of the face above them. Averaging a law over
    the points of a cell gives the cell's area mean of that law, independent of how finely
    Drake meshed the contact surface.

Sliding speeds need the bodies' spatial velocities: pass the plant context, or the outputs of
``plant.get_body_spatial_velocities_output_port()`` and ``get_body_poses_output_port()``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np
from pydrake.math import RigidTransform
from pydrake.multibody.tree import BodyIndex
from pydrake.systems.framework import LeafSystem

# Area given to a point-contact sample [m^2] when nothing else is known (a 1 cm^2 disc).
DEFAULT_POINT_CONTACT_AREA = 1e-4
# More faces than this in one call are thinned out (every k-th face, areas scaled) [faces].
DEFAULT_MAX_FACES = 5000


@dataclass(frozen=True)
class ContactPatches:
    """Contact samples between geometry sets A and B; see the module docstring for fields."""

    centroid_W: np.ndarray
    pressure: np.ndarray
    area: np.ndarray
    normal_W: np.ndarray
    slip_velocity_W: np.ndarray
    slip_speed: np.ndarray
    # Relative angular velocity of A with respect to B [rad/s], per sample (N, 3): the slip at
    # a point x of a face is slip(c) + w_rel x (x - c), minus its normal part.
    relative_angular_velocity_W: np.ndarray
    # Velocity of A relative to B at the centroid, including the normal part (N, 3) [m/s].
    relative_velocity_W: np.ndarray
    # The faces as fans of triangles: corners (T, 3, 3) [m], pressure at the corners (T, 3) [Pa],
    # and the sample each triangle belongs to (T,).
    triangles_W: np.ndarray
    triangle_pressure: np.ndarray
    triangle_sample: np.ndarray
    normal_force: float
    force_on_a_W: np.ndarray

    @property
    def num_samples(self) -> int:
        return int(self.pressure.shape[0])

    @staticmethod
    def empty() -> "ContactPatches":
        z3 = np.zeros((0, 3))
        return ContactPatches(
            centroid_W=z3, pressure=np.zeros(0), area=np.zeros(0), normal_W=z3,
            slip_velocity_W=z3, slip_speed=np.zeros(0), relative_angular_velocity_W=z3,
            relative_velocity_W=z3, triangles_W=np.zeros((0, 3, 3)),
            triangle_pressure=np.zeros((0, 3)), triangle_sample=np.zeros(0, dtype=np.int64),
            normal_force=0.0, force_on_a_W=np.zeros(3))


def geometry_body_map(plant, geometry_ids: Iterable) -> dict:
    """{GeometryId: body index} for collision geometries of ``plant``, found without a
    SceneGraph inspector (for systems that map ids once at construction)."""
    wanted = set(geometry_ids)
    found = {}
    for i in range(plant.num_bodies()):
        body = plant.get_body(BodyIndex(i))
        for gid in plant.GetCollisionGeometriesForBody(body):
            if gid in wanted:
                found[gid] = i
    missing = wanted - set(found)
    if missing:
        raise ValueError(f"geometry_body_map: {len(missing)} ids are not collision geometries "
                         "of the plant")
    return found


def _body_lookup(plant, inspector_or_query_object):
    """A function GeometryId -> body index from an inspector, a QueryObject or a dict."""
    if isinstance(inspector_or_query_object, dict):
        return lambda gid: int(inspector_or_query_object[gid])
    inspector = inspector_or_query_object
    if hasattr(inspector, "inspector"):
        inspector = inspector.inspector()
    return lambda gid: int(plant.GetBodyFromFrameId(inspector.GetFrameId(gid)).index())


def _kinematics(plant, plant_context_or_body_velocities, body_poses):
    """(poses, velocities) lists indexed by BodyIndex, or (None, None) for 'no velocities'."""
    if plant_context_or_body_velocities is None:
        return None, None
    if hasattr(plant_context_or_body_velocities, "get_time"):  # a Context
        context = plant_context_or_body_velocities
        return (plant.get_body_poses_output_port().Eval(context),
                plant.get_body_spatial_velocities_output_port().Eval(context))
    if body_poses is None:
        raise ValueError("contact_patches: body spatial velocities need body_poses as well")
    return body_poses, plant_context_or_body_velocities


def _relative_motion(b_a: int, b_b: int, poses, velocities):
    """(v0, w): velocity of body A relative to body B at a point x is v0 + w x x (world)."""
    if velocities is None:
        return np.zeros(3), np.zeros(3)
    v0 = np.zeros(3)
    w = np.zeros(3)
    for sign, b in ((1.0, b_a), (-1.0, b_b)):
        V = velocities[b]
        w_b = np.asarray(V.rotational())
        v_b = np.asarray(V.translational())
        p_b = np.asarray(poses[b].translation())
        v0 += sign * (v_b - np.cross(w_b, p_b))
        w += sign * w_b
    return v0, w


def _polygon_faces(surface):
    """Vertices (V, 3), vertex pressures (V,), and the faces as a flat vertex-index list with
    per-face counts, for either representation of a ContactSurface."""
    if surface.is_triangle():
        mesh = surface.tri_mesh_W()
        field = surface.tri_e_MN()
        vertices = np.array(mesh.vertices(), dtype=float).reshape(-1, 3)
        tris = mesh.triangles()
        flat = np.array([[t.vertex(0), t.vertex(1), t.vertex(2)] for t in tris],
                        dtype=np.int64).reshape(-1)
        counts = np.full(len(tris), 3, dtype=np.int64)
    else:
        mesh = surface.poly_mesh_W()
        field = surface.poly_e_MN()
        nv = mesh.num_vertices()
        vertices = np.array([mesh.vertex(i) for i in range(nv)], dtype=float).reshape(-1, 3)
        data = np.asarray(mesh.face_data(), dtype=np.int64)
        counts = []
        keep = np.ones(data.shape[0], dtype=bool)
        i = 0
        while i < data.shape[0]:
            n = int(data[i])
            counts.append(n)
            keep[i] = False
            i += n + 1
        flat = data[keep]
        counts = np.asarray(counts, dtype=np.int64)
    pressures = np.array([field.EvaluateAtVertex(i) for i in range(vertices.shape[0])],
                         dtype=float)
    return vertices, pressures, flat, counts


def _fans(vertices, pressures, flat, counts):
    """Cut each convex face into triangles around its vertex mean. Returns per-face area,
    centroid, centroid pressure, unit normal (right-hand rule of the vertex order), and the fan
    triangles with corner pressures and their face index."""
    num_faces = counts.shape[0]
    face_of = np.repeat(np.arange(num_faces), counts)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    local = np.arange(flat.shape[0]) - np.repeat(starts, counts)
    nxt = flat[np.repeat(starts, counts) + (local + 1) % np.repeat(counts, counts)]
    P = vertices[flat]
    apex = np.zeros((num_faces, 3))
    np.add.at(apex, face_of, P)
    apex /= counts[:, None]
    apex_p = np.bincount(face_of, weights=pressures[flat], minlength=num_faces) / counts
    A = apex[face_of]
    B = P
    C = vertices[nxt]
    cross = np.cross(B - A, C - A)
    tri_area = 0.5 * np.linalg.norm(cross, axis=1)
    tri_p = np.stack([apex_p[face_of], pressures[flat], pressures[nxt]], axis=1)
    area = np.bincount(face_of, weights=tri_area, minlength=num_faces)
    safe = np.where(area > 0, area, 1.0)
    centroid = np.zeros((num_faces, 3))
    np.add.at(centroid, face_of, tri_area[:, None] * (A + B + C) / 3.0)
    centroid = np.where(area[:, None] > 0, centroid / safe[:, None], apex)
    centroid_p = np.bincount(face_of, weights=tri_area * tri_p.mean(axis=1),
                             minlength=num_faces)
    centroid_p = np.where(area > 0, centroid_p / safe, apex_p)
    normal = np.zeros((num_faces, 3))
    np.add.at(normal, face_of, cross)
    norm = np.linalg.norm(normal, axis=1)
    normal = normal / np.where(norm > 0, norm, 1.0)[:, None]
    triangles = np.stack([A, B, C], axis=1)
    return area, centroid, centroid_p, normal, triangles, tri_p, face_of


def contact_patches(contact_results, inspector_or_query_object,
                    geometry_ids_a: Iterable, geometry_ids_b: Iterable, plant,
                    plant_context_or_body_velocities=None, *,
                    body_poses: Sequence[RigidTransform] | None = None,
                    point_contact_area: float = DEFAULT_POINT_CONTACT_AREA,
                    max_faces: int = DEFAULT_MAX_FACES) -> ContactPatches:
    """Contact samples between geometries ``geometry_ids_a`` (A) and ``geometry_ids_b`` (B).

    ``inspector_or_query_object``: a SceneGraphInspector, a QueryObject, or a dict {GeometryId:
    body index} from :func:`geometry_body_map` (maps the geometries to their bodies).
    ``plant_context_or_body_velocities``: the plant's Context, or the list of SpatialVelocity
    (indexed by BodyIndex) from ``get_body_spatial_velocities_output_port()`` together with
    ``body_poses`` from ``get_body_poses_output_port()``; None gives zero slip. Faces beyond
    ``max_faces`` (summed over all surfaces) are thinned out, every k-th kept with its area
    multiplied by k.
    """
    ids_a = set(geometry_ids_a)
    ids_b = set(geometry_ids_b)
    body_index = _body_lookup(plant, inspector_or_query_object)
    poses, velocities = _kinematics(plant, plant_context_or_body_velocities, body_poses)

    def motion(id_a, id_b):
        return _relative_motion(body_index(id_a), body_index(id_b), poses, velocities)

    parts, force_on_a = _hydroelastic_parts(contact_results, ids_a, ids_b, motion)
    point_parts, force_on_a = _point_pair_parts(contact_results, ids_a, ids_b, motion,
                                                point_contact_area, force_on_a)
    return _merge_parts(parts + point_parts, max_faces, force_on_a)


def _hydroelastic_parts(contact_results, ids_a, ids_b, motion) -> tuple[list[dict], np.ndarray]:
    """Per hydroelastic contact between A and B: its faces (centroids, pressures, areas,
    normals out of B into A, fan triangles) and the relative motion ``motion(id_a, id_b)``;
    and the summed force on A."""
    parts = []  # per contact: dict of arrays
    force_on_a = np.zeros(3)
    for i in range(contact_results.num_hydroelastic_contacts()):
        info = contact_results.hydroelastic_contact_info(i)
        surface = info.contact_surface()
        id_m, id_n = surface.id_M(), surface.id_N()
        if id_m in ids_a and id_n in ids_b:
            sign, id_a, id_b = 1.0, id_m, id_n  # Drake's normals point out of N into M.
        elif id_n in ids_a and id_m in ids_b:
            sign, id_a, id_b = -1.0, id_n, id_m
        else:
            continue
        force_on_a += sign * np.asarray(info.F_Ac_W().translational())
        if surface.num_faces() == 0:
            continue
        vertices, pressures, flat, counts = _polygon_faces(surface)
        area, centroid, centroid_p, normal, triangles, tri_p, face_of = _fans(
            vertices, pressures, flat, counts)
        # Keep the normal direction Drake reports (the vertex order's is the same up to sign).
        n0 = np.asarray(surface.face_normal(0))
        if float(np.dot(n0, normal[0])) < 0.0:
            normal = -normal
        v0, w = motion(id_a, id_b)
        parts.append(dict(centroid=centroid, pressure=centroid_p, area=area,
                          normal=sign * normal, v0=v0, w=w, triangles=triangles,
                          tri_p=tri_p, face_of=face_of))
    return parts, force_on_a


def _point_pair_parts(contact_results, ids_a, ids_b, motion, point_contact_area: float,
                      force_on_a: np.ndarray) -> tuple[list[dict], np.ndarray]:
    """Per point contact between A and B: one sample, a square of the nominal area in the
    tangent plane (two triangles) at the force's mean pressure; and `force_on_a` plus the
    point contacts' force on A (a new array)."""
    parts = []
    force_on_a = np.array(force_on_a, dtype=float)
    for i in range(contact_results.num_point_pair_contacts()):
        info = contact_results.point_pair_contact_info(i)
        pair = info.point_pair()
        nhat_BA = np.asarray(pair.nhat_BA_W)  # From Drake's B into Drake's A.
        f_on_B = np.asarray(info.contact_force())
        if pair.id_A in ids_a and pair.id_B in ids_b:
            normal, f_a, id_a, id_b = nhat_BA, -f_on_B, pair.id_A, pair.id_B
        elif pair.id_B in ids_a and pair.id_A in ids_b:
            normal, f_a, id_a, id_b = -nhat_BA, f_on_B, pair.id_B, pair.id_A
        else:
            continue
        force_on_a += f_a
        fn = max(0.0, float(np.dot(f_a, normal)))
        point = np.asarray(info.contact_point())
        # A square of the nominal area in the tangent plane, as two triangles.
        t1 = np.cross(normal, [1.0, 0.0, 0.0])
        if np.linalg.norm(t1) < 0.1:
            t1 = np.cross(normal, [0.0, 1.0, 0.0])
        t1 /= np.linalg.norm(t1)
        t2 = np.cross(normal, t1)
        half = 0.5 * np.sqrt(point_contact_area)
        c = [point + half * (sx * t1 + sy * t2) for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
        p = fn / point_contact_area
        v0, w = motion(id_a, id_b)
        parts.append(dict(centroid=point[None, :], pressure=np.array([p]),
                          area=np.array([point_contact_area]), normal=normal[None, :],
                          v0=v0, w=w,
                          triangles=np.array([[c[0], c[1], c[2]], [c[0], c[2], c[3]]]),
                          tri_p=np.full((2, 3), p), face_of=np.zeros(2, dtype=np.int64)))
    return parts, force_on_a


def _merge_parts(parts: list[dict], max_faces: int, force_on_a: np.ndarray) -> ContactPatches:
    """One ContactPatches of every part's samples, thinned to at most about `max_faces` (every
    k-th kept, its area times k), with the slip velocity in each sample's tangent plane."""
    if not parts:
        empty = ContactPatches.empty()
        return ContactPatches(**{**empty.__dict__, "force_on_a_W": force_on_a})

    total = sum(part["area"].shape[0] for part in parts)
    stride = int(np.ceil(total / max_faces)) if total > max_faces else 1
    fields = {k: [] for k in ("centroid", "pressure", "area", "normal", "w", "vrel",
                              "triangles", "tri_p", "tri_sample")}
    offset = 0
    for part in parts:
        n = part["area"].shape[0]
        keep = np.arange(0, n, stride)
        remap = np.full(n, -1, dtype=np.int64)
        remap[keep] = np.arange(keep.shape[0]) + offset
        centroid = part["centroid"][keep]
        fields["centroid"].append(centroid)
        fields["pressure"].append(part["pressure"][keep])
        fields["area"].append(part["area"][keep] * stride)
        fields["normal"].append(part["normal"][keep])
        fields["w"].append(np.broadcast_to(part["w"], centroid.shape))
        fields["vrel"].append(part["v0"][None, :] + np.cross(part["w"][None, :], centroid))
        tri_keep = remap[part["face_of"]] >= 0
        fields["triangles"].append(part["triangles"][tri_keep])
        fields["tri_p"].append(part["tri_p"][tri_keep])
        fields["tri_sample"].append(remap[part["face_of"]][tri_keep])
        offset += keep.shape[0]
    cat = {k: np.concatenate(v, axis=0) for k, v in fields.items()}
    normal = cat["normal"]
    vrel = cat["vrel"]
    slip = vrel - np.sum(vrel * normal, axis=1, keepdims=True) * normal
    return ContactPatches(
        centroid_W=cat["centroid"], pressure=cat["pressure"], area=cat["area"],
        normal_W=normal, slip_velocity_W=slip, slip_speed=np.linalg.norm(slip, axis=1),
        relative_angular_velocity_W=np.ascontiguousarray(cat["w"]), relative_velocity_W=vrel,
        triangles_W=cat["triangles"], triangle_pressure=cat["tri_p"],
        triangle_sample=cat["tri_sample"].astype(np.int64),
        normal_force=float(np.sum(cat["pressure"] * cat["area"])), force_on_a_W=force_on_a)


@dataclass(frozen=True)
class PlanarGrid:
    """A grid of square cells in the xy plane of a frame G.

    Cell (i, j) (row i along +y, column j along +x) covers x in [x0 + j h, x0 + (j + 1) h] and
    y in [y0 + i h, y0 + (i + 1) h] of G; its flat index is i * cols + j.
    """

    X_WG: RigidTransform
    x0: float
    y0: float
    cell_size: float
    rows: int
    cols: int

    @property
    def num_cells(self) -> int:
        return self.rows * self.cols

    def cell_centers(self) -> np.ndarray:
        """(rows * cols, 2) centres in G's xy [m], in flat-index order."""
        j, i = np.meshgrid(np.arange(self.cols), np.arange(self.rows))
        h = self.cell_size
        return np.stack([self.x0 + (j.ravel() + 0.5) * h, self.y0 + (i.ravel() + 0.5) * h],
                        axis=1)


@dataclass(frozen=True)
class GridSamples:
    """Lattice points inside the projected contact faces: flat cell index, pressure [Pa], slip
    speed [m/s]; ``weight`` is the fraction of a cell one point stands for (1 / supersample^2)."""

    cell: np.ndarray
    pressure: np.ndarray
    slip_speed: np.ndarray
    weight: float

    def cell_mean(self, values: np.ndarray, num_cells: int) -> np.ndarray:
        """Area mean over each cell of a per-point quantity (zero where there is no contact)."""
        return np.bincount(self.cell, weights=values * self.weight, minlength=num_cells)

    def coverage(self, num_cells: int) -> np.ndarray:
        """Fraction of each cell's area in contact, 0 to 1."""
        return np.bincount(self.cell, minlength=num_cells) * self.weight


def sample_patches_on_grid(patches: ContactPatches, grid: PlanarGrid, supersample: int = 2,
                           z_range: tuple[float, float] | None = None,
                           max_points: int = 2_000_000) -> GridSamples:
    """The lattice points (``supersample`` per cell edge) of ``grid`` under the contact faces.

    Faces are projected along G's z onto its xy plane; a lattice point inside a projected fan
    triangle takes the pressure (linear in the triangle) and the slip of the point of the face
    above it. With ``z_range`` (in G) only triangles whose centroid lies in that height band are
    used. A lattice point covered twice (a face folded over in projection) counts once.
    """
    s = int(supersample)
    weight = 1.0 / (s * s)
    empty = GridSamples(np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros(0), weight)
    if patches.triangles_W.shape[0] == 0:
        return empty
    X_GW = grid.X_WG.inverse()
    R = X_GW.rotation().matrix()
    p = X_GW.translation()
    tri_W = patches.triangles_W
    tri_G = tri_W @ R.T + p
    if z_range is not None:
        zc = tri_G[:, :, 2].mean(axis=1)
        keep = (zc >= z_range[0]) & (zc <= z_range[1])
        tri_W, tri_G = tri_W[keep], tri_G[keep]
        tri_pressure = patches.triangle_pressure[keep]
        tri_sample = patches.triangle_sample[keep]
    else:
        tri_pressure = patches.triangle_pressure
        tri_sample = patches.triangle_sample
    xy = tri_G[:, :, :2]
    a, b, c = xy[:, 0], xy[:, 1], xy[:, 2]
    det = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])
    q = grid.cell_size / s
    nu_total, nv_total = grid.cols * s, grid.rows * s
    umin = np.ceil((xy[:, :, 0].min(axis=1) - grid.x0) / q - 0.5).astype(np.int64)
    umax = np.floor((xy[:, :, 0].max(axis=1) - grid.x0) / q - 0.5).astype(np.int64)
    vmin = np.ceil((xy[:, :, 1].min(axis=1) - grid.y0) / q - 0.5).astype(np.int64)
    vmax = np.floor((xy[:, :, 1].max(axis=1) - grid.y0) / q - 0.5).astype(np.int64)
    umin, vmin = np.maximum(umin, 0), np.maximum(vmin, 0)
    umax, vmax = np.minimum(umax, nu_total - 1), np.minimum(vmax, nv_total - 1)
    nu = np.maximum(umax - umin + 1, 0)
    nv = np.maximum(vmax - vmin + 1, 0)
    count = np.where(np.abs(det) > 1e-18, nu * nv, 0)
    total = int(count.sum())
    if total == 0:
        return empty
    if total > max_points:
        raise ValueError(f"sample_patches_on_grid: {total} candidate points (> {max_points}); "
                         "use a coarser grid or a smaller supersample")
    t = np.repeat(np.arange(count.shape[0]), count)
    k = np.arange(total) - np.repeat(np.cumsum(count) - count, count)
    u = umin[t] + k % nu[t]
    v = vmin[t] + k // nu[t]
    x = grid.x0 + (u + 0.5) * q
    y = grid.y0 + (v + 0.5) * q
    # Barycentric coordinates of (x, y) in the projected triangle.
    dx, dy = x - a[t, 0], y - a[t, 1]
    l1 = (dx * (c[t, 1] - a[t, 1]) - dy * (c[t, 0] - a[t, 0])) / det[t]
    l2 = ((b[t, 0] - a[t, 0]) * dy - (b[t, 1] - a[t, 1]) * dx) / det[t]
    l0 = 1.0 - l1 - l2
    eps = -1e-12
    inside = (l0 >= eps) & (l1 >= eps) & (l2 >= eps)
    t, u, v, l0, l1, l2 = t[inside], u[inside], v[inside], l0[inside], l1[inside], l2[inside]
    lattice = v * nu_total + u
    lattice, first = np.unique(lattice, return_index=True)
    t, u, v = t[first], u[first], v[first]
    lam = np.stack([l0[first], l1[first], l2[first]], axis=1)
    pressure = np.maximum(np.sum(lam * tri_pressure[t], axis=1), 0.0)
    point_W = np.einsum("nk,nkd->nd", lam, tri_W[t])
    sample = tri_sample[t]
    vel = (patches.relative_velocity_W[sample]
           + np.cross(patches.relative_angular_velocity_W[sample],
                      point_W - patches.centroid_W[sample]))
    n = patches.normal_W[sample]
    slip = vel - np.sum(vel * n, axis=1, keepdims=True) * n
    cell = (v // s) * grid.cols + (u // s)
    return GridSamples(cell.astype(np.int64), pressure, np.linalg.norm(slip, axis=1), weight)


def params_from_dict(cls, params: dict | None, strict: bool = False):
    """A params dataclass `cls` (all float fields) with its defaults overridden by the keys of
    ``params`` that name a field; with ``strict`` any other key is an error (task params may
    hold keys for other parts, e.g. the expert)."""
    params = dict(params or {})
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(params) - names)
    if strict and unknown:
        raise ValueError(f"{cls.__name__}: unknown keys {unknown}")
    return cls(**{k: float(v) for k, v in params.items() if k in names})


class ContactGridSystem(LeafSystem):
    """Base of the task-state systems that a tool changes where it touches a surface (the powder
    bed, the pencil marks): a discrete state vector updated periodically from the tool-surface
    contact footprint sampled on a :class:`PlanarGrid`.

    Declares the three inputs (the plant's contact results, body poses and body spatial
    velocities), the state and its periodic update. A subclass calls ``_DeclareContactGrid``
    from its constructor and implements ``step_state(state, samples, dt) -> new state``.
    """

    def _DeclareContactGrid(self, plant, tool_geometry_ids, surface_geometry_ids,
                            grid: PlanarGrid, supersample: int, z_range, initial_state,
                            update_period: float) -> None:
        self._plant = plant
        self._ids_tool = list(tool_geometry_ids)
        self._ids_surface = list(surface_geometry_ids)
        self._body_of = geometry_body_map(plant, self._ids_tool + self._ids_surface)
        self._grid, self._supersample, self._z_range = grid, int(supersample), z_range
        self._update_period = float(update_period)
        self.contact_results_input = self.DeclareAbstractInputPort(
            "contact_results", plant.get_contact_results_output_port().Allocate())
        self.body_poses_input = self.DeclareAbstractInputPort(
            "body_poses", plant.get_body_poses_output_port().Allocate())
        self.body_spatial_velocities_input = self.DeclareAbstractInputPort(
            "body_spatial_velocities",
            plant.get_body_spatial_velocities_output_port().Allocate())
        self._state_index = self.DeclareDiscreteState(np.asarray(initial_state, float))
        self.DeclarePeriodicDiscreteUpdateEvent(self._update_period, 0.0, self._Update)

    @property
    def state_ticket(self) -> set:
        """Prerequisites of outputs computed from the state alone."""
        return {self.discrete_state_ticket(self._state_index)}

    def get_state_vector(self, context) -> np.ndarray:
        """The state vector (a copy)."""
        return np.array(context.get_discrete_state(self._state_index).get_value())

    def set_state_vector(self, context, state: np.ndarray) -> None:
        context.get_mutable_discrete_state(self._state_index).SetFromVector(state)

    def CalcContactSamples(self, context) -> GridSamples:
        """The tool-surface contact footprint on the grid, from the inputs."""
        patches = contact_patches(
            self.contact_results_input.Eval(context), self._body_of, self._ids_tool,
            self._ids_surface, self._plant, self.body_spatial_velocities_input.Eval(context),
            body_poses=self.body_poses_input.Eval(context))
        return sample_patches_on_grid(patches, self._grid, self._supersample,
                                      z_range=self._z_range)

    def _RegisterVisuals(self, scene_graph, register, initial_state) -> None:
        """Registers the task's visuals, ``register(graph, initial_state) -> source id``, in
        `scene_graph`: one SceneGraph or several (the plant's, for Meshcat, and the cameras'
        perception one), or None. Sets ``visual_source_id`` (the first graph's source, or
        None)."""
        self._scene_graphs = ([] if scene_graph is None else list(scene_graph)
                              if isinstance(scene_graph, (list, tuple)) else [scene_graph])
        self._visual_sources = [register(graph, initial_state) for graph in self._scene_graphs]
        self.visual_source_id = self._visual_sources[0] if self._visual_sources else None

    def _UpdateVisuals(self, root_context, update) -> int:
        """Redraws the visuals in every graph from this system's state in `root_context`,
        ``update(graph, sg_context, source_id, state) -> count``; returns the count (the same
        in every graph)."""
        if not self._scene_graphs:
            raise RuntimeError(f"{type(self).__name__}.UpdateVisuals: built without a "
                               "scene_graph")
        state = self.get_state_vector(self.GetMyContextFromRoot(root_context))
        changed = 0
        for graph, source_id in zip(self._scene_graphs, self._visual_sources):
            changed = update(graph, graph.GetMyMutableContextFromRoot(root_context), source_id,
                             state)
        return changed

    def step_state(self, state: np.ndarray, samples: GridSamples,
                   dt: float) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def _Update(self, context, discrete_state):
        state = context.get_discrete_state(self._state_index).get_value()
        new = self.step_state(state, self.CalcContactSamples(context), self._update_period)
        discrete_state.get_mutable_vector(self._state_index).SetFromVector(new)

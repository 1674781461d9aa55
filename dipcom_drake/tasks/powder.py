r"""Task A, powder grinding: the powder bed on the mortar floor, its comminution law, its metric
and what the cameras see of it.

The bed
-------
The powder lies on the mortar floor in a disc of radius ``powder_radius`` (25 mm) around the
mortar axis, cut into square cells of side ``powder_cell_size`` (2 mm; 484 cells). The cells are
laid out in the xy plane of the mortar frame M and see the floor from above: a cell is the
vertical prism over its square, whatever the bowl's curvature. Each cell holds a coarse mass
m_c and a fine mass m_f [kg]; at t = 0 the mass ``powder_mass`` (2 g) is spread evenly, with
the fraction ``initial_fine_fraction`` (0) already fine. The powder is not a contact geometry:
the pestle touches the bowl, and the bowl's contact pressure under a cell is what the powder
in that cell feels.

Comminution law
---------------
Coarse granules break into fine powder where the pestle presses them above their crushing
strength AND slides over them::

    dm_f/dt = -dm_c/dt = k * m_c * < max(0, p - p0)^a * v^b >_cell

    p   local hydroelastic pressure between pestle and mortar [Pa]
    v   local sliding speed of the pestle on the mortar [m/s]
    <>  mean over the cell's area (points of the cell outside the contact add 0)
    k   grind_rate                 = 0.045   [Pa^-a (m/s)^-b s^-1]
    p0  grind_pressure_threshold   = 2.5e5   [Pa]
    a   grind_pressure_exponent    = 0.5
    b   grind_speed_exponent       = 1.0

``< >`` is taken over a 2 x 2 lattice per cell (``powder_supersample``) inside the projection
of the contact faces (:func:`dipcom_drake.tasks.contact.sample_patches_on_grid`). With p and v
held over a step dt the law is integrated exactly: m_c <- m_c exp(-k I dt). No sliding (v = 0)
or no pressure above p0 gives no change at all; b = 1 makes the product per unit sliding
distance (a granule is crushed by the distance the pestle rubs over it); a = 0.5 makes the rate
grow slower than the pressure (a crushed granule cannot be crushed again).

Stirring
--------
A pestle that slides through the powder stirs it: the composition of neighbouring cells mixes
by diffusion with coefficient D = ``stir_diffusivity`` (2e-5 m^2/s) * min(1, v_mean /
``stir_reference_speed`` (0.05 m/s)), v_mean the mean sliding speed over the contact points on
the bed (D = 0 without contact). Mass is conserved per species; the bed mixes in about
R^2 / (3.4 D) = 9 s of stirring. This is what lets circles over part of the bed grind all of
it, as the powder is pushed back under the pestle in a real mortar.

Calibration (why these numbers)
-------------------------------
Measured on the models of :mod:`dipcom_drake.assets` (capsule pestle r 12 mm, hydroelastic
modulus 2e7 Pa, hint 5 mm, in the rigid 40 mm hemispherical bowl; peak pressure 0.5-0.7 MPa
at 15 N, contact area 44 mm^2): the pestle pushed down with force F and driven on a circle of
radius 12 mm at 0.1 m/s for 3 s (an xy PD, free in z). The bed's grinding rate r = -d ln(1 -
f)/dt, f the fine fraction, first measured at k = 0.045 (r is proportional to k)::

    F [N]                 1        2       10      15      20
    r [1/s] (k = 0.045)  0.00015  0.0011   0.0165  0.0271  0.0372
    r / r(15)             0.006    0.039    0.61    1.0     1.37

With the bed well stirred f = 1 - exp(-r T) after T seconds of grinding. k = 0.045 is chosen
so that this idealised motion for the paper's demonstrations (80 s episodes, about 57 s of
circles) gives their 77 % fine. The arm drives the pestle close to that motion only if its
damping acts on the deviation from the moving target (``controller.damping_reference:
error``, the grinding scenario's setting): with damping on the tcp's own twist (the other
tasks' setting), at the paper's low stiffness (300 N/m) the bowl centres the pressed pestle
(its slope pushes back with about F / 28 mm = 550 N/m), friction (7.5 N) and the damping take
the rest, and the demonstrators' pestle ran on 6-7 mm circles at 0.045 m/s (measured, style 0,
seed 1000), reaching 45 % at this k. Version 0.1.0 compensated that with k = 0.11; with the error
damping the same demonstrators reach 76-81 % at k = 0.045 (styles 0 and 2, seed 1000: 78.4 and
81.0 %; the 10-seed benchmark is in ``benchmarks/demonstrators/grinding/``), and 30 s of style
0 grinds 72 % at k = 0.11 under error damping against 40 % under twist damping. The ratios in
the table are the law's own: pressing half as hard grinds at about 40 % of the rate, the
pestle's weight alone (2 N) at 4 %, pressing without moving not at all.

p0 and a trade the two ends: a lower p0 or a smaller a flattens the 10-20 N spread but grinds
under a resting pestle (p0 = 1.5e5: 9 % at 2 N with the idealised motion). The threshold scales
with the contact stiffness (peak pressure ~ sqrt(E F)): a pestle of another modulus E needs
p0 ~ 2.5e5 * sqrt(E / 2e7) and k measured again.

What the cameras see
--------------------
The bed is drawn as flat boxes ("tiles", 3 x 3 cells = 6 mm, 67 of them) lying on the bowl's
inner surface (a sphere of radius ``floor_curvature_radius``, or flat if 0), with illustration
and perception roles only (never proximity: no contact), in a colour that goes from coarse
dark brown (instant-coffee granules) to fine light tan with the tile's fine fraction, quantized
to ``visual_levels`` steps. A system cannot write the SceneGraph's context from its own events,
so the simulation loop refreshes the tiles between ``AdvanceTo`` steps::

    bed = PowderBed(plant, pestle_ids, mortar_ids, X_WM, floor_height, params,
                    scene_graph=scene_graph)     # registers the tiles before Build()
    ...
    simulator.AdvanceTo(t); bed.UpdateVisuals(simulator.get_mutable_context())

or through :func:`dipcom_drake.tasks.base.visual_updater` (every 0.2 s = 5 Hz). The
update re-registers the colour levels whose set of tiles changed
(``SceneGraph.RemoveGeometry`` / ``RegisterGeometry`` on the context; ``AssignRole`` with
``kReplace`` does not reach the renderer). The tiles of one level are ONE geometry (an
in-memory mesh of boxes; a renderer pays per geometry, about 50 us each on this machine's
software renderer), and the level and its tiles are in the geometry's name, so the update keeps
no state of its own. Colours change slowly (16 levels over an episode), so at 5 Hz most updates
redraw a level or two. MeshcatVisualizer follows the change too (it watches the geometry
version). ``RgbdSensorAsync`` refuses geometry changes after the simulation has started
(Drake raises even after ``Simulator.Initialize()``): use ``RgbdSensor``.

Metric: the percentage of fine powder by mass, :func:`percent_fine`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.geometry import GeometryInstance
from pydrake.math import RigidTransform, RotationMatrix

from dipcom_drake.config_checks import check_fields, not_negative
from dipcom_drake.tasks.contact import (
    ContactGridSystem, GridSamples, PlanarGrid, params_from_dict,
)
from dipcom_drake.tasks.visuals import colored_boxes

# Colours of the powder: coarse granules (dark brown) and fine powder (light tan), RGB.
COARSE_RGB = (0.30, 0.17, 0.07)
FINE_RGB = (0.82, 0.68, 0.48)
VISUAL_SOURCE_NAME = "powder_bed"


@dataclass
class PowderParams:
    """Numbers of the powder bed; keys of ``task_config.params`` with the same names override
    them (:meth:`from_params`)."""

    # Radius of the powder disc around the mortar axis [m].
    powder_radius: float = 0.025
    # Side of a square cell [m].
    powder_cell_size: float = 0.002
    # Total powder mass [kg] (the metric is a fraction; this only scales the state).
    powder_mass: float = 0.002
    # Fine fraction at t = 0 (0 to 1).
    initial_fine_fraction: float = 0.0
    # k of the comminution law [Pa^-a (m/s)^-b s^-1].
    grind_rate: float = 0.045
    # p0: pressure below which granules do not break [Pa].
    grind_pressure_threshold: float = 2.5e5
    # a: exponent of the pressure excess.
    grind_pressure_exponent: float = 0.5
    # b: exponent of the sliding speed.
    grind_speed_exponent: float = 1.0
    # D: diffusivity of the composition while the pestle stirs at full speed [m^2/s].
    stir_diffusivity: float = 2e-5
    # Sliding speed at which stirring is full [m/s].
    stir_reference_speed: float = 0.05
    # Period of the bed update [s].
    powder_update_period: float = 0.02
    # Lattice points per cell edge for the contact footprint.
    powder_supersample: float = 2
    # Contact faces count for the bed up to this height above the floor [m].
    powder_zone_height: float = 0.02
    # Radius of the spherical bowl floor the tiles lie on [m]; 0 for a flat floor.
    floor_curvature_radius: float = 0.04
    # Cells per tile edge of the drawn powder.
    visual_tile_cells: float = 3
    # Colour steps between coarse and fine.
    visual_levels: float = 16
    # Thickness of a drawn tile [m].
    visual_thickness: float = 0.001

    def __post_init__(self):
        check_fields(self, not_negative, ">= 0", show_value=False)
        if self.powder_cell_size <= 0 or self.powder_radius <= 0:
            raise ValueError("PowderParams: powder_radius and powder_cell_size must be > 0")
        if self.initial_fine_fraction > 1.0:
            raise ValueError("PowderParams.initial_fine_fraction must be <= 1")
        if self.powder_update_period <= 0:
            raise ValueError("PowderParams.powder_update_period must be > 0")

    @classmethod
    def from_params(cls, params: dict | None, strict: bool = False) -> "PowderParams":
        """The defaults overridden by the keys of ``params`` that name a field; with ``strict``
        any other key is an error (:func:`~dipcom_drake.tasks.contact.params_from_dict`)."""
        return params_from_dict(cls, params, strict)


@dataclass(frozen=True)
class PowderLayout:
    """Where the cells and the drawn tiles are."""

    grid: PlanarGrid           # the square grid in the mortar frame (grid frame = M)
    cell_of_grid: np.ndarray   # (rows * cols,) bed cell index of each grid cell, -1 outside
    grid_of_cell: np.ndarray   # (N,) flat grid index of each bed cell
    cell_xy: np.ndarray        # (N, 2) centres in M [m]
    edges: np.ndarray          # (E, 2) 4-neighbour pairs of bed cells
    tile_of_cell: np.ndarray   # (N,) tile index of each cell
    X_WT: tuple                # pose of each tile in the world
    tile_size: np.ndarray      # (num_tiles, 2) tile extent in x and y [m]

    @property
    def num_cells(self) -> int:
        return int(self.grid_of_cell.shape[0])

    @property
    def num_tiles(self) -> int:
        return len(self.X_WT)


def make_powder_layout(X_WM: RigidTransform, floor_height: float,
                       params: PowderParams) -> PowderLayout:
    """Cells of the disc and the tiles that draw them, for a mortar at X_WM whose floor's lowest
    point is ``floor_height`` above M's origin."""
    h = params.powder_cell_size
    R = params.powder_radius
    n = int(np.ceil(R / h))
    grid = PlanarGrid(X_WG=X_WM, x0=-n * h, y0=-n * h, cell_size=h, rows=2 * n, cols=2 * n)
    centers = grid.cell_centers()
    inside = np.hypot(centers[:, 0], centers[:, 1]) <= R
    grid_of_cell = np.flatnonzero(inside)
    cell_of_grid = np.full(grid.num_cells, -1, dtype=np.int64)
    cell_of_grid[grid_of_cell] = np.arange(grid_of_cell.shape[0])
    rows, cols = np.divmod(grid_of_cell, grid.cols)
    edges = []
    for di, dj in ((0, 1), (1, 0)):
        ok = (rows + di < grid.rows) & (cols + dj < grid.cols)
        nb = cell_of_grid[np.where(ok, (rows + di) * grid.cols + cols + dj, 0)]
        ok &= nb >= 0
        edges.append(np.stack([np.flatnonzero(ok), nb[ok]], axis=1))
    edges = np.concatenate(edges, axis=0)
    T = max(1, int(params.visual_tile_cells))
    tile_key = (rows // T) * (grid.cols // T + 1) + cols // T
    keys, tile_of_cell = np.unique(tile_key, return_inverse=True)
    cell_xy = centers[grid_of_cell]
    X_WT = []
    sizes = []
    Rc = params.floor_curvature_radius
    for t in range(keys.shape[0]):
        xy = cell_xy[tile_of_cell == t]
        lo, hi = xy.min(axis=0) - 0.5 * h, xy.max(axis=0) + 0.5 * h
        c = 0.5 * (lo + hi)
        r = float(np.hypot(*c))
        if Rc > 0 and r < Rc:
            p = np.array([c[0], c[1], floor_height + Rc - np.sqrt(Rc * Rc - r * r)])
            normal = np.array([0.0, 0.0, floor_height + Rc]) - p
            normal /= np.linalg.norm(normal)
        else:
            p = np.array([c[0], c[1], floor_height])
            normal = np.array([0.0, 0.0, 1.0])
        # Keep the tile's x along M's x as far as the tilt allows (tiles line up on the grid).
        z = normal
        x = np.array([1.0, 0.0, 0.0]) - z[0] * z
        x /= np.linalg.norm(x)
        R_MT = RotationMatrix(np.stack([x, np.cross(z, x), z], axis=1))
        p_MT = p + normal * (0.5 * params.visual_thickness + 2e-4)
        X_WT.append(X_WM @ RigidTransform(R_MT, p_MT))
        # 15 % larger than the cells they stand for: tilted neighbours overlap, no gaps.
        sizes.append(1.15 * (hi - lo))
    return PowderLayout(grid=grid, cell_of_grid=cell_of_grid, grid_of_cell=grid_of_cell,
                        cell_xy=cell_xy, edges=edges, tile_of_cell=tile_of_cell,
                        X_WT=tuple(X_WT), tile_size=np.asarray(sizes))


# ---------------------------------------------------------------------------------------
# The laws and the metric (pure numpy; the system below only wires them).
# ---------------------------------------------------------------------------------------
def initial_powder_state(layout: PowderLayout, params: PowderParams) -> np.ndarray:
    """State vector [m_coarse (N), m_fine (N)] [kg] at t = 0."""
    n = layout.num_cells
    m = np.full(n, params.powder_mass / n)
    return np.concatenate([m * (1.0 - params.initial_fine_fraction),
                           m * params.initial_fine_fraction])


def grind_intensity(pressure: np.ndarray, slip_speed: np.ndarray,
                    params: PowderParams) -> np.ndarray:
    """max(0, p - p0)^a * v^b per point [Pa^a (m/s)^b]."""
    excess = np.maximum(np.asarray(pressure, dtype=float) - params.grind_pressure_threshold, 0.0)
    v = np.maximum(np.asarray(slip_speed, dtype=float), 0.0)
    return excess ** params.grind_pressure_exponent * v ** params.grind_speed_exponent


def comminution_step(m_coarse: np.ndarray, m_fine: np.ndarray, cell_intensity: np.ndarray,
                     dt: float, params: PowderParams) -> tuple[np.ndarray, np.ndarray]:
    """Exact step of dm_f/dt = -dm_c/dt = k m_c I over dt with the cell intensity I held;
    returns new arrays."""
    remaining = np.exp(-params.grind_rate * np.asarray(cell_intensity) * dt)
    ground = m_coarse * (1.0 - remaining)
    return m_coarse - ground, m_fine + ground


def stir_step(masses: np.ndarray, edges: np.ndarray, diffusivity: float, dt: float,
              cell_size: float) -> np.ndarray:
    """Explicit diffusion of a per-cell quantity over the cell graph (zero flux at the bed's
    edge, so the total is conserved), sub-stepped to stay stable; returns a new array."""
    alpha = diffusivity * dt / cell_size ** 2
    if alpha <= 0.0 or edges.shape[0] == 0:
        return np.array(masses, dtype=float)
    steps = int(np.ceil(alpha / 0.2))
    a = alpha / steps
    m = np.array(masses, dtype=float)
    i, j = edges[:, 0], edges[:, 1]
    for _ in range(steps):
        flux = a * (m[j] - m[i])
        m += np.bincount(i, weights=flux, minlength=m.shape[0])
        m -= np.bincount(j, weights=flux, minlength=m.shape[0])
    return m


def powder_update(state: np.ndarray, samples: GridSamples, layout: PowderLayout,
                  params: PowderParams, dt: float) -> np.ndarray:
    """One bed step from the contact footprint ``samples`` on ``layout.grid``: grind, then
    stir. Returns the new state vector."""
    n = layout.num_cells
    m_c, m_f = state[:n], state[n:]
    if samples.cell.shape[0] == 0:
        return np.array(state, dtype=float)
    bed = layout.cell_of_grid[samples.cell]
    on_bed = bed >= 0
    bed = bed[on_bed]
    if bed.shape[0] == 0:
        return np.array(state, dtype=float)
    values = grind_intensity(samples.pressure[on_bed], samples.slip_speed[on_bed], params)
    intensity = np.bincount(bed, weights=values * samples.weight, minlength=n)
    m_c, m_f = comminution_step(m_c, m_f, intensity, dt, params)
    if params.stir_diffusivity > 0.0:
        v_mean = float(np.mean(samples.slip_speed[on_bed]))
        activity = min(1.0, v_mean / params.stir_reference_speed) \
            if params.stir_reference_speed > 0 else 1.0
        D = params.stir_diffusivity * activity
        m_c = stir_step(m_c, layout.edges, D, dt, params.powder_cell_size)
        m_f = stir_step(m_f, layout.edges, D, dt, params.powder_cell_size)
    return np.concatenate([m_c, m_f])


def cell_fine_fraction(state: np.ndarray) -> np.ndarray:
    """m_f / (m_c + m_f) per cell (0 where a cell is empty)."""
    n = state.shape[0] // 2
    m_c, m_f = state[:n], state[n:]
    total = m_c + m_f
    return np.where(total > 0, m_f / np.where(total > 0, total, 1.0), 0.0)


def fine_fraction(state: np.ndarray) -> float:
    """Fine mass over total mass, 0 to 1."""
    n = state.shape[0] // 2
    total = float(np.sum(state))
    return float(np.sum(state[n:]) / total) if total > 0 else 0.0


def percent_fine(state: np.ndarray) -> float:
    """The task's metric: percentage of fine powder by mass."""
    return 100.0 * fine_fraction(state)


# ---------------------------------------------------------------------------------------
# Visuals.
# ---------------------------------------------------------------------------------------
def powder_color(fine: float) -> tuple[float, float, float]:
    """RGB of powder with fine fraction ``fine`` (0 coarse brown, 1 fine tan)."""
    f = float(np.clip(fine, 0.0, 1.0))
    return tuple((1.0 - f) * c + f * t for c, t in zip(COARSE_RGB, FINE_RGB))


def tile_levels(layout: PowderLayout, state: np.ndarray, params: PowderParams) -> np.ndarray:
    """Quantized colour level (0 .. visual_levels - 1) of each tile."""
    n = layout.num_cells
    total = np.bincount(layout.tile_of_cell, weights=state[:n] + state[n:],
                        minlength=layout.num_tiles)
    fine = np.bincount(layout.tile_of_cell, weights=state[n:], minlength=layout.num_tiles)
    frac = np.where(total > 0, fine / np.where(total > 0, total, 1.0), 0.0)
    levels = max(2, int(params.visual_levels))
    return np.clip(np.rint(frac * (levels - 1)), 0, levels - 1).astype(int)


def _level_name(level: int, tiles) -> str:
    """Name of the mesh of the tiles at one colour level: the level and the set of tiles (as a
    hexadecimal bit mask), so that an update can tell which tiles it redraws."""
    mask = sum(1 << int(t) for t in tiles)
    return f"{VISUAL_SOURCE_NAME}/level_{level:02d}/tiles_{mask:x}"


def _tiles_of_name(name: str) -> tuple[int, set]:
    """(level, tiles) back from a :func:`_level_name`."""
    _, level, mask = name.split("/")
    mask = int(mask[len("tiles_"):], 16)
    return int(level[len("level_"):]), {t for t in range(mask.bit_length()) if mask >> t & 1}


def _level_meshes(layout: PowderLayout, state: np.ndarray, params: PowderParams) -> dict:
    """{geometry name: (level, tiles)} of the tiles drawn at each colour level."""
    by_level = {}
    for tile, level in enumerate(tile_levels(layout, state, params)):
        by_level.setdefault(int(level), []).append(tile)
    return {_level_name(level, tiles): (level, tiles) for level, tiles in sorted(by_level.items())}


def _level_instance(layout: PowderLayout, params: PowderParams, name: str, level: int,
                    tiles) -> GeometryInstance:
    levels = max(2, int(params.visual_levels))
    rgb = powder_color(level / (levels - 1))
    boxes = [(layout.X_WT[t], (*layout.tile_size[t], params.visual_thickness)) for t in tiles]
    return colored_boxes(boxes, name, rgb)


def register_powder_visuals(scene_graph, layout: PowderLayout, state: np.ndarray,
                            params: PowderParams):
    """Register the tiles in the SceneGraph's model (before the diagram's context exists);
    returns the visual source id. The tiles of one colour level are one mesh (a renderer
    pays per geometry)."""
    source_id = scene_graph.RegisterSource(VISUAL_SOURCE_NAME)
    for name, (level, tiles) in _level_meshes(layout, state, params).items():
        scene_graph.RegisterAnchoredGeometry(
            source_id, _level_instance(layout, params, name, level, tiles))
    return source_id


def update_powder_visuals(scene_graph, sg_context, source_id, layout: PowderLayout,
                          state: np.ndarray, params: PowderParams) -> int:
    """Re-register, in the SceneGraph context, the colour levels whose set of tiles changed.
    Returns the number of tiles whose colour level changed."""
    inspector = scene_graph.get_query_output_port().Eval(sg_context).inspector()
    drawn = {}
    for gid in inspector.GetGeometries(inspector.world_frame_id()):
        if inspector.BelongsToSource(gid, source_id):
            drawn[inspector.GetName(gid)] = gid
    wanted = _level_meshes(layout, state, params)
    drawn_level = {}
    for name in drawn:
        level, tiles = _tiles_of_name(name)
        drawn_level.update({t: level for t in tiles})
    changed = sum(1 for name, (level, tiles) in wanted.items() for t in tiles
                  if drawn_level.get(t) != level)
    for name, gid in drawn.items():
        if name not in wanted:
            scene_graph.RemoveGeometry(sg_context, source_id, gid)
    world = inspector.world_frame_id()
    for name, (level, tiles) in wanted.items():
        if name not in drawn:
            scene_graph.RegisterGeometry(sg_context, source_id, world,
                                         _level_instance(layout, params, name, level, tiles))
    return changed


# ---------------------------------------------------------------------------------------
# The system.
# ---------------------------------------------------------------------------------------
class PowderBed(ContactGridSystem):
    """The powder in the mortar, ground by the pestle.

    ```
                              ┌───────────┐
            contact_results ─►│           ├─► fine_fraction       (1: 0..1)
                 body_poses ─►│ PowderBed ├─► cell_fine_fraction  (N: 0..1 per cell)
    body_spatial_velocities ─►│           │
                              └───────────┘
    ```

    Inputs are the plant's ``get_contact_results_output_port()``, ``get_body_poses_output_port()``
    and ``get_body_spatial_velocities_output_port()``. The discrete state is [m_coarse (N),
    m_fine (N)] [kg], updated every ``powder_update_period`` by :func:`powder_update` from the
    contacts between ``pestle_geometry_ids`` and ``mortar_geometry_ids`` (proximity geometries).
    ``X_WM`` is the (welded) mortar's pose, ``floor_height`` the height of the bowl's lowest
    inner point above M's origin. With ``scene_graph`` the tiles are registered for the
    cameras; refresh them with :meth:`UpdateVisuals` between ``AdvanceTo`` calls.
    """

    def __init__(self, plant, pestle_geometry_ids, mortar_geometry_ids, X_WM: RigidTransform,
                 floor_height: float, params: PowderParams | dict | None = None,
                 scene_graph=None):
        super().__init__()
        if not isinstance(params, PowderParams):
            params = PowderParams.from_params(params)
        self.params = params
        self.layout = make_powder_layout(X_WM, floor_height, params)
        initial = initial_powder_state(self.layout, params)
        self._RegisterVisuals(
            scene_graph,
            lambda graph, state: register_powder_visuals(graph, self.layout, state, params),
            initial)
        self._DeclareContactGrid(
            plant, pestle_geometry_ids, mortar_geometry_ids, self.layout.grid,
            params.powder_supersample,
            (floor_height - 0.005, floor_height + params.powder_zone_height), initial,
            params.powder_update_period)
        self.fine_fraction_output = self.DeclareVectorOutputPort(
            "fine_fraction", 1, self.CalcFineFraction, prerequisites_of_calc=self.state_ticket)
        self.cell_fine_fraction_output = self.DeclareVectorOutputPort(
            "cell_fine_fraction", self.layout.num_cells, self.CalcCellFineFraction,
            prerequisites_of_calc=self.state_ticket)

    def step_state(self, state, samples, dt):
        """:func:`powder_update`; the state is [m_coarse (N), m_fine (N)] [kg]."""
        return powder_update(state, samples, self.layout, self.params, dt)

    def CalcFineFraction(self, context, output):
        output.SetAtIndex(0, fine_fraction(self.get_state_vector(context)))

    def CalcCellFineFraction(self, context, output):
        output.SetFromVector(cell_fine_fraction(self.get_state_vector(context)))

    def UpdateVisuals(self, root_context) -> int:
        """Redraw the tiles from this system's state in ``root_context`` (the simulator's
        context); returns the number of tiles changed. Call between AdvanceTo steps."""
        return self._UpdateVisuals(
            root_context, lambda graph, sg_context, source_id, state: update_powder_visuals(
                graph, sg_context, source_id, self.layout, state, self.params))

r"""Task B, pencil eraser: the pencil marks on the notepad, how the eraser removes them, how the
paper tears, the metrics, and what the cameras see.

The marks
---------
The word "OSX" is written with OpenCV (``cv2.putText``, Hershey simplex, anti-aliased, stroke
``text_stroke_width`` 4 mm, scaled so the word is ``text_width`` 110 mm wide, centred at
``text_center_x/y`` on the sheet) onto a grid of square cells of side ``marks_cell_size``
(1.5 mm; 140 x 100 cells over the 0.21 x 0.15 m sheet). Each cell holds a graphite amount G in
[0, 1] (1 = fully covered), rendered at 4 x 4 pixels per cell and area-averaged. The grid lies
in the paper frame P: origin at the centre of the sheet's top surface, z out of the paper, x
along the long side; cell (i, j) is row i along +y, column j along +x. A cell is *marked* when
G0 >= ``visible_graphite`` (0.1).

Erasing (Archard-style)
-----------------------
Graphite comes off in proportion to the pressure above a minimum times the distance rubbed::

    dG/dt = -k_e * G * < max(0, p - p_min) * v >_cell

    p      local hydroelastic pressure between eraser and paper [Pa]
    v      local sliding speed of the eraser on the paper [m/s]
    <>     mean over the cell's area (2 x 2 lattice points per cell, ``marks_supersample``)
    k_e    erase_rate                 = 0.01   [1/(Pa m)]
    p_min  erase_pressure_threshold   = 2000   [Pa]

integrated exactly over a step with p and v held: G <- G exp(-k_e E dt). One pass of the
50 x 20 mm eraser at uniform pressure p = F / 1e-3 m^2 multiplies G by exp(-k_e (p - p_min)
L), L the eraser's length along the motion:

    F [N]                                 3      5     10     15
    moved along its 20 mm side (lane 50 mm, covers the 42 mm high word in one lane):
      G after one pass                  0.82   0.55   0.20   0.074
      passes to G < 0.01                 23      8      3      2
    moved along its 50 mm side (lane 20 mm, three lanes for the word):
      G after one pass                  0.61   0.22   0.018  0.0015
      passes to G < 0.01                 10      4      2      1

so an expert rubbing at 5-15 N erases a lane in 1-8 passes, more when part of the eraser misses
the marks. The speed drops out (the law is per distance rubbed). Checked on the models of
:mod:`dipcom_drake.assets` (eraser E 3e6 Pa on notepad E 5e6 Pa, pushed at F and slid at
0.1 m/s): G/G0 in the lane matched exp(-k_e (F / A - p_min) L) to 0.3 %.

Tearing
-------
The sheet spreads a concentrated load over about ``tear_smoothing_length`` (5 mm): the
pressure per cell is smoothed with a Gaussian of that standard deviation, p_s, and a cell takes
damage while p_s exceeds ``tear_pressure`` p_tear (32 kPa)::

    dD/dt = max(0, p_s / p_tear - 1)            [D in seconds at twice the tear pressure]

The paper is *damaged* when any cell reaches D >= ``tear_damage_limit`` (0.01 s). Flat, the
eraser's pressure is F / 1e-3 m^2 and p_s peaks at about 0.95 F / 1e-3 m^2. Measured on the
models (one pass at 0.1 m/s along the 20 mm side): 33 N gives D = 0, 36 N 0.0044 (torn after
three passes), 40 N 0.016 (torn in one pass), 45 N 0.035; held still, 40 N tears in 0.05 s. A 2
degree tilt (the eraser on one long edge) raises p_s by about 1.6 x (10 N -> 17 kPa, 15 N ->
24 kPa, 25 N -> 37 kPa), so 5-15 N never tears, even tilted, and 25 N on an edge can.

Metrics (the paper's two, plus the state's own)
-----------------------------------------------
* :func:`percent_erased`: graphite removed / graphite at t = 0, in percent.
* :func:`percent_erased_from_images`: from the top-down images before and after
  (:func:`render_top_down`, 255 (1 - 0.85 G) grey per cell): the dark pixels (< 200, i.e. G >
  0.25) that are gone, in percent, as the paper measured it with OpenCV thresholding.
* :func:`marks_success`: at least 99 % of the marked cells below G = 0.1 and the paper not
  damaged.

What the cameras see
--------------------
The notepad's own texture cannot change at run time, so the marks are thin dark boxes (0.2 mm,
illustration and perception roles, no proximity) lying on the sheet: runs of cells of one row
with the same grey level (G quantized to ``visual_levels`` = 4 steps, cells below G = 0.1 not
drawn) merged into one box, and boxes of identical runs in consecutive rows merged again
(about 260 boxes for "OSX"; if more than ``visual_max_boxes``, rows are drawn in pairs). Torn
cells are drawn brown. The boxes of one level are registered as ONE geometry (an in-memory
mesh): a renderer pays per geometry, and 260 separate boxes cost the 96x96 front camera about
20 ms a frame. The simulation loop redraws them between ``AdvanceTo`` steps with
:meth:`PencilMarks.UpdateVisuals` (the eraser task calls it through
:func:`dipcom_drake.tasks.base.visual_updater`): the levels whose boxes
changed are removed from the SceneGraph context and registered again; each level mesh's name
holds its level and a digest of its rectangles, so the update keeps no state.
"""

from __future__ import annotations

import dataclasses
import hashlib
from dataclasses import dataclass

import cv2
import numpy as np
from pydrake.geometry import GeometryInstance
from pydrake.math import RigidTransform

from dipcom_drake.config_checks import check_fields, not_negative
from dipcom_drake.tasks.contact import (
    ContactGridSystem, GridSamples, PlanarGrid, params_from_dict,
)
from dipcom_drake.tasks.visuals import colored_boxes

PAPER_RGB = (0.96, 0.96, 0.92)
TORN_RGB = (0.55, 0.42, 0.30)
VISUAL_SOURCE_NAME = "pencil_marks"
DEFAULT_TEXT = "OSX"
# Pixels per cell edge when writing the text (anti-aliasing of G0).
TEXT_SUPERSAMPLE = 4


@dataclass
class PencilParams:
    """Numbers of the pencil-marks model; keys of ``task_config.params`` with the same names
    override them (:meth:`from_params`)."""

    # Side of a square cell [m].
    marks_cell_size: float = 0.0015
    # Width of the written word [m].
    text_width: float = 0.11
    # Pencil stroke width [m].
    text_stroke_width: float = 0.004
    # Graphite of a fully pencilled cell, 0 to 1 (how hard the word was written).
    text_darkness: float = 1.0
    # Centre of the word in the paper frame [m].
    text_center_x: float = 0.0
    text_center_y: float = 0.0
    # k_e of the erasing law [1/(Pa m)].
    erase_rate: float = 0.01
    # p_min: pressure below which nothing is erased [Pa].
    erase_pressure_threshold: float = 2000.0
    # p_tear: smoothed pressure above which the paper takes damage [Pa].
    tear_pressure: float = 32000.0
    # Standard deviation of the load spreading in the paper [m].
    tear_smoothing_length: float = 0.005
    # Damage dose at which the paper counts as torn [s].
    tear_damage_limit: float = 0.01
    # G below which a cell's graphite is invisible.
    visible_graphite: float = 0.1
    # Fraction of marked cells that must be invisible for success.
    success_fraction: float = 0.99
    # Period of the marks update [s].
    marks_update_period: float = 0.02
    # Lattice points per cell edge for the contact footprint.
    marks_supersample: float = 2
    # Contact faces count for the paper within this distance of its top surface [m].
    marks_zone_height: float = 0.005
    # Grey of fully covered graphite: intensity = 255 (1 - darkness G).
    image_darkness: float = 0.85
    # Pixels darker than this (0-255) are marks in the image metric.
    image_threshold: float = 200.0
    # Pixels per cell edge of render_top_down.
    image_pixels_per_cell: float = 2
    # Grey steps of the drawn marks.
    visual_levels: float = 4
    # Most boxes drawn before rows are merged in pairs.
    visual_max_boxes: float = 300
    # Thickness of a drawn mark [m].
    visual_thickness: float = 0.0002

    def __post_init__(self):
        check_fields(self, not_negative, ">= 0", show_value=False,
                     names=[f.name for f in dataclasses.fields(self)
                            if not f.name.startswith("text_center")])
        if self.marks_cell_size <= 0 or self.marks_update_period <= 0:
            raise ValueError("PencilParams: marks_cell_size and marks_update_period must be > 0")

    @classmethod
    def from_params(cls, params: dict | None, strict: bool = False) -> "PencilParams":
        """The defaults overridden by the keys of ``params`` that name a field; with ``strict``
        any other key is an error (:func:`~dipcom_drake.tasks.contact.params_from_dict`)."""
        return params_from_dict(cls, params, strict)


@dataclass(frozen=True)
class PencilLayout:
    """The cell grid on the sheet and the graphite written on it at t = 0."""

    grid: PlanarGrid
    initial_graphite: np.ndarray  # (rows * cols,) G0

    @property
    def num_cells(self) -> int:
        return self.grid.num_cells


def _ink_box(canvas: np.ndarray) -> tuple[int, int, int, int]:
    ys, xs = np.nonzero(canvas)
    return int(xs.min()), int(xs.max()) + 1, int(ys.min()), int(ys.max()) + 1


def rasterize_text(text: str, rows: int, cols: int, params: PencilParams) -> np.ndarray:
    """G0 (rows, cols) in [0, 1], row 0 at -y: ``text`` written with cv2.putText so that its
    ink is ``text_width`` wide and centred at (text_center_x, text_center_y)."""
    s = TEXT_SUPERSAMPLE
    px = params.marks_cell_size / s  # metres per pixel
    thickness = max(1, int(round(params.text_stroke_width / px)))
    font = cv2.FONT_HERSHEY_SIMPLEX
    H, W = rows * s, cols * s

    def draw(scale: float) -> np.ndarray:
        (w, h), _ = cv2.getTextSize(text, font, scale, thickness)
        canvas = np.zeros((max(H, 2 * h + 4 * thickness), max(W, w + 4 * thickness)), np.uint8)
        origin = (2 * thickness, canvas.shape[0] // 2 + h // 2)
        cv2.putText(canvas, text, origin, font, scale, 255, thickness, cv2.LINE_AA)
        return canvas

    # The ink width is affine in the scale (the stroke adds a constant): two probes solve it.
    widths = []
    for probe in (1.0, 2.0):
        x0, x1, _, _ = _ink_box(draw(probe))
        widths.append(x1 - x0)
    slope = widths[1] - widths[0]
    scale = max(0.05, (params.text_width / px - (widths[0] - slope)) / slope)
    canvas = draw(scale)
    x0, x1, y0, y1 = _ink_box(canvas)
    cx = W / 2 + params.text_center_x / px
    cy = H / 2 - params.text_center_y / px  # image rows grow toward -y
    shift = np.float32([[1, 0, cx - 0.5 * (x0 + x1)], [0, 1, cy - 0.5 * (y0 + y1)]])
    canvas = cv2.warpAffine(canvas, shift, (W, H), flags=cv2.INTER_LINEAR,
                            borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    small = cv2.resize(canvas.astype(np.float32) / 255.0, (cols, rows),
                       interpolation=cv2.INTER_AREA)
    return (params.text_darkness * np.clip(np.flipud(small), 0.0, 1.0)).astype(float)


def make_pencil_layout(X_WP: RigidTransform, paper_size, params: PencilParams,
                       text: str = DEFAULT_TEXT) -> PencilLayout:
    """The grid over a sheet of ``paper_size`` (x, y) [m] whose top-surface centre frame is
    X_WP, with ``text`` written on it."""
    h = params.marks_cell_size
    cols = int(np.floor(paper_size[0] / h))
    rows = int(np.floor(paper_size[1] / h))
    grid = PlanarGrid(X_WG=X_WP, x0=-cols * h / 2, y0=-rows * h / 2, cell_size=h, rows=rows,
                      cols=cols)
    g0 = rasterize_text(text, rows, cols, params).ravel()
    return PencilLayout(grid=grid, initial_graphite=g0)


# ---------------------------------------------------------------------------------------
# Laws and metrics (numpy only).
# ---------------------------------------------------------------------------------------
def initial_marks_state(layout: PencilLayout) -> np.ndarray:
    """State vector [G (N), D (N)] at t = 0."""
    return np.concatenate([layout.initial_graphite, np.zeros(layout.num_cells)])


def erase_intensity(pressure: np.ndarray, slip_speed: np.ndarray,
                    params: PencilParams) -> np.ndarray:
    """max(0, p - p_min) * v per point [Pa m/s]."""
    excess = np.maximum(np.asarray(pressure, dtype=float) - params.erase_pressure_threshold, 0.0)
    return excess * np.maximum(np.asarray(slip_speed, dtype=float), 0.0)


def erase_step(graphite: np.ndarray, cell_intensity: np.ndarray, dt: float,
               params: PencilParams) -> np.ndarray:
    """Exact step of dG/dt = -k_e G E over dt with the cell intensity E held (new array)."""
    return graphite * np.exp(-params.erase_rate * np.asarray(cell_intensity) * dt)


def smoothed_pressure(cell_pressure: np.ndarray, rows: int, cols: int,
                      params: PencilParams) -> np.ndarray:
    """The per-cell pressure spread by the paper (Gaussian, zero beyond the sheet), flat."""
    p = np.asarray(cell_pressure, dtype=np.float64).reshape(rows, cols)
    sigma = params.tear_smoothing_length / params.marks_cell_size
    if sigma <= 0:
        return p.ravel().copy()
    return cv2.GaussianBlur(p, (0, 0), sigma, borderType=cv2.BORDER_CONSTANT).ravel()


def damage_step(damage: np.ndarray, smoothed: np.ndarray, dt: float,
                params: PencilParams) -> np.ndarray:
    """D <- D + max(0, p_s / p_tear - 1) dt (new array)."""
    return damage + np.maximum(np.asarray(smoothed) / params.tear_pressure - 1.0, 0.0) * dt


def marks_update(state: np.ndarray, samples: GridSamples, layout: PencilLayout,
                 params: PencilParams, dt: float) -> np.ndarray:
    """One step of graphite and damage from the contact footprint on ``layout.grid``."""
    n = layout.num_cells
    if samples.cell.shape[0] == 0:
        return np.array(state, dtype=float)
    graphite, damage = state[:n], state[n:]
    intensity = samples.cell_mean(erase_intensity(samples.pressure, samples.slip_speed,
                                                  params), n)
    graphite = erase_step(graphite, intensity, dt, params)
    p_cell = samples.cell_mean(samples.pressure, n)
    damage = damage_step(damage, smoothed_pressure(p_cell, layout.grid.rows, layout.grid.cols,
                                                   params), dt, params)
    return np.concatenate([graphite, damage])


def percent_erased(state: np.ndarray, initial_graphite: np.ndarray) -> float:
    """Graphite removed over graphite at t = 0, in percent; NaN when there was none (nothing
    to erase is not an erased page)."""
    n = initial_graphite.shape[0]
    g0 = float(np.sum(initial_graphite))
    return 100.0 * (g0 - float(np.sum(state[:n]))) / g0 if g0 > 0 else float("nan")


def paper_damaged(state: np.ndarray, params: PencilParams) -> bool:
    """Whether any cell took the damage dose ``tear_damage_limit``."""
    n = state.shape[0] // 2
    return bool(np.any(state[n:] >= params.tear_damage_limit))


def fraction_invisible(state: np.ndarray, initial_graphite: np.ndarray,
                       params: PencilParams) -> float:
    """Fraction of the initially marked cells whose graphite is now below visibility; NaN
    when no cell was marked (which is not a success)."""
    n = initial_graphite.shape[0]
    marked = initial_graphite >= params.visible_graphite
    if not np.any(marked):
        return float("nan")
    return float(np.mean(state[:n][marked] < params.visible_graphite))


def marks_success(state: np.ndarray, initial_graphite: np.ndarray,
                  params: PencilParams) -> bool:
    """Marks completely erased (>= success_fraction of the marked cells invisible) and the
    paper not damaged."""
    return (fraction_invisible(state, initial_graphite, params) >= params.success_fraction
            and not paper_damaged(state, params))


def render_top_down(graphite: np.ndarray, layout: PencilLayout,
                    params: PencilParams | None = None) -> np.ndarray:
    """Grey top-down image of the sheet, uint8 (rows * k, cols * k), row 0 at the +y edge,
    column 0 at -x: 255 (1 - image_darkness G) per cell, k = image_pixels_per_cell."""
    params = params or PencilParams()
    g = np.asarray(graphite, dtype=float)[:layout.num_cells].reshape(layout.grid.rows,
                                                                     layout.grid.cols)
    grey = np.clip(255.0 * (1.0 - params.image_darkness * g), 0, 255)
    img = np.flipud(grey).astype(np.uint8)
    k = max(1, int(params.image_pixels_per_cell))
    return cv2.resize(img, (img.shape[1] * k, img.shape[0] * k), interpolation=cv2.INTER_NEAREST)


def dark_pixels(image: np.ndarray, threshold: float = 200.0) -> np.ndarray:
    """Mask of the marks in a grey (or BGR/RGB) top-down image: pixels darker than
    ``threshold`` (cv2.threshold, THRESH_BINARY_INV)."""
    img = np.asarray(image)
    if img.ndim == 3:
        img = cv2.cvtColor(img[..., :3], cv2.COLOR_RGB2GRAY)
    _, mask = cv2.threshold(img.astype(np.uint8), threshold - 1, 255, cv2.THRESH_BINARY_INV)
    return mask > 0


def percent_erased_from_images(initial_image: np.ndarray, final_image: np.ndarray,
                               threshold: float = 200.0) -> float:
    """The paper's image metric: the share of the initial image's dark pixels that are no
    longer dark in the final image, in percent."""
    before = dark_pixels(initial_image, threshold)
    after = dark_pixels(final_image, threshold)
    n0 = int(np.count_nonzero(before))
    if n0 == 0:
        return float("nan")
    return 100.0 * float(np.count_nonzero(before & ~after)) / n0


# ---------------------------------------------------------------------------------------
# Visuals.
# ---------------------------------------------------------------------------------------
TORN_LEVEL = -1


def visual_levels_grid(state: np.ndarray, layout: PencilLayout,
                       params: PencilParams) -> np.ndarray:
    """Per cell (rows, cols): 0 not drawn, 1..levels grey level of G, TORN_LEVEL torn."""
    n = layout.num_cells
    levels = max(1, int(params.visual_levels))
    g = state[:n]
    q = np.clip(np.ceil(g * levels - 1e-9), 1, levels).astype(int)
    q = np.where(g >= params.visible_graphite, q, 0)
    q = np.where(state[n:] >= params.tear_damage_limit, TORN_LEVEL, q)
    return q.reshape(layout.grid.rows, layout.grid.cols)


def merge_rectangles(levels: np.ndarray) -> list[tuple[int, int, int, int, int]]:
    """Rectangles (i0, i1, j0, j1, level), half-open rows [i0, i1) and columns [j0, j1),
    covering the non-zero cells: runs of one level in a row, merged with the identical run of
    the rows below."""
    rows, cols = levels.shape
    done = []
    open_rects = {}  # (j0, j1, level) -> i0
    for i in range(rows):
        row = levels[i]
        change = np.flatnonzero(np.diff(row)) + 1
        starts = np.concatenate([[0], change])
        ends = np.concatenate([change, [cols]])
        runs = {(int(a), int(b), int(row[a])) for a, b in zip(starts, ends) if row[a] != 0}
        for key in list(open_rects):
            if key not in runs:
                done.append((open_rects.pop(key), i, *key))
        for key in runs:
            open_rects.setdefault(key, i)
    done.extend((i0, rows, *key) for key, i0 in open_rects.items())
    return sorted(done)


def mark_rectangles(state: np.ndarray, layout: PencilLayout,
                    params: PencilParams) -> list[tuple[int, int, int, int, int]]:
    """The boxes to draw, at most ``visual_max_boxes`` (rows merged in pairs, fours, ... when
    needed; a merged cell takes the mean graphite and the worst damage)."""
    n = layout.num_cells
    rows, cols = layout.grid.rows, layout.grid.cols
    g = state[:n].reshape(rows, cols)
    d = state[n:].reshape(rows, cols)
    k = 1
    while True:
        r = -(-rows // k)
        pad = r * k - rows
        gk = np.pad(g, ((0, pad), (0, 0))).reshape(r, k, cols).mean(axis=1)
        dk = np.pad(d, ((0, pad), (0, 0))).reshape(r, k, cols).max(axis=1)
        coarse = PencilLayout(grid=dataclasses.replace(layout.grid, rows=r),
                              initial_graphite=np.zeros(r * cols))
        rects = merge_rectangles(visual_levels_grid(np.concatenate([gk.ravel(), dk.ravel()]),
                                                    coarse, params))
        if len(rects) <= int(params.visual_max_boxes) or k >= rows:
            return [(i0 * k, min(i1 * k, rows), j0, j1, lv) for i0, i1, j0, j1, lv in rects]
        k *= 2


def _rect_box(rect, layout: PencilLayout, params: PencilParams):
    """(X_WB, size) of the box of one rectangle."""
    i0, i1, j0, j1, level = rect
    grid = layout.grid
    h = grid.cell_size
    x = grid.x0 + 0.5 * (j0 + j1) * h
    y = grid.y0 + 0.5 * (i0 + i1) * h
    z = 0.5 * params.visual_thickness + 1e-4
    return (grid.X_WG @ RigidTransform([x, y, z]),
            ((j1 - j0) * h, (i1 - i0) * h, params.visual_thickness))


def _level_rgb(level: int, params: PencilParams):
    if level == TORN_LEVEL:
        return TORN_RGB
    g = level / max(1, int(params.visual_levels))
    return tuple(c * (1.0 - params.image_darkness * g) for c in PAPER_RGB)


def _level_meshes(state: np.ndarray, layout: PencilLayout, params: PencilParams) -> dict:
    """{geometry name: (level, rectangles)}: one mesh per grey level (and torn), named after
    its level and a digest of its rectangles, so an unchanged level keeps its name."""
    by_level = {}
    for rect in mark_rectangles(state, layout, params):
        by_level.setdefault(rect[4], []).append(rect)
    out = {}
    for level, rects in sorted(by_level.items()):
        digest = hashlib.sha1(repr(rects).encode()).hexdigest()[:16]
        out[f"{VISUAL_SOURCE_NAME}/level_{level}/{digest}"] = (level, rects)
    return out


def _level_instance(name, level, rects, layout: PencilLayout,
                    params: PencilParams) -> GeometryInstance:
    return colored_boxes([_rect_box(r, layout, params) for r in rects], name,
                         _level_rgb(level, params))


def register_marks_visuals(scene_graph, layout: PencilLayout, state: np.ndarray,
                           params: PencilParams):
    """Register the marks in the SceneGraph's model (before the diagram's context exists);
    returns the visual source id. The boxes of one grey level are one mesh (a renderer pays
    per geometry: 264 separate boxes cost the front camera about 20 ms a frame)."""
    source_id = scene_graph.RegisterSource(VISUAL_SOURCE_NAME)
    for name, (level, rects) in _level_meshes(state, layout, params).items():
        scene_graph.RegisterAnchoredGeometry(
            source_id, _level_instance(name, level, rects, layout, params))
    return source_id


def update_marks_visuals(scene_graph, sg_context, source_id, layout: PencilLayout,
                         state: np.ndarray, params: PencilParams) -> int:
    """Make the marks in the SceneGraph context match ``state``: re-register the grey levels
    whose boxes changed. Returns the number of level meshes removed plus added."""
    inspector = scene_graph.get_query_output_port().Eval(sg_context).inspector()
    drawn = {}
    for gid in inspector.GetGeometries(inspector.world_frame_id()):
        if inspector.BelongsToSource(gid, source_id):
            drawn[inspector.GetName(gid)] = gid
    wanted = _level_meshes(state, layout, params)
    changes = 0
    for name, gid in drawn.items():
        if name not in wanted:
            scene_graph.RemoveGeometry(sg_context, source_id, gid)
            changes += 1
    world = inspector.world_frame_id()
    for name, (level, rects) in wanted.items():
        if name not in drawn:
            scene_graph.RegisterGeometry(sg_context, source_id, world,
                                         _level_instance(name, level, rects, layout, params))
            changes += 1
    return changes


# ---------------------------------------------------------------------------------------
# The system.
# ---------------------------------------------------------------------------------------
class PencilMarks(ContactGridSystem):
    """The pencil marks on the notepad, erased by the eraser.

    ```
                              ┌─────────────┐
            contact_results ─►│             ├─► percent_erased  (1: 0..100)
                 body_poses ─►│ PencilMarks ├─► paper_damaged   (1: 0 or 1)
    body_spatial_velocities ─►│             ├─► success         (1: 0 or 1)
                              │             ├─► graphite        (N: G per cell)
                              │             ├─► damage          (N: D per cell [s])
                              └─────────────┘
    ```

    Inputs are the plant's ``get_contact_results_output_port()``, ``get_body_poses_output_port()``
    and ``get_body_spatial_velocities_output_port()``. The discrete state is [G (N), D (N)],
    updated every ``marks_update_period`` by :func:`marks_update` from the contacts between
    ``eraser_geometry_ids`` and ``notepad_geometry_ids``. ``X_WP`` is the pose of the paper
    frame (centre of the welded notepad's top surface, z out of the paper), ``paper_size`` its
    (x, y) extent [m]. With ``scene_graph`` the marks are registered for the cameras; refresh
    them with :meth:`UpdateVisuals` between ``AdvanceTo`` calls.
    """

    def __init__(self, plant, eraser_geometry_ids, notepad_geometry_ids, X_WP: RigidTransform,
                 paper_size, params: PencilParams | dict | None = None, scene_graph=None,
                 text: str = DEFAULT_TEXT):
        super().__init__()
        if not isinstance(params, PencilParams):
            params = PencilParams.from_params(params)
        self.params = params
        self.layout = make_pencil_layout(X_WP, paper_size, params, text)
        marked = int(np.count_nonzero(self.layout.initial_graphite >= params.visible_graphite))
        if marked == 0:  # success means erasing the marks: an empty page would pass unseen
            raise ValueError(
                f"eraser: no pencil marks at the start (text {text!r}, text_width "
                f"{params.text_width:g} m, visible_graphite {params.visible_graphite:g}): no "
                f"cell holds visible graphite, so there is nothing to erase; check "
                f"task_config.params")
        initial = initial_marks_state(self.layout)
        self._RegisterVisuals(
            scene_graph,
            lambda graph, state: register_marks_visuals(graph, self.layout, state, params), initial)
        band = params.marks_zone_height
        self._DeclareContactGrid(plant, eraser_geometry_ids, notepad_geometry_ids,
                                 self.layout.grid, params.marks_supersample, (-band, band),
                                 initial, params.marks_update_period)
        n = self.layout.num_cells
        ticket = self.state_ticket
        self.percent_erased_output = self.DeclareVectorOutputPort(
            "percent_erased", 1, self.CalcPercentErased, prerequisites_of_calc=ticket)
        self.paper_damaged_output = self.DeclareVectorOutputPort(
            "paper_damaged", 1, self.CalcPaperDamaged, prerequisites_of_calc=ticket)
        self.success_output = self.DeclareVectorOutputPort(
            "success", 1, self.CalcSuccess, prerequisites_of_calc=ticket)
        self.graphite_output = self.DeclareVectorOutputPort(
            "graphite", n, self.CalcGraphite, prerequisites_of_calc=ticket)
        self.damage_output = self.DeclareVectorOutputPort(
            "damage", n, self.CalcDamage, prerequisites_of_calc=ticket)

    def step_state(self, state, samples, dt):
        """:func:`marks_update`; the state is [G (N), D (N)]."""
        return marks_update(state, samples, self.layout, self.params, dt)

    def CalcPercentErased(self, context, output):
        output.SetAtIndex(0, percent_erased(self.get_state_vector(context),
                                            self.layout.initial_graphite))

    def CalcPaperDamaged(self, context, output):
        output.SetAtIndex(0, float(paper_damaged(self.get_state_vector(context), self.params)))

    def CalcSuccess(self, context, output):
        output.SetAtIndex(0, float(marks_success(self.get_state_vector(context),
                                                 self.layout.initial_graphite, self.params)))

    def CalcGraphite(self, context, output):
        output.SetFromVector(self.get_state_vector(context)[:self.layout.num_cells])

    def CalcDamage(self, context, output):
        output.SetFromVector(self.get_state_vector(context)[self.layout.num_cells:])

    def RenderTopDown(self, context) -> np.ndarray:
        """:func:`render_top_down` of the graphite in this system's context."""
        return render_top_down(self.get_state_vector(context), self.layout, self.params)

    def UpdateVisuals(self, root_context) -> int:
        """Redraw the marks from this system's state in ``root_context`` (the simulator's
        context); returns the number of boxes removed plus added. Call between AdvanceTo
        steps."""
        return self._UpdateVisuals(
            root_context, lambda graph, sg_context, source_id, state: update_marks_visuals(
                graph, sg_context, source_id, self.layout, state, self.params))

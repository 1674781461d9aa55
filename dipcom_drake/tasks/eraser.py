"""Task B: erasing the pencil word "OSX" from a notepad with a rubber eraser (R1; wrist + front).

The marks, the Archard-style erasing law and paper tearing are in
:mod:`dipcom_drake.tasks.pencil`. Metrics as in the paper: percentage erased (from the state and,
as the paper measured it, from the initial and final top-down images with OpenCV
thresholding) and success = marks completely erased (>= 99 % of the marked cells below
visibility) with the paper not damaged.

Task observation (what the demonstrator sees, 9 values): the paper's centre [x y z] in the
world, the fraction of the marks still visible, the box [x_min x_max y_min y_max] of the marks
still visible in the paper's frame (x along the word; a person sees where pencil is left), and
the paper's yaw in the world [rad].

Scene variation (``EraserVariation``): the notepad's place and yaw on the table, and what is
written: 2-4 letters drawn from ``LETTERS`` (``task_config.text`` fixes the word instead), the
word's place on the page, its stroke width and darkness.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, LeafSystem

from dipcom_drake.assets import PART_DIMENSIONS
from dipcom_drake.kinematics import rpy_deg_transform
from dipcom_drake.systems.contact_force import ContactForceMonitor
from dipcom_drake.tasks.base import (
    Task, connect_contact_inputs, metric_equals_one, object_body, visual_updater,
)
from dipcom_drake.tasks.expert import (
    ScriptedExpert, pose_from_obs, tcp_from_tool_tip, wrist_force, yaw_about_z,
)
from dipcom_drake.tasks.pencil import (
    DEFAULT_TEXT, PencilMarks, PencilParams, percent_erased_from_images, render_top_down,
    initial_marks_state,
)
from dipcom_drake.tasks.variation import check_ranges, make_randomize, shift_in_plane, unit_draws

PAPER_SIZE = PART_DIMENSIONS["notepad_size"][:2]
PAPER_TOP = PART_DIMENSIONS["notepad_top_height"]
VISUAL_UPDATE_PERIOD = 0.2
# Touch-down of the demonstrator: creep from CREEP_START above the paper at CREEP_SPEED until the
# wrist force exceeds TOUCH_FORCE (or the target is CREEP_LIMIT below the paper), then ramp the
# press over PRESS_RAMP. Faster touch-downs of the stiff rubber give 40-50 N impact spikes.
CREEP_START, CREEP_SPEED, CREEP_LIMIT = 0.005, 0.005, 0.004  # [m], [m/s], [m]
TOUCH_FORCE = 2.0  # [N]
PRESS_RAMP = 0.6  # [s]
STROKE_END_TOLERANCE, STROKE_END_TIMEOUT = 0.003, 1.5  # [m], [s]
# Letters a varied scene writes (capitals of cv2's Hershey simplex that read as pencil strokes).
LETTERS = "ACEHKLMNOSTUVXZ"
# Width of one letter of the word [m] (the paper's "OSX" is 0.11 m wide).
LETTER_WIDTH = 0.11 / 3
# The word keeps this far from the sheet's edges [m].
PAGE_MARGIN = 0.015


@dataclass
class EraserVariation:
    """Scene-variation ranges of the eraser task (``task_config.variation``; half widths of
    uniform draws): where the notepad lies and what is written on it."""

    # R1's start tcp, per world axis [m].
    arm_start: float = 0.03
    # The notepad's place on the table, per world axis x and y [m], and its yaw [deg].
    notepad_xy: float = 0.03
    notepad_yaw_deg: float = 15.0
    # Letters of the word: 3 + round(letters u), drawn from LETTERS (0: task_config.text, or
    # the paper's "OSX").
    letters: float = 1.0
    # The word's centre on the page, per paper axis [m] (kept PAGE_MARGIN inside the sheet).
    text_place: float = 0.02
    # Relative change of the pencil's stroke width.
    stroke_width: float = 0.2
    # How much lighter than full graphite the word may be written (darkness 1 - range (u+1)/2).
    darkness: float = 0.3

    def __post_init__(self):
        check_ranges(self)


def vary_scene(scenario, ranges: EraserVariation, rng) -> None:
    """The notepad's pose and the written word (make_randomize)."""
    dx, dy, yaw, n, px, py, width, dark = unit_draws(rng, 8)
    letters = rng.integers(0, len(LETTERS), size=5)
    shift_in_plane(scenario.objects["notepad"], ranges.notepad_xy * dx, ranges.notepad_xy * dy,
                   ranges.notepad_yaw_deg * yaw)
    params = scenario.task_config.params
    nominal = PencilParams.from_params(params)
    if ranges.letters > 0 and not scenario.task_config.text:
        count = int(np.clip(3 + np.round(ranges.letters * n), 1, len(letters)))
        scenario.task_config.text = "".join(LETTERS[i] for i in letters[:count])
        params["text_width"] = float(LETTER_WIDTH * count)
    if ranges.text_place > 0:
        text_width = params.get("text_width", nominal.text_width)
        room_x = max(0.0, 0.5 * PAPER_SIZE[0] - 0.5 * text_width - PAGE_MARGIN)
        room_y = max(0.0, 0.5 * PAPER_SIZE[1] - 0.5 * LETTER_WIDTH - PAGE_MARGIN)
        params["text_center_x"] = float(nominal.text_center_x
                                        + min(ranges.text_place, room_x) * px)
        params["text_center_y"] = float(nominal.text_center_y
                                        + min(ranges.text_place, room_y) * py)
    if ranges.stroke_width > 0:
        params["text_stroke_width"] = float(nominal.text_stroke_width
                                            * (1.0 + ranges.stroke_width * width))
    if ranges.darkness > 0:
        params["text_darkness"] = float(nominal.text_darkness
                                        * (1.0 - min(ranges.darkness, 0.6) * 0.5 * (dark + 1.0)))


class MarksObserver(LeafSystem):
    """What a person sees of the marks: visible fraction and where the visible ones are."""

    def __init__(self, marks: PencilMarks, X_WP: RigidTransform):
        super().__init__()
        layout = marks.layout
        self._visible = marks.params.visible_graphite
        self._marked = layout.initial_graphite >= self._visible
        self._xy_P = layout.grid.cell_centers()
        self._center = X_WP.translation()
        x_axis = X_WP.rotation().matrix()[:, 0]
        self._yaw = float(np.arctan2(x_axis[1], x_axis[0]))
        self.graphite_input = self.DeclareVectorInputPort("graphite", layout.num_cells)
        self.DeclareVectorOutputPort("task_observation", 9, self.Calc)

    def Calc(self, context, output: BasicVector):
        g = self.graphite_input.Eval(context)
        visible = self._marked & (g >= self._visible)
        fraction = visible.sum() / max(1, self._marked.sum())
        if visible.any():
            xy = self._xy_P[visible]
            box = [xy[:, 0].min(), xy[:, 0].max(), xy[:, 1].min(), xy[:, 1].max()]
        else:
            box = [0.0] * 4
        output.SetFromVector(np.concatenate([self._center, [fraction], box, [self._yaw]]))


def paper_frame(scenario) -> RigidTransform:
    obj = scenario.objects["notepad"]
    return rpy_deg_transform(obj.rpy_deg, obj.position) @ RigidTransform([0.0, 0.0, PAPER_TOP])


def add_systems(builder, cell) -> dict:
    scenario, plant, station = cell.scenario, cell.info.plant, cell.station
    notepad, eraser = object_body(cell, "notepad"), object_body(cell, "eraser")
    X_WP = paper_frame(scenario)
    marks = builder.AddNamedSystem(
        "pencil_marks",
        PencilMarks(plant, plant.GetCollisionGeometriesForBody(eraser),
                    plant.GetCollisionGeometriesForBody(notepad), X_WP, PAPER_SIZE,
                    params=scenario.task_config.params, scene_graph=cell.info.visual_scene_graphs,
                    text=scenario.task_config.text or DEFAULT_TEXT))
    connect_contact_inputs(builder, station, marks)
    observer = builder.AddNamedSystem("marks_observer", MarksObserver(marks, X_WP))
    builder.Connect(marks.graphite_output, observer.graphite_input)
    force = builder.AddNamedSystem("eraser_contact_force",
                                   ContactForceMonitor(plant, [eraser], [notepad]))
    builder.Connect(station.GetOutputPort("contact_results"), force.contact_results_input)
    cell.systems["pencil_marks"] = marks
    return {
        "percent_erased": marks.percent_erased_output,
        "paper_damaged": marks.paper_damaged_output,
        "success": marks.success_output,
        "task_observation": observer.GetOutputPort("task_observation"),
        "r1.contact_normal_force": force.GetOutputPort("normal_force"),
    }


def metrics(log) -> dict:
    marks: PencilMarks = log.cell.systems["pencil_marks"]
    context = marks.GetMyContextFromRoot(log.context)
    before = render_top_down(initial_marks_state(marks.layout), marks.layout, marks.params)
    after = marks.RenderTopDown(context)
    return {
        "percent_erased": float(log.signals["percent_erased"][-1, 0]),
        "percent_erased_image": float(percent_erased_from_images(
            before, after, marks.params.image_threshold)),
        "paper_damaged": float(log.signals["paper_damaged"][-1, 0]),
        "success": float(log.signals["success"][-1, 0]),
    }


class EraserExpert(ScriptedExpert):
    """Rub along the marks, lift, move back to the start of the stroke, repeat until they are
    gone.

    Strokes run along the word (the paper's x axis), over the box of the marks still visible,
    from one end past the other; the eraser's 50 mm side spans the word's height (the tool turns
    with the notepad's yaw). Styles, like three demonstrators:
      0: one lane through the middle of the visible marks, ~10 N, 0.08 m/s;
      1: lanes alternating 5 mm above and below the middle, ~11 N, 0.07 m/s;
      2: one lane, ~12 N, faster strokes 0.11 m/s.
    Within a style each episode draws what a person varies: the stroke direction (right to
    left three times in four), the press force and speed (+-10 %), which lane comes first; each
    stroke draws its own overshoot past the marks and its speed (+-15 %).
    Stiffness: high while lifted and moving back, low while rubbing (Table I modes).
    """

    PHASES = ("approach", "press", "rub", "lift", "return", "done")
    STYLES = (dict(force=10.0, speed=0.08, lane=0.0),
              dict(force=11.0, speed=0.07, lane=0.005),
              dict(force=12.0, speed=0.11, lane=0.0))

    def __init__(self, scenario, style, seed, dt):
        super().__init__(scenario, style, seed, dt)
        s = dict(self.STYLES[self.style % 3])
        r = self.rng
        self.force = s["force"] * r.uniform(0.9, 1.1)
        self.base_speed = s["speed"] * r.uniform(0.9, 1.1)
        self.lane = s["lane"] * float(r.choice([-1.0, 1.0]))
        self.direction = -1.0 if r.uniform() < 0.75 else 1.0  # -1: from +x toward -x
        self._draw_stroke()
        self.grasp = np.asarray(scenario.objects["eraser"].grasp_position, float)
        self.R_start = self.targets["r1"].R.copy()
        self.turn_rate = float(r.uniform(0.5, 0.9))  # [rad/s]
        self.strokes = 0
        self.stroke_y = None
        self.finished = False
        self.touch_time = None
        self.touch_z = None
        self.reach_time = None

    def _draw_stroke(self) -> None:
        self.overshoot = self.rng.uniform(0.01, 0.03)  # the stroke runs this far past the marks
        self.speed = self.base_speed * self.rng.uniform(0.85, 1.15)

    def _line_up(self, yaw: float) -> float:
        """Turns the target about the vertical toward the paper's yaw; returns what is left."""
        arm = self.targets["r1"]
        c, s = np.cos(yaw), np.sin(yaw)
        R_goal = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ self.R_start
        error = yaw_about_z(arm.R[:, 0], R_goal[:, 0])
        step = float(np.clip(error, -self.turn_rate * self.dt, self.turn_rate * self.dt))
        c, s = np.cos(step), np.sin(step)
        arm.R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ arm.R
        return abs(error - step)

    def act(self, t, obs):
        arm = self.targets["r1"]
        task = obs["task_observation"]
        center, top, yaw = task[:3], task[2], task[8]
        remaining, (x0, x1, y0, y1) = task[3], task[4:8]
        R_WP = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])

        def world(x, y, z):  # a point given in the paper's x-y, at height z
            return np.concatenate([center[:2] + R_WP @ np.array([x, y]), [z]])

        def along(p_W):  # the paper-x coordinate of a world point
            return float((R_WP.T @ (np.asarray(p_W)[:2] - center[:2]))[0])

        tcp = lambda p: tcp_from_tool_tip(p, arm.R, self.grasp)  # noqa: E731
        d = self.direction
        x_from = (x1 + self.overshoot) if d < 0 else (x0 - self.overshoot)
        x_to = (x0 - self.overshoot) if d < 0 else (x1 + self.overshoot)
        hover = top + 0.025
        turn_left = self._line_up(yaw)
        if self.stroke_y is None or self.phase == "return":
            sign = 1.0 if self.strokes % 2 == 0 else -1.0
            self.stroke_y = 0.5 * (y0 + y1) + sign * self.lane
        if remaining < 0.002 and self.phase not in ("lift", "done"):
            p_tcp, _ = pose_from_obs(obs, "r1")
            arm.position = p_tcp.copy()
            self.set_phase("lift", t)
            self.finished = True
        if self.phase == "approach":
            arm.stiffness = self.high["r1"].copy()
            goal = world(x_from, self.stroke_y, hover)
            if arm.move_toward(tcp(goal), 0.08, self.dt) < 1e-4 and t - self.phase_start > 0.2 \
                    and turn_left < np.radians(0.5):
                self.set_phase("press", t)
        elif self.phase == "press":
            arm.stiffness = self.low["r1"].copy()  # soft before touching, as a careful hand
            if self.touch_time is None:
                # Fast to a few mm above the paper, then creep until the wrist feels the touch
                # (a CREEP_SPEED touch-down keeps the impact spike of the stiff rubber near 10 N).
                above = tcp(world(x_from, self.stroke_y, top + CREEP_START))
                if arm.position[2] > above[2] + 1e-6:
                    arm.move_toward(above, 0.03, self.dt)
                else:
                    bottom = tcp(world(x_from, self.stroke_y, top - CREEP_LIMIT))
                    arm.move_toward(bottom, CREEP_SPEED, self.dt)
                    touching = wrist_force(obs, "r1") > TOUCH_FORCE
                    if touching or arm.position[2] <= bottom[2] + 1e-6:
                        self.touch_time, self.touch_z = t, arm.position[2]
            else:
                # Sink the target below the touch height over PRESS_RAMP seconds.
                ramp = min(1.0, (t - self.touch_time) / PRESS_RAMP)
                goal_z = tcp(np.array([0.0, 0.0, top - self.force / self.low["r1"][2]]))[2]
                arm.position[2] = self.touch_z + ramp * min(0.0, goal_z - self.touch_z)
                if ramp >= 1.0:
                    self.touch_time = None
                    self.set_phase("rub", t)
        elif self.phase == "rub":
            depth = self.force / self.low["r1"][2]
            goal = world(x_to, self.stroke_y, top - depth)
            p_tcp, _ = pose_from_obs(obs, "r1")
            if self.reach_time is None and arm.move_toward(tcp(goal), self.speed, self.dt) < 1e-4:
                self.reach_time = t
            # The soft arm trails its target by friction / K (~1 cm): the stroke ends when the
            # eraser itself has reached the end of the marks (a person watches the eraser).
            if self.reach_time is not None and (
                    d * along(p_tcp) >= d * along(arm.position) - STROKE_END_TOLERANCE
                    or t - self.reach_time > STROKE_END_TIMEOUT):
                self.reach_time = None
                arm.position = p_tcp.copy()  # relax onto the paper before stiffening
                self.strokes += 1
                self._draw_stroke()
                self.set_phase("lift", t)
        elif self.phase == "lift":
            if t - self.phase_start > 0.1:
                arm.stiffness = self.high["r1"].copy()
            goal = arm.position.copy()
            goal[2] = tcp(np.array([0.0, 0.0, hover]))[2]
            if arm.move_toward(goal, 0.1, self.dt) < 1e-4 and t - self.phase_start > 0.2:
                self.set_phase("done" if self.finished else "return", t)
        elif self.phase == "return":
            goal = world(x_from, self.stroke_y, hover)
            if arm.move_toward(tcp(goal), 0.15, self.dt) < 1e-4:
                self.set_phase("press", t)
        return self.action()


TASK = Task(name="eraser", add_systems=add_systems, metrics=metrics,
            make_expert=EraserExpert.for_scenario, task_observation_size=9,
            primary_metric="percent_erased",
            path_stats="lifts", between_steps=visual_updater("pencil_marks", VISUAL_UPDATE_PERIOD),
            # The marks completely erased and the paper not damaged, as in the paper.
            success=metric_equals_one("success"),
            # Eraser strokes over the notepad; the tcp is about 1.5 cm above the paper.
            workspace={"r1": ("notepad", (-0.15, -0.15, -0.04), (0.15, 0.15, 0.35))},
            params_class=PencilParams, demonstrations=60, title="B - Pencil eraser",
            randomize=make_randomize(EraserVariation, vary_scene),
            variation_class=EraserVariation,
            # The paper's Table "B - Pencil eraser task results".
            paper_results={"dipcom": {"mean": 77.32, "sd": 19.48, "success": 52.3},
                           "compact": {"mean": 26.0, "sd": 16.6, "success": 0.0}},
            paper_note="paper: 20 rollouts per policy; success = marks completely erased",
            paper_table="erased")

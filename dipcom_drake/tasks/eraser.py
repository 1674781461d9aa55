"""Task B: erasing the pencil word "OSX" from a notepad with a rubber eraser (R1; wrist + front).

The marks, the Archard-style erasing law and paper tearing are in
:mod:`dipcom_drake.tasks.pencil`. Metrics as in the paper: percentage erased (from the state and,
as the paper measured it, from the initial and final top-down images with OpenCV
thresholding) and success = marks completely erased (>= 99 % of the marked cells below
visibility) with the paper not damaged.

Task observation (what the demonstrator sees, 8 values): the paper's centre [x y z] in the
world, the fraction of the marks still visible, and the world-frame box [x_min x_max y_min
y_max] of the marks still visible (a person sees where pencil is left).
"""

from __future__ import annotations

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
    ScriptedExpert, pose_from_obs, tcp_from_tool_tip, wrist_force,
)
from dipcom_drake.tasks.pencil import (
    PencilMarks, PencilParams, percent_erased_from_images, render_top_down, initial_marks_state,
)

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


class MarksObserver(LeafSystem):
    """What a person sees of the marks: visible fraction and where the visible ones are."""

    def __init__(self, marks: PencilMarks, X_WP: RigidTransform):
        super().__init__()
        layout = marks.layout
        self._visible = marks.params.visible_graphite
        self._marked = layout.initial_graphite >= self._visible
        centers = layout.grid.cell_centers()
        points = np.column_stack([centers, np.zeros(len(centers))])
        self._xy_W = (X_WP.rotation().matrix() @ points.T).T[:, :2] + X_WP.translation()[:2]
        self._center = X_WP.translation()
        self.graphite_input = self.DeclareVectorInputPort("graphite", layout.num_cells)
        self.DeclareVectorOutputPort("task_observation", 8, self.Calc)

    def Calc(self, context, output: BasicVector):
        g = self.graphite_input.Eval(context)
        visible = self._marked & (g >= self._visible)
        fraction = visible.sum() / max(1, self._marked.sum())
        if visible.any():
            xy = self._xy_W[visible]
            box = [xy[:, 0].min(), xy[:, 0].max(), xy[:, 1].min(), xy[:, 1].max()]
        else:
            box = [self._center[0]] * 2 + [self._center[1]] * 2
        output.SetFromVector(np.concatenate([self._center, [fraction], box]))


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
                    params=scenario.task_config.params, scene_graph=cell.info.visual_scene_graphs))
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
    """Rub right to left along the marks, lift, move back right, repeat until they are gone.

    Strokes run along the word (the paper's x axis) from its right end (+x) to its left end,
    over the box of the marks still visible; the eraser's 50 mm side spans the word's height.
    Styles, like three demonstrators:
      0: one lane through the middle of the visible marks, ~10 N, 0.08 m/s;
      1: lanes alternating 5 mm above and below the middle, ~11 N, 0.07 m/s;
      2: one lane, ~12 N, faster strokes 0.11 m/s.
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
        self.speed = s["speed"] * r.uniform(0.9, 1.1)
        self.lane = s["lane"]
        self.overshoot = r.uniform(0.015, 0.03)  # strokes run this far past the marks [m]
        self.grasp = np.asarray(scenario.objects["eraser"].grasp_position, float)
        self.strokes = 0
        self.stroke_y = None
        self.finished = False
        self.touch_time = None
        self.touch_z = None
        self.reach_time = None

    def act(self, t, obs):
        arm = self.targets["r1"]
        task = obs["task_observation"]
        top = task[2]
        remaining, (x0, x1, y0, y1) = task[3], task[4:8]
        tcp = lambda p: tcp_from_tool_tip(p, arm.R, self.grasp)  # noqa: E731
        x_right, x_left = x1 + self.overshoot, x0 - self.overshoot
        hover = top + 0.025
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
            goal = np.array([x_right, self.stroke_y, hover])
            if arm.move_toward(tcp(goal), 0.08, self.dt) < 1e-4 and t - self.phase_start > 0.2:
                self.set_phase("press", t)
        elif self.phase == "press":
            arm.stiffness = self.low["r1"].copy()  # soft before touching, as a careful hand
            if self.touch_time is None:
                # Fast to a few mm above the paper, then creep until the wrist feels the touch
                # (a CREEP_SPEED touch-down keeps the impact spike of the stiff rubber near 10 N).
                above = tcp(np.array([x_right, self.stroke_y, top + CREEP_START]))
                if arm.position[2] > above[2] + 1e-6:
                    arm.move_toward(above, 0.03, self.dt)
                else:
                    bottom = tcp(np.array([x_right, self.stroke_y, top - CREEP_LIMIT]))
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
            goal = np.array([x_left, self.stroke_y, top - depth])
            p_tcp, _ = pose_from_obs(obs, "r1")
            if self.reach_time is None and arm.move_toward(tcp(goal), self.speed, self.dt) < 1e-4:
                self.reach_time = t
            # The soft arm trails its target by friction / K (~1 cm): the stroke ends when the
            # eraser itself has reached the end of the marks (a person watches the eraser).
            if self.reach_time is not None and (
                    p_tcp[0] <= arm.position[0] + STROKE_END_TOLERANCE
                    or t - self.reach_time > STROKE_END_TIMEOUT):
                self.reach_time = None
                arm.position = p_tcp.copy()  # relax onto the paper before stiffening
                self.strokes += 1
                self.set_phase("lift", t)
        elif self.phase == "lift":
            if t - self.phase_start > 0.1:
                arm.stiffness = self.high["r1"].copy()
            goal = arm.position.copy()
            goal[2] = tcp(np.array([0.0, 0.0, hover]))[2]
            if arm.move_toward(goal, 0.1, self.dt) < 1e-4 and t - self.phase_start > 0.2:
                self.set_phase("done" if self.finished else "return", t)
        elif self.phase == "return":
            goal = np.array([x_right, self.stroke_y, hover])
            if arm.move_toward(tcp(goal), 0.15, self.dt) < 1e-4:
                self.set_phase("press", t)
        return self.action()


TASK = Task(name="eraser", add_systems=add_systems, metrics=metrics,
            make_expert=EraserExpert.for_scenario, task_observation_size=8,
            primary_metric="percent_erased",
            path_stats="lifts", between_steps=visual_updater("pencil_marks", VISUAL_UPDATE_PERIOD),
            # The marks completely erased and the paper not damaged, as in the paper.
            success=metric_equals_one("success"),
            # Eraser strokes over the notepad; the tcp is about 1.5 cm above the paper.
            workspace={"r1": ("notepad", (-0.15, -0.15, -0.04), (0.15, 0.15, 0.35))},
            params_class=PencilParams, demonstrations=60, title="B - Pencil eraser",
            # The paper's Table "B - Pencil eraser task results".
            paper_results={"dipcom": {"mean": 77.32, "sd": 19.48, "success": 52.3},
                           "compact": {"mean": 26.0, "sd": 16.6, "success": 0.0}},
            paper_note="paper: 20 rollouts per policy; success = marks completely erased",
            paper_table="erased")

"""Tasks C and D: bimanual peg insertion (round and cuboid peg, 2 mm tolerance).

R1 holds the peg, R2 holds the mating part (hole up). Success as in the paper: the peg is
inserted (here: to at least 90 % of the hole depth), released (gripper open) and still inserted
1 s later.

Task observation (what a person sees, 18 values): the mating part's pose [p 3, R 6-D 6] and the
peg's pose [p 3, R 6-D 6] in the world.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from dipcom_drake.assets import PART_DIMENSIONS
from dipcom_drake.kinematics import pose_to_vector9
from dipcom_drake.layout import POSITION, ROT6D, r6_to_matrix
from dipcom_drake.systems.contact_force import ContactForceMonitor
from dipcom_drake.tasks.base import Task, metric_equals_one, object_body
from dipcom_drake.tasks.expert import ScriptedExpert, tcp_from_tool_tip, yaw_about_z
from dipcom_drake.tasks.variation import (
    check_ranges, make_randomize, move_grasp_along_tool, move_in_grasp, unit_draws,
    yawed_rpy_deg,
)

HOLE_DEPTH = PART_DIMENSIONS["hole_depth"]
SUCCESS_DEPTH_FRACTION = 0.9
# Inserted means IN the hole: the tip no deeper than the floor (plus contact penetration) and
# within the bore's clearance of its axis (a dropped peg below the part is not inserted).
DEPTH_TOLERANCE = 0.003
LATERAL_TOLERANCE = 0.002
# The peg counts as released when the gripper opened this much wider than the peg.
RELEASE_MARGIN = 0.008
# Inserted must still hold this long after the release [s].
HOLD_AFTER_RELEASE = 1.0


@dataclass
class InsertionVariation:
    """Scene-variation ranges of the insertion tasks (``task_config.variation``; half widths of
    uniform draws): where a person puts the parts differently each time."""

    # Every active arm's start tcp, per world axis [m].
    arm_start: float = 0.03
    # R2's start turned about the vertical [deg] (the mating part turns with it).
    r2_start_yaw_deg: float = 15.0
    # The mating part's place in R2's hand: slid along the fingers (the part's y axis,
    # horizontal) [m] and along the hole axis [m].
    part_in_hand: float = 0.015
    part_height_in_hand: float = 0.005
    # R1's grasp height on the peg, along the tool axis [m].
    peg_grasp_height: float = 0.003

    def __post_init__(self):
        check_ranges(self)


def vary_scene(scenario, ranges: InsertionVariation, rng) -> None:
    """R2's start yaw, the part in R2's hand and R1's grasp on the peg (make_randomize)."""
    yaw, slide, height, grasp = unit_draws(rng, 4)
    if ranges.r2_start_yaw_deg > 0:
        r2 = scenario.arm("r2")
        r2.initial_tcp_rpy_deg = yawed_rpy_deg(r2.initial_tcp_rpy_deg,
                                               ranges.r2_start_yaw_deg * yaw)
    if ranges.part_in_hand > 0 or ranges.part_height_in_hand > 0:
        move_in_grasp(scenario.objects["hole_block"],
                      [0.0, ranges.part_in_hand * slide, ranges.part_height_in_hand * height])
    if ranges.peg_grasp_height > 0:
        move_grasp_along_tool(scenario.objects["peg"], ranges.peg_grasp_height * grasp)


class InsertionMonitor(LeafSystem):
    """Peg depth in the mating part and the task observation.

    ```
                 ┌──────────────────┐
    body_poses ─►│ InsertionMonitor ├─► insertion_depth (1) [m], -z of the peg tip in the part
                 └──────────────────┘─► lateral_error   (1) [m], peg tip off the hole axis
                                     ─► task_observation (18)
    ```
    """

    def __init__(self, plant, peg_body, block_body):
        super().__init__()
        self._peg = int(peg_body.index())
        self._block = int(block_body.index())
        self.body_poses_input = self.DeclareAbstractInputPort(
            "body_poses", plant.get_body_poses_output_port().Allocate())
        self.DeclareVectorOutputPort("insertion_depth", 1, self.CalcDepth)
        self.DeclareVectorOutputPort("lateral_error", 1, self.CalcLateral)
        self.DeclareVectorOutputPort("task_observation", 18, self.CalcObservation)

    def _tip_in_block(self, context):
        poses = self.body_poses_input.Eval(context)
        return poses[self._block].inverse() @ poses[self._peg].translation()

    def CalcDepth(self, context, output: BasicVector):
        output.SetFromVector([-self._tip_in_block(context)[2]])

    def CalcLateral(self, context, output: BasicVector):
        p = self._tip_in_block(context)
        output.SetFromVector([float(np.hypot(p[0], p[1]))])

    def CalcObservation(self, context, output: BasicVector):
        poses = self.body_poses_input.Eval(context)
        output.SetFromVector(np.concatenate([pose_to_vector9(poses[self._block]),
                                             pose_to_vector9(poses[self._peg])]))


def add_systems(builder, cell) -> dict:
    plant = cell.info.plant
    station = cell.station
    peg, block = object_body(cell, "peg"), object_body(cell, "hole_block")
    monitor = builder.AddNamedSystem("insertion_monitor", InsertionMonitor(plant, peg, block))
    builder.Connect(station.GetOutputPort("body_poses"), monitor.body_poses_input)
    force = builder.AddNamedSystem("peg_contact_force", ContactForceMonitor(plant, [peg], [block]))
    builder.Connect(station.GetOutputPort("contact_results"), force.contact_results_input)
    return {
        "insertion_depth": monitor.GetOutputPort("insertion_depth"),
        "lateral_error": monitor.GetOutputPort("lateral_error"),
        "task_observation": monitor.GetOutputPort("task_observation"),
        "r1.contact_normal_force": force.GetOutputPort("normal_force"),
    }


def insertion_success(times, depth, r1_width, peg_width, lateral=None) -> dict:
    """The paper's success from logged signals: inserted (>= 90 % of the depth, not below the
    floor, within the bore), released, and still inserted 1 s after the release (and at the
    end). `lateral` is the tip's distance from the hole axis [m] (None: not checked).

    ``max_insertion_depth_mm`` is the deepest the tip went while within the bore's clearance of
    the hole axis (negative: still above the entrance), NaN when the tip never was: a depth that
    was never measured, not a number to average."""
    times, depth, r1_width = map(np.asarray, (times, depth, r1_width))
    lateral = np.zeros_like(depth) if lateral is None else np.asarray(lateral)
    inserted = ((depth >= SUCCESS_DEPTH_FRACTION * HOLE_DEPTH)
                & (depth <= HOLE_DEPTH + DEPTH_TOLERANCE) & (lateral <= LATERAL_TOLERANCE))
    released = r1_width >= peg_width + RELEASE_MARGIN
    idx = np.flatnonzero(released)
    release_time = float(times[idx[0]]) if len(idx) else None
    held = False
    if release_time is not None:
        after = times >= release_time + HOLD_AFTER_RELEASE
        held = bool(after.any() and inserted[after].all() and inserted[idx[0]])
    in_hole = np.where(lateral <= LATERAL_TOLERANCE, np.minimum(depth, HOLE_DEPTH), -np.inf)
    return {
        "success": float(held),
        "max_insertion_depth_mm": (float(1000 * in_hole.max()) if np.isfinite(in_hole).any()
                                   else float("nan")),
        "final_insertion_depth_mm": float(1000 * depth[-1]),
        "final_lateral_error_mm": float(1000 * lateral[-1]),
        "released": float(release_time is not None),
        "release_time_s": release_time if release_time is not None else float("nan"),
    }


class InsertionExpert(ScriptedExpert):
    """Align, insert compliantly (with a spiral search when it does not go in), release, retract.

    Styles, like three demonstrators:
      0: R1 brings the peg to the part (R2 keeps it still), straight approach from above;
      1: R2 raises the part to meet the peg (R1 waits above), then R1 inserts;
      2: both arms move to a meeting point, R1 approaching along an arc from the side.
    Stiffness: both arms high while moving freely; R1 switches to low for the insertion; R2
    switches to high while R1 pushes (it braces the part).
    """

    PHASES = ("approach", "align", "insert", "search", "release", "retract", "done")

    def __init__(self, scenario, style, seed, dt):
        super().__init__(scenario, style, seed, dt)
        self.peg_grasp = np.asarray(scenario.objects["peg"].grasp_position, float)
        self.peg_width = scenario.objects["peg"].grasp_width
        self.speed = float(self.rng.uniform(0.05, 0.08))
        self.push_depth = float(self.rng.uniform(0.006, 0.010))  # beyond the hole floor [m]
        self.meet_height = float(self.rng.uniform(0.22, 0.26))
        # A person eyeballs the opening: the aim is off by up to 1.5 mm (1 mm is the clearance),
        # so some insertions land on the rim and need the search.
        self.aim_error = self.rng.uniform(-0.0015, 0.0015, size=2)
        # Per episode, as a person would vary them: how high above the opening the peg stops
        # before going down, the side and size of style 2's detour, the search's turn rate.
        self.approach_height = float(self.rng.uniform(0.02, 0.04))
        self.detour = np.array([float(self.rng.uniform(-0.015, 0.015)),
                                float(self.rng.choice([-1.0, 1.0]) * self.rng.uniform(0.03, 0.05)),
                                float(self.rng.uniform(0.03, 0.05))])
        self.search_rate = float(self.rng.uniform(1.2, 1.8))  # turns per second
        # A square peg turns about the vertical to line up with the square hole (yaw wrapped to
        # +-45 deg); the round peg needs no turn.
        self.square = scenario.task == "peg_cuboid"
        self.turn_rate = float(self.rng.uniform(0.4, 0.7))  # [rad/s]
        self.search_angle = 0.0
        self.via_reached = False
        self.best_depth = -1.0
        self.stall_time = 0.0

    def _line_up(self, R_hole, R_peg, dt) -> None:
        """Turns R1's target about the vertical toward the hole's yaw (square peg only)."""
        if not self.square:
            return
        error = yaw_about_z(R_peg[:, 0], R_hole[:, 0])
        error = (error + np.pi / 4) % (np.pi / 2) - np.pi / 4
        r1 = self.targets["r1"]
        step = float(np.clip(error, -self.turn_rate * dt, self.turn_rate * dt))
        c, s = np.cos(step), np.sin(step)
        r1.R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ r1.R

    def act(self, t, obs):
        dt = self.dt
        r1, r2 = self.targets["r1"], self.targets["r2"]
        task = obs["task_observation"]
        p_hole, R_hole = task[POSITION], r6_to_matrix(task[ROT6D])
        axis = R_hole[:, 2]  # out of the hole
        p_hole = p_hole + self.aim_error[0] * R_hole[:, 0] + self.aim_error[1] * R_hole[:, 1]
        p_tip = task[9:12]
        R_peg = r6_to_matrix(task[12:18])
        depth = float(-(p_tip - p_hole) @ axis)
        above = lambda h: p_hole + h * axis  # noqa: E731
        goal_tcp = lambda p: tcp_from_tool_tip(p, r1.R, self.peg_grasp)  # noqa: E731

        if self.phase in ("approach", "align"):
            self._line_up(R_hole, R_peg, dt)
        if self.phase == "approach":
            r1.stiffness, r2.stiffness = self.high["r1"].copy(), self.high["r2"].copy()
            if self.style == 1:
                # R2 raises the part toward the peg; R1 waits.
                lift_goal = r2.position + np.array([0.0, 0.0, 0.0])
                lift_goal[2] = self.meet_height - 0.025 - 0.06
                r2.move_toward(lift_goal, self.speed, dt)
            elif self.style == 2:
                meet = r2.position.copy()
                meet[2] = 0.5 * (r2.position[2] + self.meet_height - 0.085)
                r2.move_toward(meet, 0.5 * self.speed, dt)
            goal = goal_tcp(above(self.approach_height))
            if self.style == 2 and not self.via_reached:
                # Come in along a detour from the side, above the part.
                via = goal + self.detour
                if r1.move_toward(via, self.speed, dt) < 1e-4:
                    self.via_reached = True
                return self.action()
            remaining = r1.move_toward(goal, self.speed, dt)
            if remaining < 1e-4 and np.linalg.norm(r1.position - goal) < 1e-3 \
                    and t - self.phase_start > 0.5:
                self.set_phase("align", t)
        elif self.phase == "align":
            # Track the part as seen (it may have moved), go down to just above the opening.
            remaining = r1.move_toward(goal_tcp(above(0.004)), 0.5 * self.speed, dt)
            if remaining < 1e-4 and t - self.phase_start > 0.3:
                self.set_phase("insert", t)
                self.best_depth, self.stall_time = depth, t
        elif self.phase in ("insert", "search"):
            r1.stiffness = self.low["r1"].copy()
            r2.stiffness = self.high["r2"].copy()
            target_tip = above(-(HOLE_DEPTH + self.push_depth))
            if self.phase == "search":
                # Spiral in the plane of the opening, radius growing to 2 mm.
                self.search_angle += 2 * np.pi * self.search_rate * dt
                radius = min(0.002, 0.0004 * self.search_angle / (2 * np.pi))
                ex, ey = R_hole[:, 0], R_hole[:, 1]
                target_tip = target_tip + radius * (np.cos(self.search_angle) * ex
                                                    + np.sin(self.search_angle) * ey)
                target_tip = target_tip + (HOLE_DEPTH + self.push_depth - 0.006) * axis \
                    if depth < 0.002 else target_tip
            r1.move_toward(goal_tcp(target_tip), 0.02, dt)
            if depth > self.best_depth + 0.001:
                self.best_depth, self.stall_time = depth, t
            if depth >= 0.97 * HOLE_DEPTH or (depth >= 0.92 * HOLE_DEPTH
                                              and t - self.stall_time > 0.5):
                self.set_phase("release", t)
            elif self.phase == "insert" and t - self.stall_time > 1.0 and depth < 0.5 * HOLE_DEPTH:
                self.set_phase("search", t)
        elif self.phase == "release":
            r1.width = min(0.085, self.peg_width + 0.03)
            if t - self.phase_start > 0.6:
                self.set_phase("retract", t)
        elif self.phase == "retract":
            r1.stiffness = self.high["r1"].copy()
            goal = r1.position.copy()
            goal[2] = max(goal[2], p_hole[2] + 0.14)
            if r1.move_toward(goal, self.speed, dt) < 1e-4:
                self.set_phase("done", t)
        return self.action()


def metrics(log) -> dict:
    """Metrics of an episode log (see dipcom_drake.episode_log.EpisodeLog)."""
    return insertion_success(log.times, log.signals["insertion_depth"][:, 0],
                             log.obs["r1.gripper_width"][:, 0],
                             log.scenario.objects["peg"].grasp_width,
                             lateral=log.signals["lateral_error"][:, 0])


# Success: the peg went in to 90 % of the depth, was released and stayed in for 1 s
# (insertion_success).
SUCCESS = metric_equals_one("success")
# R1 brings the peg over R2's mating part and pushes it in; R2 moves the part toward R1: boxes
# around each arm's start tcp.
WORKSPACE = {"r1": ("start", (-0.15, -0.15, -0.17), (0.15, 0.15, 0.15)),
             "r2": ("start", (-0.15, -0.15, -0.10), (0.15, 0.15, 0.15))}
# The paper's note for both insertion tasks (Table "Success rate for bimanual insertion tasks").
PAPER_NOTE = "paper: success = peg inserted and released (2 mm tolerance)"

TASK_ROUND = Task(name="peg", add_systems=add_systems, metrics=metrics,
                  make_expert=InsertionExpert.for_scenario, task_observation_size=18,
                  primary_metric="success", success=SUCCESS, workspace=WORKSPACE,
                  randomize=make_randomize(InsertionVariation, vary_scene),
                  variation_class=InsertionVariation,
                  demonstrations=60, title="C - Bimanual round peg insertion",
                  paper_results={"dipcom": {"success": 100.0}, "compact": {"success": 100.0}},
                  paper_note=PAPER_NOTE, paper_table="success")
TASK_CUBOID = Task(name="peg_cuboid", add_systems=add_systems, metrics=metrics,
                   make_expert=InsertionExpert.for_scenario, task_observation_size=18,
                   primary_metric="success", success=SUCCESS, workspace=WORKSPACE,
                   randomize=make_randomize(InsertionVariation, vary_scene),
                   variation_class=InsertionVariation,
                   demonstrations=60, title="D - Bimanual cuboid peg insertion",
                   paper_results={"dipcom": {"success": 95.0}, "compact": {"success": 95.0}},
                   paper_note=PAPER_NOTE, paper_table="success")

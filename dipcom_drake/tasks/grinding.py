"""Task A: powder grinding with a pestle in a mortar (R1, wrist camera).

The powder bed and its comminution law are in :mod:`dipcom_drake.tasks.powder`; the metric is
the percentage of fine powder by mass at the end of the episode (the paper's humans: 76.67 %).

Task observation (what the demonstrator sees, 4 values): the mortar's centre at its inner floor
[x y z] in the world and the fine-powder percentage (a person looks at the powder whenever the
pestle is lifted out). The demonstrator grinds in cycles until the episode ends, as the paper's
demonstrators did, whatever it sees. "success" (for flagging demonstrations) is reaching
SUCCESS_PERCENT_FINE; the paper reports grinding by the percentage alone.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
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
from dipcom_drake.tasks.powder import PowderBed, PowderParams
from dipcom_drake.tasks.variation import check_ranges, make_randomize, shift_in_plane, unit_draws

FLOOR = PART_DIMENSIONS["mortar_inner_floor_height"]
BOWL_R = PART_DIMENSIONS["mortar_inner_radius"]
RIM = PART_DIMENSIONS["mortar_rim_height"]
VISUAL_UPDATE_PERIOD = 0.2
# Largest lead of the hand ahead of the pestle [m]; more drives the pestle up the bowl wall.
MAX_LEAD = 0.035
# Descent into the mortar: the last SLOW_ZONE [m] above the grinding start at SLOW_SPEED [m/s].
SLOW_ZONE, SLOW_SPEED = 0.012, 0.025
# Settling into the powder: lower at SETTLE_SPEED [m/s] from 4 mm above until the wrist feels
# more than TOUCH_FORCE [N] of contact (an untared sensor also reads the pestle's 2 N weight,
# PESTLE_READING), then press in over PRESS_RAMP [s].
SETTLE_SPEED, TOUCH_FORCE, PRESS_RAMP = 0.01, 2.0, 0.6
PESTLE_READING = 2.0
# An episode "succeeds" when it reaches the target for the demonstrators [% fine].
SUCCESS_PERCENT_FINE = 70.0


@dataclass
class GrindingVariation:
    """Scene-variation ranges of grinding (``task_config.variation``; half widths of uniform
    draws): where a person sets the mortar down and how much of which powder goes in."""

    # R1's start tcp, per world axis [m].
    arm_start: float = 0.03
    # The mortar's place on the table, per world axis x and y [m].
    mortar_xy: float = 0.03
    # Relative change of the powder amount (the disc's area: its radius times sqrt(1 + a u)).
    powder_amount: float = 0.2
    # Relative change of how easily the grains break (the comminution rate times 1 + g u).
    powder_grain: float = 0.2

    def __post_init__(self):
        check_ranges(self)


def vary_scene(scenario, ranges: GrindingVariation, rng) -> None:
    """The mortar's place and the powder (make_randomize)."""
    dx, dy, amount, grain = unit_draws(rng, 4)
    if ranges.mortar_xy > 0:
        shift_in_plane(scenario.objects["mortar"], ranges.mortar_xy * dx, ranges.mortar_xy * dy)
    params = scenario.task_config.params
    nominal = PowderParams.from_params(params)
    if ranges.powder_amount > 0:
        params["powder_radius"] = float(nominal.powder_radius
                                        * np.sqrt(1.0 + ranges.powder_amount * amount))
    if ranges.powder_grain > 0:
        params["grind_rate"] = float(nominal.grind_rate * (1.0 + ranges.powder_grain * grain))


class GrindingObserver(LeafSystem):
    """Task observation: mortar floor centre (3) and percent fine (1)."""

    def __init__(self, floor_center_W):
        super().__init__()
        self._center = np.asarray(floor_center_W, float)
        self.fine_input = self.DeclareVectorInputPort("fine_fraction", 1)
        self.DeclareVectorOutputPort("task_observation", 4, self.Calc)

    def Calc(self, context, output: BasicVector):
        output.SetFromVector(np.concatenate([self._center,
                                             100.0 * self.fine_input.Eval(context)]))


def add_systems(builder, cell) -> dict:
    scenario, plant, station = cell.scenario, cell.info.plant, cell.station
    mortar, pestle = object_body(cell, "mortar"), object_body(cell, "pestle")
    obj = scenario.objects["mortar"]
    X_WM = rpy_deg_transform(obj.rpy_deg, obj.position)
    initial_fine = 100.0 * PowderParams.from_params(scenario.task_config.params).initial_fine_fraction
    if initial_fine >= SUCCESS_PERCENT_FINE:  # success means grinding: a done start passes unseen
        raise ValueError(
            f"grinding: task_config.params.initial_fine_fraction "
            f"{initial_fine / 100.0:g} starts with {initial_fine:g} % fine powder, at or above "
            f"the {SUCCESS_PERCENT_FINE:g} % a successful episode reaches, so there is nothing "
            f"to grind; use a value below {SUCCESS_PERCENT_FINE / 100.0:g}")
    bed = builder.AddNamedSystem(
        "powder_bed",
        PowderBed(plant, plant.GetCollisionGeometriesForBody(pestle),
                  plant.GetCollisionGeometriesForBody(mortar), X_WM, FLOOR,
                  params=scenario.task_config.params, scene_graph=cell.info.visual_scene_graphs))
    connect_contact_inputs(builder, station, bed)
    observer = builder.AddNamedSystem("grinding_observer",
                                      GrindingObserver(X_WM @ np.array([0.0, 0.0, FLOOR])))
    builder.Connect(bed.fine_fraction_output, observer.fine_input)
    force = builder.AddNamedSystem("pestle_contact_force",
                                   ContactForceMonitor(plant, [pestle], [mortar]))
    builder.Connect(station.GetOutputPort("contact_results"), force.contact_results_input)
    cell.systems["powder_bed"] = bed
    return {
        "fine_fraction": bed.fine_fraction_output,
        "task_observation": observer.GetOutputPort("task_observation"),
        "r1.contact_normal_force": force.GetOutputPort("normal_force"),
    }


def metrics(log) -> dict:
    fine = log.signals["fine_fraction"][:, 0]
    percent = float(100.0 * fine[-1]) if len(fine) else 0.0
    return {"percent_fine": percent, "success": float(percent >= SUCCESS_PERCENT_FINE)}


def bowl_surface_height(r: float) -> float:
    """Height of the bowl's inner surface above the mortar origin at radius r (hemisphere)."""
    r = min(abs(r), BOWL_R - 1e-4)
    return FLOOR + BOWL_R - np.sqrt(BOWL_R ** 2 - r ** 2)


class GrindingExpert(ScriptedExpert):
    """Press the pestle into the powder, circle a few seconds, lift out to look, repeat.

    Styles, like three demonstrators:
      0: mostly clockwise circles, radius 12 mm, ~16 N, 9 s of grinding per cycle;
      1: mostly counter-clockwise circles, radius 10 mm, ~16 N, 9 s;
      2: mostly clockwise ellipses 14 x 9 mm, ~15 N, 10 s.
    Within a style each episode draws what a person varies: the direction (the style's own
    three times in four), the circle's size (+-20 %), the press force (+-15 %), the speed; and
    each cycle draws its own grinding time (+-30 %) and how long it looks before going back in,
    so the lifts follow no fixed timer.
    Stiffness: high while moving freely and lifted, low while pressing in the powder (the
    paper's Table I modes). The press depth is the desired force over the low z stiffness: the
    target goes that far below the powder, the compliance does the rest.
    """

    PHASES = ("approach", "descend", "grind", "lift", "look")

    STYLES = (
        dict(direction=-1.0, rx=0.012, ry=0.012, force=16.0, grind_time=9.0),
        dict(direction=1.0, rx=0.010, ry=0.010, force=16.0, grind_time=9.0),
        dict(direction=-1.0, rx=0.014, ry=0.009, force=15.0, grind_time=10.0),
    )

    def __init__(self, scenario, style, seed, dt):
        super().__init__(scenario, style, seed, dt)
        s = dict(self.STYLES[self.style % 3])
        r = self.rng
        self.direction = s["direction"] * (1.0 if r.uniform() < 0.75 else -1.0)
        size = r.uniform(0.8, 1.2)
        self.rx = s["rx"] * size * r.uniform(0.95, 1.05)
        self.ry = s["ry"] * size * r.uniform(0.95, 1.05)
        self.force = s["force"] * r.uniform(0.85, 1.15)
        self.base_grind_time = s["grind_time"]
        self.grind_time = self.base_grind_time * r.uniform(0.7, 1.3)
        self.look_time = r.uniform(0.6, 1.6)
        self.speed = r.uniform(0.085, 0.11)  # tip speed along the path [m/s]
        self.grasp = np.asarray(scenario.objects["pestle"].grasp_position, float)
        self.touch_force = TOUCH_FORCE + (0.0 if scenario.wrench_sensor.tare else PESTLE_READING)
        self.angle = r.uniform(0, 2 * np.pi)
        self.cycles = 0
        self.touch_time, self.sink = None, 0.0  # settling into the powder (grind phase)
        # Initial lead of the target outside the pestle's circle, adapted while grinding: a
        # quarter of the press force over the stiffness (with the error-damped controller the
        # arm needs no more to drag the pestle; half of it made the pestle ride up the wall,
        # 40 N peaks on the 14 mm ellipse).
        self.lead = 0.25 * self.force / self.low["r1"][0]



    def act(self, t, obs):
        arm = self.targets["r1"]
        center = obs["task_observation"][:3]  # floor centre in the world
        above = center + np.array([0.0, 0.0, RIM - FLOOR + 0.035])
        tcp = lambda p: tcp_from_tool_tip(p, arm.R, self.grasp)  # noqa: E731
        if self.phase == "approach":
            arm.stiffness = self.high["r1"].copy()
            if arm.move_toward(tcp(above), 0.08, self.dt) < 1e-4 and t - self.phase_start > 0.3:
                self.set_phase("descend", t)
        elif self.phase == "descend":
            arm.stiffness = self.high["r1"].copy()
            start = center + np.array([self.rx * np.cos(self.angle),
                                       self.ry * np.sin(self.angle), 0.0])
            start[2] = center[2] + bowl_surface_height(np.hypot(start[0] - center[0],
                                                                start[1] - center[1])) - FLOOR
            goal = start + np.array([0.0, 0.0, 0.004])
            # Fast to SLOW_ZONE above the goal, then slowly: the pestle on the hard bowl gives
            # 40-80 N impact spikes when it lands at the fast speed.
            speed = 0.1 if arm.position[2] > tcp(goal)[2] + SLOW_ZONE else SLOW_SPEED
            if arm.move_toward(tcp(goal), speed, self.dt) < 1e-4:
                self.set_phase("grind", t)
        elif self.phase == "grind":
            arm.stiffness = self.low["r1"].copy()
            radius = 0.5 * (self.rx + self.ry)
            self.angle += self.direction * self.speed / radius * self.dt
            # A soft arm drags the pestle behind the hand: lead the target outward until the
            # pestle (as seen) runs on the wanted circle.
            p_tcp, R = pose_from_obs(obs, "r1")
            tip = p_tcp + R @ self.grasp
            r_seen = np.hypot(tip[0] - center[0], tip[1] - center[1])
            if t - self.phase_start > 0.5:
                self.lead = float(np.clip(self.lead + 2.0 * (radius - r_seen) * self.dt,
                                          0.0, MAX_LEAD))
            r = min(np.hypot(self.rx, self.ry), radius)
            # Settle into the powder like a hand: lower the pestle slowly until the wrist feels
            # the bowl, then ramp the press in over PRESS_RAMP (a fast press makes the arm hit
            # the hard bowl: 60-80 N spikes). The lead ramps in with the press: it is there to
            # beat the friction of the pressed pestle, and put in at once it throws the pestle
            # against the bowl wall (a 27 mm jump of the target: 50-60 N).
            if self.touch_time is None:
                self.sink = min(self.sink + SETTLE_SPEED * self.dt, 0.012)
                if wrist_force(obs, "r1") > self.touch_force or self.sink >= 0.012:
                    self.touch_time = t
                depth = self.sink - 0.004
                ramp = 0.0
            else:
                ramp = min(1.0, (t - self.touch_time) / PRESS_RAMP)
                depth = self.sink - 0.004 + ramp * self.force / self.low["r1"][2]
            scale = (radius + ramp * self.lead) / radius
            p = center + scale * np.array([self.rx * np.cos(self.angle),
                                           self.ry * np.sin(self.angle), 0.0])
            p[2] = center[2] + bowl_surface_height(r) - FLOOR - depth
            arm.position = tcp(p)
            if t - self.phase_start > self.grind_time:
                self.touch_time, self.sink = None, 0.0
                # Bring the hand back onto the pestle before stiffening, so the switch to the
                # high mode does not press harder.
                arm.position = p_tcp.copy()
                self.set_phase("lift", t)
        elif self.phase == "lift":
            if t - self.phase_start > 0.1:
                arm.stiffness = self.high["r1"].copy()
            look = above + np.array([0.0, 0.0, 0.02])
            if arm.move_toward(tcp(look), 0.12, self.dt) < 1e-4:
                self.set_phase("look", t)
        elif self.phase == "look":
            if t - self.phase_start > self.look_time:
                self.cycles += 1
                self.grind_time = self.base_grind_time * self.rng.uniform(0.7, 1.3)
                self.look_time = self.rng.uniform(0.6, 1.6)
                self.set_phase("descend", t)
        return self.action()


TASK = Task(name="grinding", add_systems=add_systems, metrics=metrics,
            make_expert=GrindingExpert.for_scenario, task_observation_size=4,
            primary_metric="percent_fine",
            path_stats="circles", between_steps=visual_updater("powder_bed", VISUAL_UPDATE_PERIOD),
            # The demonstrators' target of fine powder reached (metrics()'s "success":
            # SUCCESS_PERCENT_FINE; the paper has no pass/fail for grinding).
            success=metric_equals_one("success"),
            # The pestle tcp above the mortar (the pestle reaches 0.085 m below the tcp).
            workspace={"r1": ("mortar", (-0.12, -0.12, 0.0), (0.12, 0.12, 0.40))},
            params_class=PowderParams, demonstrations=40, title="A - Powder grinding",
            randomize=make_randomize(GrindingVariation, vary_scene),
            variation_class=GrindingVariation,
            # The paper's Table "A - Powder grinding results"; its demonstrations were people
            # (76.67 %), ours are the scripted demonstrator.
            paper_results={"scripted": {"mean": 76.67, "sd": 8.4},
                           "dipcom": {"mean": 55.88, "sd": 13.54},
                           "compact": {"mean": 9.96, "sd": 1.39}},
            paper_note="paper: human demonstrations; percentage of fine powder after sifting",
            paper_table="fine_powder")

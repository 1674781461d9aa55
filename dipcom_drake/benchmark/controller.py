"""The controller section: wall time per 1 kHz control period of the impedance controllers,
the safety layer and both, on a diagram of just those systems with fixed inputs."""

from __future__ import annotations

import time

import numpy as np

from dipcom_drake.benchmark.sizes import Sizes, progress_bar, summary_stats
from dipcom_drake.task_lookup import registered_task


def _controller_diagram(which: str):
    """A diagram of the peg task's two arms' controller(s) and/or safety layer, fixed inputs."""
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource

    from dipcom_drake.cell import initial_action
    from dipcom_drake.kinematics import make_arm_control_model, rpy_deg_transform, solve_ik
    from dipcom_drake.layout import ACTION_TARGETS, POSE, POSITION, STIFFNESS, arm_block
    from dipcom_drake.scenario_load import load_scenario
    from dipcom_drake.systems.impedance_controller import CartesianImpedanceController
    from dipcom_drake.systems.safety import SafetyLayer, safety_config_for

    scenario = load_scenario("peg")
    arms = scenario.active_arms
    a0 = initial_action(scenario)
    target = a0.copy()
    for i in range(len(arms)):
        arm_block(target, i)[POSITION] += [0.01, -0.005, 0.005]  # a pose error, as while moving
    models, q0 = {}, {}
    for a in arms:
        arm = scenario.arms_by_name[a]
        models[a] = make_arm_control_model(arm, scenario.plant.gravity, scenario.objects)
        q0[a] = solve_ik(models[a], rpy_deg_transform(arm.initial_tcp_rpy_deg,
                                                      arm.initial_tcp_position), arm.seed_q)
    builder = DiagramBuilder()

    def constant(value):
        return builder.AddSystem(ConstantVectorSource(np.asarray(value, float))).get_output_port()

    states = {a: constant(np.concatenate([q0[a], 0.01 * np.ones(6)])) for a in arms}
    targets = {f"{a}.{name}": constant(arm_block(target, i)[ACTION_TARGETS[name]])
               for i, a in enumerate(arms) for name in ("target_pose", "stiffness")}
    if which in ("safety", "both"):
        layer = builder.AddSystem(SafetyLayer(
            arms, models, safety_config_for(scenario, registered_task(scenario.task).workspace), a0))
        builder.Connect(constant(target), layer.action_input)
        for i, a in enumerate(arms):
            builder.Connect(states[a], layer.inputs[f"{a}.state_estimated"])
            builder.Connect(constant(arm_block(a0, i)[POSE]), layer.inputs[f"{a}.pose_measured"])
            builder.Connect(constant([0.0, 0.0, 5.0, 0.0, 0.0, 0.0]),
                            layer.inputs[f"{a}.wrench_measured"])
        targets = layer.ports
    if which in ("controller", "both"):
        for i, a in enumerate(arms):
            controller = builder.AddSystem(CartesianImpedanceController(
                models[a], scenario.controller, q0[a], arm_block(a0, i)[POSE],
                arm_block(a0, i)[STIFFNESS]))
            builder.Connect(targets[f"{a}.target_pose"], controller.target_input)
            builder.Connect(targets[f"{a}.stiffness"], controller.stiffness_input)
            builder.Connect(states[a], controller.state_input)
    return builder.Build(), scenario.controller.period, len(arms)


def bench_controller(sizes: Sizes, reps: int) -> dict:
    from pydrake.systems.analysis import Simulator

    rows = []
    labels = {"controller": "impedance controllers", "safety": "safety layer",
              "both": "safety layer + impedance controllers"}
    for which in progress_bar(("controller", "safety", "both"), "controller"):
        diagram, period, n_arms = _controller_diagram(which)
        steps = int(round(sizes.controller_duration / period))
        per_step = []
        for _ in range(reps):
            simulator = Simulator(diagram)
            simulator.Initialize()
            simulator.AdvanceTo(10 * period)  # warm-up (the first inertia refresh, caches)
            start = time.perf_counter()
            simulator.AdvanceTo((10 + steps) * period)
            per_step.append((time.perf_counter() - start) / steps * 1e6)
        rows.append({"systems": labels[which], "arms": n_arms, "rate_hz": 1.0 / period,
                     "steps": steps, "us_per_step": summary_stats(per_step),
                     "fraction_of_real_time": float(np.median(per_step)) * 1e-6 / period})
    return {"rows": rows}

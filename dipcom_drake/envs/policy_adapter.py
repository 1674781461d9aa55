"""A trained checkpoint as a plain callable ``observation -> action`` for the Gymnasium envs.

It runs the cell's own policy driver (``cell.add_policy_driver``: PolicySystem -> [faults] ->
TemporalEnsemble, with the checkpoint's Ta, ensemble mode and k) in a small diagram of its
own, whose "station" is :class:`ObservationPorts`, fed with the env's observations:

```
 env observation ─► ObservationPorts ─► PolicySystem ─► TemporalEnsemble ─► action
 (at k T + dt)      (inputs = outputs)   (query every Ta)  (previous_action ┘ loops back)
```

Call k fixes the observation, runs the policy's event at k T + dt and the ensemble's at (k + 1) T,
and returns the ensemble's action, which the env's interpolator samples at (k + 1) T: the
times of a learned driver inside the cell, so an env episode driven by the adapter is the
``evaluate`` rollout of the same seed (``tests/test_envs.py`` checks the metrics).
"""

from __future__ import annotations

import copy

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.sensors import ImageRgba8U

from dipcom_drake.scenario import Scenario

# Env observation key suffix -> station port suffix.
OBSERVATION_PORTS = {"pose": "pose_measured", "wrench": "wrench_measured",
                     "gripper_width": "gripper_width_measured", "rgb": "rgb_image"}


class ObservationPorts(LeafSystem):
    """Each input port copied to the output port of the same name: a stand-in station whose
    measurements are fixed from outside.

    ```
                     ┌──────────────────┐
    <name> (vector) ─►│ ObservationPorts ├─► <name> (vector)   one pair per vector port
    <name> (image)  ─►│                  ├─► <name> (ImageRgba8U)
                     └──────────────────┘
    ```
    """

    def __init__(self, vector_ports: dict, image_ports: dict):
        super().__init__()
        self.inputs = {}
        for name, size in vector_ports.items():
            port = self.DeclareVectorInputPort(name=name, size=size)
            self.inputs[name] = port
            self.DeclareVectorOutputPort(
                name, size, lambda context, out, port=port: out.SetFromVector(port.Eval(context)))
        for name, (height, width) in image_ports.items():
            port = self.DeclareAbstractInputPort(name, AbstractValue.Make(ImageRgba8U(1, 1)))
            self.inputs[name] = port
            self.DeclareAbstractOutputPort(
                name, lambda h=height, w=width: AbstractValue.Make(ImageRgba8U(w, h)),
                lambda context, out, port=port: out.set_value(port.Eval(context)))


def rgba_image(rgb: np.ndarray) -> ImageRgba8U:
    """An (H, W, 3) uint8 array as a Drake RGBA image (alpha 255)."""
    rgb = np.asarray(rgb, dtype=np.uint8)
    image = ImageRgba8U(rgb.shape[1], rgb.shape[0])
    image.mutable_data[:, :, :3] = rgb
    image.mutable_data[:, :, 3] = 255
    return image


class PolicyAdapter:
    """``adapter(obs) -> action`` for an env episode, from a loaded policy.

    ``PolicyAdapter.load("dipcom", "peg")`` loads a shipped name or a checkpoint directory;
    ``reset(env.unwrapped.scenario, seed)`` after each ``env.reset(seed=seed)`` starts its
    history and ensemble afresh, with the diffusion noise seeded by `seed` as evaluate seeds
    it (None: the scenario's driver.noise_seed)."""

    def __init__(self, policy, checkpoint: str = "custom"):
        self.policy = policy
        self.checkpoint = checkpoint
        self._simulator = None

    @classmethod
    def load(cls, name: str, task: str, device: str | None = None) -> "PolicyAdapter":
        from dipcom_drake.policies import load_policy
        from dipcom_drake.policy_runner import checkpoint_name, resolve_policy_path

        path = resolve_policy_path(name, task)
        policy = load_policy(path, expected_task=task, device=device)
        policy.eval()
        return cls(policy, checkpoint_name(path))

    def reset(self, scenario: Scenario, seed: int | None = None) -> None:
        from dipcom_drake.cell import Cell, add_policy_driver, initial_action, resolved_scenario
        from dipcom_drake.faults import with_chunk_faults

        run = copy.deepcopy(scenario)
        run.driver.kind = "policy"
        run.driver.checkpoint = self.checkpoint
        if seed is not None:
            run.driver.noise_seed = int(seed)
        run = resolved_scenario(run, self.policy)
        spec = self.policy.spec
        cameras = {c.name: c for c in run.cameras}
        missing = [c for c in spec.cameras if c not in cameras]
        if missing or tuple(spec.arms) != tuple(run.active_arms):
            raise ValueError(f"policy needs arms {spec.arms} and cameras {spec.cameras}; the "
                             f"env has arms {run.active_arms} and cameras {sorted(cameras)}")
        vector_ports = {f"{arm}.{OBSERVATION_PORTS[key]}": size for arm in spec.arms
                        for key, size in (("pose", 9), ("wrench", 6), ("gripper_width", 1))}
        image_ports = {f"{cam}.rgb_image": (cameras[cam].height, cameras[cam].width)
                       for cam in spec.cameras}
        builder = DiagramBuilder()
        station = builder.AddNamedSystem("observations",
                                         ObservationPorts(vector_ports, image_ports))
        for name, port in station.inputs.items():
            builder.ExportInput(port, name)
        cell = Cell(diagram=None, station=station, info=None, scenario=run,
                    initial_action=initial_action(run))
        policy = with_chunk_faults(self.policy, run.faults, run.random_seed)
        builder.ExportOutput(add_policy_driver(builder, cell, policy), "action")
        self._diagram = builder.Build()
        self._simulator = Simulator(self._diagram)
        self._simulator.Initialize()
        self._period = 1.0 / run.controller.action_rate
        self._offset = run.plant.time_step
        self._step = 0
        self.scenario = run

    def __call__(self, obs: dict) -> np.ndarray:
        if self._simulator is None:
            raise RuntimeError("PolicyAdapter: call reset(scenario, seed) first")
        context = self._simulator.get_mutable_context()
        for key, value in obs.items():
            prefix, suffix = key.rsplit(".", 1)
            name = f"{prefix}.{OBSERVATION_PORTS.get(suffix, suffix)}"
            if not self._diagram.HasInputPort(name):
                continue  # a camera the policy does not read
            port = self._diagram.GetInputPort(name)
            if suffix == "rgb":
                port.FixValue(context, rgba_image(value))
            else:
                port.FixValue(context, np.asarray(value, dtype=float))
        k = self._step
        # The policy's event at k T + dt reads this observation; the ensemble's at (k + 1) T
        # gives the action the env's interpolator samples then.
        for t in (k * self._period + self._offset, (k + 1) * self._period):
            if t > context.get_time():
                self._simulator.AdvanceTo(t)
            self._simulator.AdvancePendingEvents()
        self._step += 1
        return np.array(self._diagram.GetOutputPort("action").Eval(
            self._simulator.get_context()), dtype=float)

"""Learned policies in the cell: PolicySystem -> TemporalEnsemble -> action interpolator.

``learned_action_source(checkpoint, scenario)`` is an action source for
:func:`dipcom_drake.cell.build_cell`:

```
 station ports ──► PolicySystem (every Ta steps) ──► TemporalEnsemble (every step) ──► action
                       ▲                                                         │
                       └──────────────── previous_action ◄───────────────────────┘
```
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from dipcom_drake.cell import initial_action
from dipcom_drake.scenario import MODELS_DIR, Scenario
from dipcom_drake.systems.policy_system import PolicySystem
from dipcom_drake.systems.temporal_ensemble import TemporalEnsemble

SHIPPED_POLICIES_DIR = MODELS_DIR / "policies"


@dataclass
class PolicyRunOptions:
    # Query the policy every this many action steps (None: the policy's own Ta).
    replan_steps: int | None = None
    # Modelled inference delay [s]: a chunk is released this long after its observation.
    delay: float = 0.0
    # Temporal ensemble: "step" (ACT's) or "chunk" (the paper's); None: the policy config's.
    ensemble: str | None = None
    # ACT's temporal-ensemble weight exp(-k i); None: the policy config's ensemble_k.
    ensemble_k: float | None = None
    # Seed of the diffusion noise (None: torch's global generator).
    noise_seed: int | None = 0
    # torch threads for inference (None: leave torch's setting). One thread avoids OpenMP
    # spin-waiting against the simulation on a small CPU (measured: 10x slower chunks with 2).
    num_threads: int | None = 1


def resolve_policy_path(policy: str, task: str) -> Path:
    """A checkpoint directory, or a shipped name: "dipcom"/"compact" -> models/policies/<task>_<name>."""
    path = Path(policy)
    if path.is_dir():
        return path
    shipped = SHIPPED_POLICIES_DIR / f"{task}_{policy}"
    if shipped.is_dir():
        return shipped
    raise FileNotFoundError(
        f"policy {policy!r}: not a checkpoint directory and no shipped checkpoint {shipped}")


def load_policy_for(scenario: Scenario, policy: str, device: str | None = None):
    from dipcom_drake.policies import load_policy

    path = resolve_policy_path(policy, scenario.task)
    loaded = load_policy(path, expected_task=scenario.task, device=device)
    spec = loaded.spec
    if tuple(spec.arms) != tuple(scenario.active_arms):
        raise ValueError(f"{path}: policy arms {spec.arms} != scenario's active arms "
                         f"{scenario.active_arms}")
    cams = {c.name: c for c in scenario.cameras}
    for cam in spec.cameras:
        if cam not in cams:
            raise ValueError(f"{path}: policy needs camera {cam!r}; scenario has {sorted(cams)}")
        shape = (3, cams[cam].height, cams[cam].width)
        if tuple(spec.image_shape) != shape:
            raise ValueError(f"{path}: policy images {spec.image_shape} but camera {cam!r} renders "
                             f"{shape}; set the camera size in the scenario")
    loaded.eval()
    return loaded, path


def learned_action_source(policy, scenario: Scenario, options: PolicyRunOptions | None = None,
                          faults=None, fault_seed: int = 0):
    """An action source running a learned policy (a loaded Policy or a checkpoint/shipped name).

    `faults` (a dipcom_drake.faults.FaultConfig) injects camera, timing and chunk faults, seeded
    by `fault_seed` (wrench faults are scenario overrides: faults.apply_sensor_faults)."""
    from dipcom_drake.faults import apply_policy_faults, connect_policy

    options = options or PolicyRunOptions()
    if options.num_threads is not None:
        import torch

        torch.set_num_threads(options.num_threads)
    if isinstance(policy, (str, Path)):
        policy, _ = load_policy_for(scenario, str(policy))
    policy, options = apply_policy_faults(policy, options, faults, fault_seed)
    period = 1.0 / scenario.controller.action_rate
    horizons = policy.horizons
    replan = options.replan_steps or horizons.Ta

    config = getattr(policy, "config", None)
    mode = options.ensemble or getattr(config, "temporal_ensemble", "step")
    k = options.ensemble_k if options.ensemble_k is not None else getattr(config, "ensemble_k", 0.01)
    action_dim = policy.spec.action_dim

    def source(builder, cell):
        system = builder.AddNamedSystem(
            "policy", PolicySystem(policy, policy.spec.arms, policy.spec.cameras, period, replan,
                                   horizons.To, delay=options.delay,
                                   noise_seed=options.noise_seed,
                                   offset=scenario.plant.time_step, action_dim=action_dim))
        ensemble = builder.AddNamedSystem(
            "temporal_ensemble",
            TemporalEnsemble(action_dim, period, initial_action(scenario), k=k, mode=mode))
        cell.systems.update(connect_policy(builder, cell.station, system, ensemble, faults,
                                           scenario, fault_seed, offset=scenario.plant.time_step))
        # The policy reads what it commanded (no loop: both ports are state outputs).
        builder.Connect(ensemble.action_output, system.previous_action_input)
        cell.systems["driver"] = system
        cell.systems["temporal_ensemble"] = ensemble
        cell.task_ports["policy_latency"] = system.latency_output
        return ensemble.action_output

    return source

"""Strict loading of a scenario: a task's ``diagrams/<task>.yaml`` or any scenario file.

The loader stands above :mod:`dipcom_drake.scenario` (the typed dataclasses and the checks they
need alone) and the task registry (:data:`dipcom_drake.tasks.TASKS`): a file passes the
structural check (the dotted key path and a spelling suggestion), then
``pydrake.common.yaml.yaml_load_typed``, then :func:`validate_scenario`, which adds to the
scenario's own value checks the task's keys: ``task_config.params`` against the task's
``params_class``, ``task_config.variation`` against its ``variation_class``.

    scenario = load_scenario("peg")                 # diagrams/peg.yaml
    scenario = load_scenario("path/to/my.yaml")     # any file
    scenario = load_scenario_text(text)             # a saved scenario (a dataset's, a run's)
"""

import dataclasses
import difflib
import math
from pathlib import Path

import yaml

from dipcom_drake.scenario import (
    DIAGRAMS_DIR, TASK_NAMES, Scenario, ScenarioError, TaskConfig, check_structure, require,
    validate_values,
)
from dipcom_drake.task_lookup import registered_task


def validate_scenario(s: Scenario, where: str = "<scenario>") -> None:
    """Every value check of a loaded or edited scenario: the scenario's own
    (:func:`dipcom_drake.scenario.validate_values`) and its task's keys; raises ScenarioError
    naming the key."""
    validate_values(s, where)
    _check_task_params(s.task, s.task_config.params, where)
    _check_task_variation(s.task, s.task_config, where)


def task_param_names(task: str) -> tuple[str, ...]:
    """The keys ``task_config.params`` may hold for `task`: the fields of its
    ``Task.params_class`` (the powder bed of grinding, the pencil marks of the eraser; the
    insertion tasks take none)."""
    params_class = registered_task(task).params_class
    if params_class is None:
        return ()
    return tuple(f.name for f in dataclasses.fields(params_class))


def _check_known_keys(keys, names: tuple, what: str, section: str, task: str,
                      where: str) -> None:
    """Every key of a task_config mapping is one of `names`, else an error naming the key and a
    close match (the task parameters, the variation ranges)."""
    for key in keys:
        if key not in names:
            close = difflib.get_close_matches(str(key), names, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            allowed = f"valid keys: {', '.join(names)}" if names else f"task {task!r} takes none"
            raise ScenarioError(f"{where}: unknown {what} 'task_config.{section}.{key}'"
                                f"{hint}; {allowed}")


def _check_task_params(task: str, params: dict, where: str) -> None:
    _check_known_keys(params, task_param_names(task), "task parameter", "params", task, where)


def _check_task_variation(task: str, task_config: TaskConfig, where: str) -> None:
    scale = task_config.variation_scale
    require(math.isfinite(scale) and scale >= 0, where,
             f"task_config.variation_scale must be finite and >= 0, got {scale!r}")
    require(all(c.isalpha() and c.isascii() for c in task_config.text), where,
             f"task_config.text must hold ASCII letters only, got {task_config.text!r}")
    cls = registered_task(task).variation_class
    names = tuple(f.name for f in dataclasses.fields(cls)) if cls is not None else ()
    _check_known_keys(task_config.variation, names, "variation range", "variation", task, where)
    for key, value in task_config.variation.items():
        require(math.isfinite(float(value)) and float(value) >= 0, where,
                 f"task_config.variation.{key} must be finite and >= 0, got {value!r}")


def resolve_scenario_path(name_or_path: str | Path) -> Path:
    """A task name maps to diagrams/<task>.yaml; anything else is a path."""
    text = str(name_or_path)
    if text in TASK_NAMES:
        return DIAGRAMS_DIR / f"{text}.yaml"
    return Path(text)


def load_scenario_text(text: str, where: str = "<string>") -> Scenario:
    from pydrake.common.yaml import yaml_load_typed

    try:
        raw = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise ScenarioError(f"{where}: not valid YAML: {e}") from e
    if raw is None:
        raw = {}
    check_structure(raw, Scenario, "", where)
    try:
        scenario = yaml_load_typed(schema=Scenario, data=text)
    except Exception as e:  # Drake's own strict parser: report with the file name.
        raise ScenarioError(f"{where}: {e}") from e
    validate_scenario(scenario, where)
    return scenario


def load_scenario(name_or_path: str | Path, overrides: str | None = None) -> Scenario:
    """Loads a task's scenario by name or a scenario file, strictly.

    `overrides` is an optional YAML string merged over the file's top-level mapping
    (e.g. "random_seed: 3").
    """
    path = resolve_scenario_path(name_or_path)
    if not path.is_file():
        raise ScenarioError(f"{path}: scenario file not found (tasks: {', '.join(TASK_NAMES)})")
    text = path.read_text()
    if overrides:
        base = yaml.safe_load(text) or {}
        try:
            extra = yaml.safe_load(overrides) or {}
        except yaml.YAMLError as e:
            raise ScenarioError(f"--override {overrides!r}: not valid YAML "
                                f"({' '.join(str(e).split())})") from None
        if not isinstance(extra, dict):
            raise ScenarioError(f"--override {overrides!r}: must be a YAML mapping, e.g. "
                                f"'controller: {{period: 0.002}}'")
        _deep_merge(base, extra)
        text = yaml.safe_dump(base, sort_keys=False)
    return load_scenario_text(text, where=str(path))


def _deep_merge(base: dict, extra: dict) -> None:
    for key, value in extra.items():
        if isinstance(value, dict) and isinstance(base.get(key), dict):
            _deep_merge(base[key], value)
        else:
            base[key] = value

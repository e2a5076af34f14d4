"""YAML configs validated on load.

Every section is a pydantic model that forbids unknown keys, so a typo ("lerning_rate") or a bad value
("scales: -1") fails at load time with one line naming the file, the key and the reason.
A config source is either a path to a YAML file or the name of a preset in ``configs/presets``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, TypeVar

import yaml
from pydantic import BaseModel, ConfigDict, ValidationError

from ugt import UgtError, package_file

PRESETS = ("smoke", "demo", "paper")
M = TypeVar("M", bound=BaseModel)


class StrictModel(BaseModel):
    """Base of every config section: unknown keys are errors, values are validated on assignment too."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)


def preset_path(name: str) -> Path:
    """The YAML file of a named preset."""
    if name not in PRESETS:
        raise UgtError(f"unknown preset '{name}': choose one of {', '.join(PRESETS)} or pass a YAML path")
    return package_file("ugt.configs", "presets", f"{name}.yaml")


def read_yaml(source: str | Path, presets: bool = True) -> tuple[Path, dict[str, Any]]:
    """Read a YAML mapping from a path or (``presets``) a preset name; return (path, mapping)."""
    path = Path(source)
    if presets and not path.suffix and str(source) in PRESETS:
        path = preset_path(str(source))
    if not path.is_file():
        hint = f"pass a YAML path or a preset: {', '.join(PRESETS)}" if presets else "pass the path of a YAML file"
        raise UgtError(f"config file not found: {path} ({hint})")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise UgtError(f"{path}: not valid YAML ({str(exc).splitlines()[0]}); fix the syntax") from None
    except UnicodeDecodeError:
        raise UgtError(f"{path}: not a text file (not UTF-8); pass a YAML config") from None
    if not isinstance(data, dict):
        raise UgtError(f"{path}: the top level must be a mapping of keys to values")
    return path, data


def validate(model: type[M], data: dict[str, Any], where: str, fix: str | None = None) -> M:
    """Build ``model`` from ``data``; a validation failure becomes a one-line UgtError naming the key (and, for
    data a stage wrote rather than a user's config, ``fix``: what to do about the file)."""
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        then = f"; {fix}" if fix else ""
        if not err["loc"]:  # a check across keys (a model validator): its message names what is wrong
            raise UgtError(f"{where}: {err['msg'].removeprefix('Value error, ')}{then}") from None
        key = ".".join(str(p) for p in err["loc"])
        if err["type"] == "extra_forbidden":
            allowed = ", ".join(model.model_fields) if len(err["loc"]) == 1 else "see the config reference"
            raise UgtError(f"{where}: unknown key '{key}' (allowed: {allowed}){then}") from None
        raise UgtError(f"{where}: bad value for '{key}': {err['msg']} (got {err.get('input')!r}){then}") from None


def _check_sections(path: Path, data: dict[str, Any]) -> None:
    unknown = sorted(set(data) - set(SECTIONS))
    if unknown:
        raise UgtError(f"{path}: unknown section '{unknown[0]}' (allowed: {', '.join(sorted(SECTIONS))})")


def load_section(source: str | Path, section: str, model: type[M], overrides: dict[str, Any] | None = None) -> M:
    """Load one section of a config file or preset, e.g. ``load_section("smoke", "assets", AssetsConfig)``."""
    path, data = read_yaml(source)
    _check_sections(path, data)
    body = dict(data.get(section) or {})
    if not overrides:
        return validate(model, body, f"{path} [{section}]")
    validate(model, body, f"{path} [{section}]")  # the file's own values first, so that its errors name the file
    where = f"{path} [{section}] with the command line's " + ", ".join(f"{k}={v!r}" for k, v in overrides.items())
    return validate(model, body | overrides, where)


# Section name -> the module that defines its model; extended as stages land.
SECTIONS = {
    "pipeline": "ugt.pipeline",
    "env": "ugt.sim.env",
    "poses": "ugt.sim.poses",
    "teach": "ugt.teachers.config",
    "rollout": "ugt.teachers.config",
    "encoder": "ugt.encoders.train",
    "student": "ugt.student.train",
    "distill": "ugt.student.distill",
    "eval": "ugt.evaluation.evaluate",
}
SECTION_MODELS = {  # section -> the name of its config model in the module SECTIONS points at
    "pipeline": "PipelineConfig", "env": "EnvConfig", "poses": "PosesConfig", "teach": "TeachConfig",
    "rollout": "RolloutConfig", "encoder": "EncoderConfig", "student": "StudentConfig",
    "distill": "DistillConfig", "eval": "EvalConfig",
}


def validate_config(source: str | Path) -> None:
    """Validate every section a config file or preset has (a run checks its whole config before its first
    stage writes anything)."""
    import importlib

    path, data = read_yaml(source)
    _check_sections(path, data)
    for section in data:
        model = getattr(importlib.import_module(SECTIONS[section]), SECTION_MODELS[section])
        load_section(source, section, model)

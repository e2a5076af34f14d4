"""Every shipped config file validates in every section it has (a typo in a preset fails here, not on a GPU)."""

from pathlib import Path

import pytest

from ugt.config import SECTIONS, load_section, read_yaml

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
MODELS = {  # section -> its config model, by name in the module SECTIONS points at
    "pipeline": "PipelineConfig", "env": "EnvConfig", "poses": "PosesConfig", "teach": "TeachConfig",
    "rollout": "RolloutConfig", "encoder": "EncoderConfig", "student": "StudentConfig",
    "distill": "DistillConfig", "eval": "EvalConfig",
}


def _files():
    return sorted(CONFIGS.glob("presets/*.yaml")) + sorted(CONFIGS.glob("*.yaml"))


@pytest.mark.parametrize("path", _files(), ids=lambda p: p.name)
def test_shipped_config_validates(path):
    import importlib

    assert set(MODELS) == set(SECTIONS)
    _, data = read_yaml(path)
    assert data, f"{path} is empty"
    for section in data:
        model = getattr(importlib.import_module(SECTIONS[section]), MODELS[section])
        load_section(path, section, model)


def test_demo_lease_fits_one_lease():
    from ugt.teachers.config import TeachConfig

    t = load_section(CONFIGS / "demo_lease.yaml", "teach", TeachConfig)
    # the teachers take two of a 30-minute lease's three 10-minute calls; the rest needs the third
    assert t.max_minutes is not None and t.max_minutes <= 12 and t.together * t.worlds <= 16384

"""Every shipped config file validates in every section it has (a typo in a preset fails here, not on a GPU)."""

from pathlib import Path

import pytest

from ugt.config import SECTION_MODELS, SECTIONS, load_section, read_yaml, validate_config

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def _files():
    return sorted(CONFIGS.glob("presets/*.yaml")) + sorted(CONFIGS.glob("*.yaml"))


@pytest.mark.parametrize("path", _files(), ids=lambda p: p.name)
def test_shipped_config_validates(path):
    import importlib

    assert set(SECTION_MODELS) == set(SECTIONS)
    _, data = read_yaml(path)
    assert data, f"{path} is empty"
    for section in data:
        model = getattr(importlib.import_module(SECTIONS[section]), SECTION_MODELS[section])
        load_section(path, section, model)
    validate_config(path)


def test_demo_lease_fits_one_lease():
    from ugt.teachers.config import TeachConfig

    t = load_section(CONFIGS / "demo_lease.yaml", "teach", TeachConfig)
    # the teachers take two of a 30-minute lease's three 10-minute calls; the rest needs the third
    assert t.max_minutes is not None and t.max_minutes <= 12 and t.together * t.worlds <= 16384


def test_a_config_that_is_not_text_or_has_a_bad_section_is_one_line(tmp_path):
    from ugt import UgtError

    bad = tmp_path / "bad.yaml"
    bad.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(UgtError, match="bad.yaml: not a text file"):
        read_yaml(bad)
    with pytest.raises(UgtError, match=r"not found: .*nope.yaml \(pass the path of a YAML file\)"):
        read_yaml(tmp_path / "nope.yaml", presets=False)
    bad.write_text("teach:\n  worlds: 4\nteachr: {}\n")
    with pytest.raises(UgtError, match="unknown section 'teachr'"):
        validate_config(bad)
    bad.write_text("poses:\n  train: 4\nteach:\n  worlds: 0\n")  # the second section's error is found too
    with pytest.raises(UgtError, match=r"\[teach\]: bad value for 'worlds'"):
        validate_config(bad)

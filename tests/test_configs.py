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


def test_demo_fits_an_hour_at_the_measured_stage_rates():
    # configs/presets/demo.yaml's estimate, from seconds measured on H100s and H200s (docs/gpu.md, sessions 16, 24,
    # 28 and 33): the stages that scale with the preset's sizes at their measured rates, the others at their seconds
    from ugt.encoders.train import EncoderConfig
    from ugt.pipeline import PipelineConfig
    from ugt.student.train import StudentConfig
    from ugt.teachers.config import RolloutConfig, TeachConfig

    demo = CONFIGS / "presets" / "demo.yaml"
    t = load_section(demo, "teach", TeachConfig)
    enc = load_section(demo, "encoder", EncoderConfig)
    st = load_section(demo, "student", StudentConfig)
    pipe = load_section(demo, "pipeline", PipelineConfig)
    m = load_section(demo, "rollout", RolloutConfig).trajectories_per_object
    stored = pipe.train_objects * m * 175  # session 25's mean length
    samples = st.epochs * stored if st.epochs is not None else st.steps * st.batch_size
    # samples/s, session 33's slower H100 student in the whole loop (resident, batch 2,048, CUDA graphs: the DAgger
    # round's 223,482 against the first student's 232,211)
    student_rate = 223_482
    # a DAgger round: its rollout (session 33: 64.2 s for 15 objects), passes over both stores (its episodes whole)
    round_samples = (pipe.dagger_round_epochs or st.epochs) * (stored + pipe.train_objects * m * 200)
    vision_rollout, vision_eval = 142 * 1400 / 872, 136 * 28 / 25
    seconds = {
        "library build (CPU)": 120, "hand and poses": 84, "teach": 60 * t.max_minutes + 54, "teach eval, rollout": 47,
        "S-Encoder": enc.iterations * enc.batch_size / 8625, "student": samples / student_rate, "eval": 24,
        "vision rollout": vision_rollout, "V-Encoder": 33 * enc.iterations / 4000,
        "vision student": samples / student_rate, "vision eval": vision_eval,
        "DAgger rounds": pipe.dagger_rounds * (64.2 * pipe.train_objects / 15 + round_samples / student_rate + 24),
        "vision DAgger rounds": pipe.dagger_rounds * (vision_rollout + round_samples / student_rate + vision_eval)}
    assert pipe.dagger_rounds == 1 and pipe.vision
    assert sum(seconds.values()) / 60 < 55, seconds  # an hour, with room for what these rates leave out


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

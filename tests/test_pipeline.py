"""The whole pipeline end to end on the CPU (the smoke preset on the tiny library), and its resume."""

import json
from pathlib import Path

from ugt.config import preset_path


def test_smoke_pipeline_runs_every_stage_and_resumes(tmp_path, capsys):
    from ugt.cli import main

    text = preset_path("smoke").read_text().replace("library: default", "library: tiny", 1)
    preset = tmp_path / "smoke.yaml"  # named smoke: the report flags its numbers as meaningless
    preset.write_text(text)
    out = tmp_path / "run"
    assert main(["pipeline", "--preset", str(preset), "--out", str(out)]) == 0
    result = json.loads((out / "eval" / "eval.json").read_text())
    assert set(result["splits"]) == {"train", "test_seen_category", "test_unseen_category"}
    assert result["splits"]["train"]["objects"] == 2
    for name in ("hand/hand.usda", "library/library.json", "library/poses.json", "teachers/eval.json",
                 "trajectories/manifest.json", "encoder_s/checkpoint.pt", "student/checkpoint.pt",
                 "eval/report.md", "eval/diversity.png"):
        assert (out / name).is_file(), name
    report = (out / "eval" / "report.md").read_text()
    assert "mean nothing" in report and "task differs" in report
    assert "report:" in capsys.readouterr().out
    # Re-running resumes: nothing is retrained, the student checkpoint stays the same file content.
    ckpt = out / "student" / "checkpoint.pt"
    before = ckpt.read_bytes()
    assert main(["pipeline", "--preset", str(preset), "--out", str(out)]) == 0
    assert ckpt.read_bytes() == before
    teacher_dirs = sorted(p.name for p in (out / "teachers").iterdir() if p.is_dir())
    assert len(teacher_dirs) == 2 and all((out / "teachers" / d / "done.json").is_file() for d in teacher_dirs)

"""The whole pipeline end to end on the CPU (the smoke preset on the tiny library, its vision branch included),
and its resume, with and without the vision branch."""

import json

import pytest
import yaml

from ugt.config import preset_path


def test_smoke_pipeline_runs_every_stage_and_resumes(tmp_path, capsys):
    from ugt.cli import main

    cfg = yaml.safe_load(preset_path("smoke").read_text())
    cfg["pipeline"]["library"] = "tiny"
    assert cfg["pipeline"]["vision"] is True  # smoke runs the vision branch (README's main command)
    cfg["rollout"]["cameras"] = {"resolution": 32}  # CPU rendering is slow
    cfg["encoder"].update(iterations=10, checkpoint_every=5)  # both encoders: the loop, not the quality
    cfg["teach"]["together"] = 2  # the two teachers in one env with the batched PPO (the GPU presets' path)
    preset = tmp_path / "smoke.yaml"  # named smoke: the report flags its numbers as meaningless
    preset.write_text(yaml.safe_dump(cfg))
    out = tmp_path / "run"
    assert main(["pipeline", "--preset", str(preset), "--out", str(out)]) == 0  # the preset's vision: true
    result = json.loads((out / "eval" / "eval.json").read_text())
    assert set(result["splits"]) == {"train", "test_seen_category", "test_unseen_category"}
    assert result["splits"]["train"]["objects"] == 2
    for name in ("hand/hand.usda", "library/library.json", "library/poses.json", "teachers/eval.json",
                 "trajectories/manifest.json", "encoder_s/checkpoint.pt", "student/checkpoint.pt",
                 "eval/report.md", "eval/diversity.png"):
        assert (out / name).is_file(), name
    report = (out / "eval" / "report.md").read_text()
    assert "mean nothing" in report and "task differs" in report
    # the student beside its own teachers (the run's teach eval), the store's checkpoints: none named as other
    vs = result["against_teachers"]
    assert vs["objects"] == 2 and vs["other_checkpoint"] == [] and "## Against the teachers" in report
    # the vision branch: a vision rollout of the same teachers, V-Encoder pairs and training, the vision
    # student, its evaluation, and one report with both settings
    for name in ("trajectories_vision/manifest.json", "pairs_vision.npz", "encoder_v/checkpoint.pt",
                 "student_vision/checkpoint.pt", "eval_vision/report.md", "report.md"):
        assert (out / name).is_file(), name
    vision = json.loads((out / "eval_vision" / "eval.json").read_text())
    assert vision["policy"]["setting"] == "vision" and vision["config"]["env"]["vision"] is True
    assert vision["config"]["env"]["cameras"]["resolution"] == 32  # the vision store's cameras
    assert vision["splits"]["train"]["objects"] == 2 and 0 <= vision["splits"]["train"]["success"] <= 1
    assert vision["against_teachers"]["objects"] == 2
    rec = json.loads((out / "student_vision" / "distill.json").read_text())
    assert rec["setting"] == "vision" and rec["encoder"]["kind"] == "v"
    both = (out / "report.md").read_text()
    assert "| method | state | vision |" in both and "not evaluated" not in both and "mean nothing" in both
    assert f"report: {out / 'report.md'}" in capsys.readouterr().out
    # Re-running resumes: nothing is retrained, the student checkpoints stay the same file content.
    ckpts = [out / "student" / "checkpoint.pt", out / "student_vision" / "checkpoint.pt",
             out / "encoder_v" / "checkpoint.pt", out / "pairs_vision.npz"]
    before = [c.read_bytes() for c in ckpts]
    assert main(["pipeline", "--preset", str(preset), "--out", str(out), "--vision"]) == 0
    assert [c.read_bytes() for c in ckpts] == before
    assert "=== encoder pairs" not in capsys.readouterr().out  # built once
    assert main(["pipeline", "--preset", str(preset), "--out", str(out), "--no-vision"]) == 0
    printed = capsys.readouterr().out  # the state stages only, and their report
    assert "vision" not in printed.split("stage seconds:")[1] and f"report: {out / 'eval' / 'report.md'}" in printed
    teacher_dirs = sorted(p.name for p in (out / "teachers").iterdir() if p.is_dir())
    assert len(teacher_dirs) == 2 and all((out / "teachers" / d / "done.json").is_file() for d in teacher_dirs)
    assert all(json.loads((out / "teachers" / d / "done.json").read_text())["batched_update"] for d in teacher_dirs)
    # pipeline.dagger_rounds: on the finished run, one DAgger round after the state student (the student acts, its
    # teachers label; trained on from its weights over both stores; evaluated), the earlier stages resumed as done
    cfg["pipeline"].update(dagger_rounds=1, dagger_round_epochs=2)
    preset.write_text(yaml.safe_dump(cfg))
    assert main(["pipeline", "--preset", str(preset), "--out", str(out), "--no-vision"]) == 0
    printed = capsys.readouterr().out
    assert "=== rollout dagger 1" in printed and "=== eval dagger 1" in printed
    assert f"dagger round 1 report: {out / 'eval_dagger1' / 'report.md'}" in printed
    # beside it, what the round changed per split (the smoke run: its rates, whatever they are)
    from ugt.pipeline import round_change

    change = round_change(out / "eval", out / "eval_dagger1")
    assert f"dagger round 1 against the student before it: {change}" in printed
    assert change.startswith("success/held train ") and change.count("->") == 3
    assert [c.read_bytes() for c in ckpts[:1]] == before[:1]  # the state student as it was
    dagger = json.loads((out / "trajectories_dagger1" / "manifest.json").read_text())["config"]
    assert dagger["kind"] == "dagger_rollout" and dagger["acting"]["policy"] == f"student:{out / 'student'}"
    rec = json.loads((out / "student_dagger1" / "distill.json").read_text())
    assert rec["init"]["checkpoint"] == str((out / "student" / "checkpoint.pt").resolve())
    assert len(rec["stores"]) == 2 and rec["student_epochs"] == 2
    r1 = json.loads((out / "eval_dagger1" / "eval.json").read_text())
    assert r1["splits"]["train"]["objects"] == 2 and r1["policy"]["checkpoint"] == str(out / "student_dagger1" / "checkpoint.pt")
    # with the vision branch on, the vision student's round too: it acts rendering its stores' cameras
    assert main(["pipeline", "--preset", str(preset), "--out", str(out), "--vision"]) == 0
    printed = capsys.readouterr().out
    assert "=== rollout vision dagger 1" in printed and "=== distill vision dagger 1" in printed
    assert f"vision dagger round 1 report: {out / 'eval_vision_dagger1' / 'report.md'}" in printed
    assert f"dagger round 1 report: {out / 'eval_dagger1' / 'report.md'}" in printed
    vd = json.loads((out / "trajectories_vision_dagger1" / "manifest.json").read_text())["config"]
    assert vd["kind"] == "dagger_rollout" and vd["acting"]["policy"] == f"student:{out / 'student_vision'}"
    assert vd["env"]["vision"] and vd["env"]["cameras"]["resolution"] == 32
    rec = json.loads((out / "student_vision_dagger1" / "distill.json").read_text())
    assert rec["setting"] == "vision" and len(rec["stores"]) == 2
    rv = json.loads((out / "eval_vision_dagger1" / "eval.json").read_text())
    assert rv["policy"]["setting"] == "vision" and rv["config"]["env"]["cameras"]["resolution"] == 32


def test_student_is_evaluated_on_the_train_objects_it_has_trajectories_of(tmp_path):
    # A teacher that did not finish (teach is partial_ok in the pipeline) leaves its object without
    # trajectories: it is not a seen object of the student, so it leaves the train split of the evaluation.
    from ugt.pipeline import evaluated_objects

    (tmp_path / "manifest.json").write_text(json.dumps({"objects": {
        "a": {"trajectories": 3, "steps": 30}, "b": {"trajectories": 0, "steps": 0}}}))
    chosen = {"train": ["a", "b", "c"], "test_seen_category": ["d"], "test_unseen_category": ["e"]}
    assert evaluated_objects(chosen, tmp_path) == (["a", "d", "e"], ["b", "c"])


def test_rollout_skips_teachers_that_never_succeeded(tmp_path, capsys):
    # pipeline.rollout_min_teacher_success: only teachers above it are rolled out; None keeps rollout's default
    from ugt import UgtError
    from ugt.pipeline import rollout_objects

    ev = tmp_path / "eval.json"
    ev.write_text(json.dumps({"objects": {"a": {"success_rate": 0.81}, "b": {"success_rate": 0.0},
                                          "c": {"success_rate": 0.03}}}))
    assert rollout_objects(ev, None) == []
    assert rollout_objects(ev, 0.0) == ["--objects", "a", "c"]
    assert "left out: b" in capsys.readouterr().out
    assert rollout_objects(ev, 0.5) == ["--objects", "a"]
    with pytest.raises(UgtError, match="above pipeline.rollout_min_teacher_success=0.9 .best 0.81."):
        rollout_objects(ev, 0.9)


def _stronger_teacher_fingers(cfg):
    # teach.env alone gets a scene setting (smoke's two env sections are one YAML anchor): the students would be
    # evaluated with the default finger force limits (twice the MJCF's), their teachers trained with three times them
    import copy

    teach_env = copy.deepcopy(cfg["env"])
    teach_env.setdefault("scene", {})["finger_force_scale"] = 3.0
    teach_env.setdefault("reward", {})["lift_cap"] = 0.1  # reward shaping alone in teach.env is allowed: not named
    cfg["teach"]["env"] = teach_env


def test_bad_config_or_device_stops_the_pipeline_before_any_stage_writes(tmp_path, capsys):
    from ugt.cli import main

    cfg = yaml.safe_load(preset_path("smoke").read_text())
    out = tmp_path / "run"
    for change, flags, why in ((lambda c: c["teach"].update(wrlds=4), [], "[teach]: unknown key 'wrlds'"),
                               (lambda c: c["pipeline"].update(library="nosuchlib"), [],
                                "unknown library preset 'nosuchlib'"),
                               (lambda c: None, ["--device", "nonsense"], "unknown device 'nonsense'"),
                               (_stronger_teacher_fingers, [],
                                "differ: scene.finger_force_scale: 3.0 -> 2.0; give both the same settings (")):
        bad = yaml.safe_load(yaml.safe_dump(cfg))
        change(bad)
        preset = tmp_path / "bad.yaml"
        preset.write_text(yaml.safe_dump(bad))
        assert main(["pipeline", "--preset", str(preset), "--out", str(out), *flags]) == 2
        err = capsys.readouterr().err
        assert why in err and err.count("ugt: error:") == 1, err
        assert not out.exists()  # nothing built, not even the hand
    (tmp_path / "afile").write_text("")
    assert main(["pipeline", "--preset", "smoke", "--out", str(tmp_path / "afile")]) == 2
    assert "is a file, not a folder; pass a folder" in capsys.readouterr().err

"""ugt.evaluation.teachers: the student beside its teachers, against a plain re-computation on random inputs."""

import json

import numpy as np
import pytest

from ugt import UgtError
from ugt.evaluation.teachers import compare_with_teachers, load_teacher_eval, markdown_section, store_teachers


def _random_case(rng, n=12):
    ids = [f"obj_{i:03d}" for i in range(n)]
    splits = rng.choice(["train", "test_seen_category", "test_unseen_category"], n, p=[0.6, 0.2, 0.2])
    student = {o: {"split": str(s), "success": float(rng.random()), "held": float(rng.random()),
                   "mean_steps_at_goal": float(rng.random() * 200)} for o, s in zip(ids, splits)}
    teachers = {o: {"success_rate": float(rng.random()), "held_rate": float(rng.random()),
                    "mean_steps_at_goal": float(rng.random() * 200), "teacher_hash": f"h{o}"}
                for o in ids if rng.random() < 0.8}
    return student, teachers


@pytest.mark.parametrize("seed", range(5))
def test_means_and_shares_match_a_plain_count(seed):
    rng = np.random.default_rng(seed)
    student, teachers = _random_case(rng)
    stored = {o: {f"h{o}"} if rng.random() < 0.7 else {"another"} for o in student}
    cmp = compare_with_teachers(student, teachers, stored)
    both = sorted(o for o in student if student[o]["split"] == "train" and o in teachers)
    assert cmp["objects"] == len(both) and sorted(cmp["per_object"]) == both
    assert cmp["without_teacher_eval"] == sorted(o for o in student if student[o]["split"] == "train"
                                                 and o not in teachers)
    assert cmp["other_checkpoint"] == [o for o in both if f"h{o}" not in stored[o]]
    for tkey, name in (("success_rate", "success"), ("held_rate", "held"), ("mean_steps_at_goal", "mean_steps_at_goal")):
        if not both:
            assert cmp["means"][name]["teacher"] is None
            continue
        t = sum(teachers[o][tkey] for o in both) / len(both)
        s = sum(student[o][name] for o in both) / len(both)
        assert cmp["means"][name]["teacher"] == pytest.approx(t, abs=1e-4)
        assert cmp["means"][name]["student"] == pytest.approx(s, abs=1e-4)
        assert cmp["means"][name]["student_share"] == pytest.approx(s / t, rel=1e-3)


def test_missing_figures_and_a_zero_teacher_give_no_share():
    student = {"a": {"split": "train", "success": 0.5, "held": 0.1, "mean_steps_at_goal": 3.0},
               "b": {"split": "train", "success": None, "held": None, "mean_steps_at_goal": None}}  # no episodes
    teachers = {"a": {"success_rate": 1.0, "held_rate": 0.0}, "b": {"success_rate": 1.0}}  # an older eval.json
    cmp = compare_with_teachers(student, teachers)
    assert cmp["objects"] == 1 and cmp["other_checkpoint"] == []
    assert cmp["means"]["held"] == {"teacher": 0.0, "student": 0.1, "student_share": None}
    assert cmp["means"]["mean_steps_at_goal"]["teacher"] is None
    md = "\n".join(markdown_section(cmp))
    assert "| a | 100.0 / 50.0 | 0.0 / 10.0 | n/a / 3.0 |" in md and "| student's share | 50% | n/a | n/a |" in md
    assert markdown_section(compare_with_teachers(student, {})) == []


def test_teacher_eval_and_store_manifests_are_read_or_named(tmp_path):
    with pytest.raises(UgtError, match="missing teacher evaluation.*ugt teach eval"):
        load_teacher_eval(tmp_path)
    (tmp_path / "eval.json").write_text("{not json")
    with pytest.raises(UgtError, match=str(tmp_path / "eval.json")):
        load_teacher_eval(tmp_path)
    (tmp_path / "eval.json").write_text(json.dumps({"objects": {"a": {"held_rate": 1.0}}}))
    with pytest.raises(UgtError, match="object 'a' has no success_rate"):
        load_teacher_eval(tmp_path / "eval.json")
    (tmp_path / "eval.json").write_text(json.dumps({"objects": {"a": {"success_rate": 1.0}}}))
    assert load_teacher_eval(tmp_path) == {"a": {"success_rate": 1.0}}
    # `ugt eval --policy teachers:DIR` writes the student's keys; a student's own eval.json is refused
    rec = {"split": "train", "success": 0.75, "held": 0.5, "mean_steps_at_goal": 120.0, "episodes": 4}
    (tmp_path / "eval.json").write_text(json.dumps({"objects": {"a": rec}, "policy": {"kind": "teachers"}}))
    assert load_teacher_eval(tmp_path) == {"a": {"success_rate": 0.75, "held_rate": 0.5, "mean_steps_at_goal": 120.0}}
    (tmp_path / "eval.json").write_text(json.dumps({"objects": {"a": rec}, "policy": {"kind": "student"}}))
    with pytest.raises(UgtError, match="evaluation of a 'student' policy, not of the teachers"):
        load_teacher_eval(tmp_path)
    # the stores' manifests (read by the store module), their hashes joined over stores; a gone or damaged store
    # gives nothing
    from test_distill import make_store

    one = make_store(tmp_path / "st1", ["a"], teachers={"a": "h1"})
    two = make_store(tmp_path / "st2", ["a", "b"], teachers={"a": "h2", "b": "h3"})
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "manifest.json").write_text("{not json")
    assert store_teachers([one, two, tmp_path / "gone", broken]) == {"a": {"h1", "h2"}, "b": {"h3"}}
    # an object whose stores name no hash is not called another checkpoint
    student = {"a": {"split": "train", "success": 1.0}}
    assert compare_with_teachers(student, {"a": {"success_rate": 1.0, "teacher_hash": "x"}},
                                 {"a": set()})["other_checkpoint"] == []

"""A student beside the teachers it learned from, on the seen (train) objects that have both.

The paper sets its student's 91.2% beside its teachers' 94.1%. Our leases need the same reading for the
stricter figures too: session 24's students held their object at the end in 3% of episodes, where the
teachers of those objects held in 14% (docs/gpu.md): a student cannot be asked to hold what its teachers do
not. ``ugt eval --teachers DIR`` reads the ``eval.json`` that ``ugt teach eval`` wrote into DIR (or an
``eval.json`` of ``ugt eval --policy teachers:DIR``, on the same eval poses as the student's) and puts, per
object and over the objects compared, the teachers' success, held and mean steps at the goal beside the
student's, and the student's share of each (student mean / teacher mean).
"""

from __future__ import annotations

from pathlib import Path

from ugt.evaluation.evaluate import mean_present
from ugt.io import read_json, require_keys

TEACH_EVAL = "eval.json"
# teach eval's per-object key -> the name used here (the student's eval.json key is the same name)
FIELDS = {"success_rate": "success", "held_rate": "held", "mean_steps_at_goal": "mean_steps_at_goal"}


def teacher_eval_file(folder: str | Path) -> Path:
    """The teacher evaluation ``--teachers`` names: an eval.json itself, or the one in a teachers folder."""
    path = Path(folder)
    return path if path.suffix == ".json" else path / TEACH_EVAL


def load_teacher_eval(folder: str | Path) -> dict[str, dict]:
    """Per object, the record ``ugt teach eval`` wrote into ``folder``/eval.json (or a one-line error naming
    the file and the fix)."""
    path = teacher_eval_file(folder)
    fix = f"run `ugt teach eval --teachers {path.parent} ...` first, or pass the teachers folder it wrote into"
    data = require_keys(read_json(path, "teacher evaluation", fix), ["objects"], path, "teacher evaluation", fix)
    objects = data["objects"]
    if not isinstance(objects, dict):
        raise _bad(path, "'objects' is not a mapping", fix)
    policy = data.get("policy") if isinstance(data.get("policy"), dict) else {}
    if policy.get("kind") not in (None, "teachers"):
        raise _bad(path, f"this is an evaluation of a {policy.get('kind')!r} policy, not of the teachers", fix)
    if policy.get("kind") == "teachers":  # `ugt eval --policy teachers:DIR`'s eval.json: the student's own keys
        objects = {o: {tkey: r.get(name) for tkey, name in FIELDS.items()} if isinstance(r, dict) else r
                   for o, r in objects.items()}
    for oid, rec in objects.items():
        if not isinstance(rec, dict) or "success_rate" not in rec:
            raise _bad(path, f"object {oid!r} has no success_rate", fix)
    return objects


def _bad(path: Path, what: str, fix: str):
    from ugt import UgtError

    return UgtError(f"{path}: {what}; {fix}")


def store_teachers(stores) -> dict[str, set[str]]:
    """Object -> the teacher checkpoint hashes its trajectories came from, read from the manifests of the
    stores a student was distilled on (those that are still there; an absent store gives nothing)."""
    from ugt import UgtError
    from ugt.data.store import open_store

    out: dict[str, set[str]] = {}
    for store in stores or []:
        try:
            objects = open_store(store).manifest["objects"]
        except UgtError:
            continue  # moved, deleted or damaged since distillation: nothing to check against
        for oid, rec in objects.items():
            out.setdefault(oid, set()).update(rec["teachers"])
    return out


def _share(student: float | None, teacher: float | None) -> float | None:
    return None if student is None or not teacher else round(student / teacher, 4)


def compare_with_teachers(objects: dict[str, dict], teachers: dict[str, dict],
                          stored: dict[str, set[str]] | None = None) -> dict:
    """The student's per-object results (eval.json ``objects``) beside the teachers' on the train objects both
    have. ``stored``: object -> the teacher hashes in the student's stores; a teacher evaluated under another
    hash than its object's trajectories came from is named under ``other_checkpoint``."""
    train = sorted(o for o, r in objects.items() if r.get("split") == "train" and r.get("success") is not None)
    both = [o for o in train if o in teachers]
    per_object, other = {}, []
    for o in both:
        t, s = teachers[o], objects[o]
        row = {}
        for tkey, name in FIELDS.items():
            row[f"teacher_{name}"] = t.get(tkey)
            row[f"student_{name}"] = s.get(name)
        per_object[o] = row
        h = t.get("teacher_hash")
        if stored and stored.get(o) and h is not None and h not in stored[o]:  # a store without hashes: unknown
            other.append(o)
    summary = {}
    for name in FIELDS.values():
        tm = mean_present(per_object[o][f"teacher_{name}"] for o in both)
        sm = mean_present(per_object[o][f"student_{name}"] for o in both)
        summary[name] = {"teacher": None if tm is None else round(tm, 4),
                         "student": None if sm is None else round(sm, 4), "student_share": _share(sm, tm)}
    return {"objects": len(both), "without_teacher_eval": [o for o in train if o not in teachers],
            "other_checkpoint": other, "means": summary, "per_object": per_object}


def _share_text(x: float | None) -> str:
    return "n/a" if x is None else f"{100 * x:.0f}%"


def summary_line(cmp: dict) -> str | None:
    """One line for the CLI: the student's share of its teachers' success, held and steps at the goal."""
    if not cmp or not cmp.get("objects"):
        return None
    m = cmp["means"]
    return (f"beside the teachers on {cmp['objects']} train objects, the student's share of their success "
            f"{_share_text(m['success']['student_share'])}, of their held {_share_text(m['held']['student_share'])}, "
            f"of their steps at the goal {_share_text(m['mean_steps_at_goal']['student_share'])}")


def markdown_section(cmp: dict) -> list[str]:
    """The report's section: the means, then one row per object."""
    if not cmp or not cmp.get("objects"):
        return []
    m = cmp["means"]

    def pct(x):
        return "n/a" if x is None else f"{100 * x:.1f}"

    def steps(x):
        return "n/a" if x is None else f"{x:.1f}"

    share = _share_text
    lines = ["", "## Against the teachers (seen objects)", "",
             f"On the {cmp['objects']} train object{'' if cmp['objects'] == 1 else 's'} with a teacher evaluation "
             f"({cmp.get('teacher_eval') or 'ugt teach eval'}): the student's share is its mean over these objects "
             "divided by the teachers'.",
             "", "| | success % | held at the end % | steps at the goal |", "|---|---|---|---|",
             f"| teachers | {pct(m['success']['teacher'])} | {pct(m['held']['teacher'])} | "
             f"{steps(m['mean_steps_at_goal']['teacher'])} |",
             f"| student | {pct(m['success']['student'])} | {pct(m['held']['student'])} | "
             f"{steps(m['mean_steps_at_goal']['student'])} |",
             f"| student's share | {share(m['success']['student_share'])} | {share(m['held']['student_share'])} | "
             f"{share(m['mean_steps_at_goal']['student_share'])} |", "",
             "| object | success, teacher / student % | held, teacher / student % | steps at the goal, teacher / student |",
             "|---|---|---|---|"]
    for o, r in cmp["per_object"].items():
        lines.append(f"| {o} | {pct(r['teacher_success'])} / {pct(r['student_success'])} | "
                     f"{pct(r['teacher_held'])} / {pct(r['student_held'])} | "
                     f"{steps(r['teacher_mean_steps_at_goal'])} / {steps(r['student_mean_steps_at_goal'])} |")
    return lines


__all__ = ["teacher_eval_file", "load_teacher_eval", "store_teachers", "compare_with_teachers", "summary_line",
           "markdown_section"]

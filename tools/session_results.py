"""Turn one GPU lease's session.tar.gz (tools/device_session.sh) into the committed result files.

    python tools/session_results.py SESSION.tar.gz [--out docs/results]

Writes, from what the run itself recorded (nothing is typed in by hand):
  teachers.json      one record per teacher: object, category, mass and size, success_rate (ugt teach eval), training
                     env_steps_per_s, gpu_minutes, iterations, trajectories kept (M target), and the run's
                     teachers_per_gpu_hour, each call's iterations and loop split (calls.jsonl); bench_teachers' K-together vs one-by-one figures beside it
  teachers_reeval.json   in place of teachers.json where the lease brought its teachers (TEACHERS_FROM): this
                     card's teach eval of each, beside teachers.json's figures for the same checkpoints
  eval_demo.json     the student (K = 12) and the MLP-only baseline (K = 0): success (and held) per split
                     (train, test_seen_category, test_unseen_category), sizes, timings, card; where the lease ran
                     them, extra seeds and the K = 12 students of the rollout variants: the paper's trim (trim_vs_trim60),
                     rollout.action_noise (noise_vs_none), rollout.keep: held (keepheld_vs_success), a DAgger round (daggerround_vs_k12; its store in brief, dagger_store: who acted, rollout.teacher_mix), one trained longer on the same store (long_vs_default); the same student evaluated under other keys (evalset_vs_k12);
                     the DAgger baseline (dagger_vs_k12); each student beside its teachers (against_teachers)
  demo/              the evaluation reports (Markdown + PNG) of both students
  bench_env.json     this run's cases appended to the file's list of runs (each run names its card); a later
                     bench_env_more.json (ONLY=bench_env_more) of the same lease as a run of its own
  bench_camera.json, bench_teachers.json, bench_ppo_update.json, bench_reader_gpuhost.json,
  bench_env_policy.json, bench_env_scripted.json, bench_distill.json, bench_student.json,
  bench_env_alt.json (bench_env under another Newton / MuJoCo Warp, its versions inside)   as the tools wrote them
  encoders.json      its ``gpu_training`` entry: the pipeline's S-Encoder training run (samples/s, card)
  smoke_gpu.json     the smoke pipeline (vision branch included) on the GPU: stages and their seconds, and the
                     teach_resume step's done.json records (the teachers' resume path on the GPU)
  teacher_curves.json, teacher_curves.png   from teacher_curves.tar.gz beside SESSION.tar.gz: each teacher's
                     TensorBoard scalars (success, return, every reward term) per iteration, and a plot
Missing pieces (a step that did not finish) are reported and left out, never filled in.
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import tarfile
import tempfile
import time
from pathlib import Path


PAPER_ITERATIONS = 10_000  # reference.md: 10K PPO iterations per teacher
# how long an episode kept its object at the goal (ugt.sim.episodes.hold_fields; ugt eval and teach eval since session 23)
HOLD_FIELDS = ("mean_steps_at_goal", "left_goal", "left_goal_last_step_median")


def _load(path: Path):
    return json.loads(path.read_text()) if path.is_file() else None


def _write(path: Path, data) -> None:
    from ugt.io import atomic_write_text

    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps(data, indent=1) + "\n")
    print(f"wrote {path}")


def _steps(logs: Path) -> dict:
    out = {}
    f = logs / "steps.txt"
    for line in (f.read_text().splitlines() if f.is_file() else []):
        name, rc, sec = line.split()[:3]  # "<step> rc=<code> <seconds> s", as device_session.sh writes it
        out.setdefault(name, []).append({"rc": int(rc.split("=")[1]), "seconds": int(sec)})
    return out


def _stage_seconds(logs: Path, log: str = "pipeline.log") -> dict:
    """The pipeline's own per-stage timings (its last 'stage seconds:' line per call)."""
    f = logs / log
    stages: dict[str, float] = {}
    for line in (f.read_text().splitlines() if f.is_file() else []):
        if line.startswith("stage seconds: "):
            for part in line[len("stage seconds: "):].split(", "):
                name, sec = part.rsplit(" ", 1)
                stages[name] = stages.get(name, 0.0) + float(sec)  # resumed calls add up
    return stages


def smoke_gpu(res: Path, logs: Path, card: str, date: str, steps: dict) -> dict | None:
    """The smoke pipeline run on the GPU (device_session's ``smoke_gpu`` step): which stages ran there, the
    vision branch included, with each stage's seconds and each eval's device. Its success rates are
    recorded as they came, and mean nothing (smoke sizes); the file says so."""
    smoke = res / "smoke"
    if not smoke.is_dir():
        return None
    evals = {}
    for folder in ("eval", "eval_vision"):
        e = _load(smoke / folder / "eval.json")
        if e:
            evals[folder] = {"device": e.get("device"), "splits": e.get("splits")}
    return {
        "what": "ugt pipeline --preset smoke --vision on the GPU: every stage's GPU code path, the vision branch "
                "(cameras, V-Encoder, vision student and eval) included",
        "card": card, "date": date, "step": steps.get("smoke_gpu"),
        "stage_seconds": _stage_seconds(logs, "smoke_gpu.log"),
        "vision_branch_ran": "eval_vision" in evals,
        "evals": evals,
        # device_session's teach_resume step: 2 teachers trained 2 iterations, then resumed on to 4 on the GPU
        "teach_resume": ({"step": steps.get("teach_resume"), "done": _load(res / "teach_resume_gpu.json")}
                         if (res / "teach_resume_gpu.json").is_file() else None),
        "note": "smoke sizes (a handful of objects, 3 PPO iterations): the success rates mean nothing",
    }


def _teacher_rate(done: dict) -> float | None:
    """A teacher's training env-steps/s: all its steps over all its training time (train_seconds sums the
    resumed calls of the K-teacher loop), else this run's steps over this run's seconds."""
    total, sec = done.get("env_steps"), done.get("train_seconds")
    if not (total and sec):
        total, sec = done.get("env_steps_this_run", total), done.get("seconds")
    return round(total / sec, 1) if total and sec else None


CURVE_TAGS = ("/success", "Train/mean_reward", "Train/mean_episode_length", "Policy/mean_std", "/reward/R_d",
              "/reward/f_c", "/reward/R_o", "/reward/R_l", "/reward/R_g", "/reward/R_s", "/guard/workspace")
CURVE_POINTS = 200  # per teacher and tag: every k-th iteration (and the last), which a 10,000-iteration run needs


def teacher_curves(teachers_dir: Path, card: str, date: str) -> dict | None:
    """Per teacher, the TensorBoard scalars in CURVE_TAGS against the iteration, at most CURVE_POINTS each."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    out = {}
    for folder in sorted(p for p in teachers_dir.iterdir() if p.is_dir()) if teachers_dir.is_dir() else []:
        acc = EventAccumulator(str(folder), size_guidance={"scalars": 0})  # 0: keep every event
        acc.Reload()
        have = set(acc.Tags().get("scalars", []))
        curves = {}
        for tag in CURVE_TAGS:
            if tag not in have:
                continue
            last = {}
            for e in acc.Scalars(tag):  # a resumed run logs its iterations again: the later value wins
                last[int(e.step)] = float(e.value)
            steps = sorted(last)
            keep = steps[::max(1, -(-len(steps) // CURVE_POINTS))]
            if keep and keep[-1] != steps[-1]:
                keep.append(steps[-1])
            curves[tag] = {"iteration": keep, "value": [round(last[i], 5) for i in keep]}
        if curves:
            out[folder.name] = curves
    if not out:
        return None
    return {"what": "each teacher's training curves (its TensorBoard scalars, every k-th iteration)", "card": card,
            "date": date, "tags": list(CURVE_TAGS), "teachers": out}


def append_bench_env_run(path: Path, new: dict | None) -> None:
    """bench_env.json keeps one entry per GPU run: append new (a bench_env.py result) unless that run is in."""
    if not new:
        return
    old = _load(path) or {}
    runs = old.get("runs") or ([old] if old else [])
    # re-running on the same tarball must not add the run twice
    runs = [r for r in runs if (r.get("card"), r.get("date")) != (new.get("card"), new.get("date"))]
    _write(path, {"benchmark": new.get("benchmark"), "runs": runs + [new],
                  "note": "one entry per GPU run; compare cases only within a run"})


def plot_teacher_curves(curves: dict, path: Path) -> None:
    """Success and return against the iteration, one line per teacher."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    for oid, c in curves["teachers"].items():
        for ax, tag in zip(axes, ("/success", "Train/mean_reward")):
            if tag in c:
                ax.plot(c[tag]["iteration"], c[tag]["value"], label=oid, lw=1)
    for ax, title in zip(axes, ("training success (episodes ended in the iteration)", "mean return")):
        ax.set_xlabel("PPO iteration")
        ax.set_title(title)
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=6, ncol=2)
    fig.suptitle(f"teachers: {curves['card']}, {curves['date']}", fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    print(f"wrote {path}")


def _sum_counts(dicts) -> dict | None:
    """{key: sum} over the dicts that are there (None where none is)."""
    present = [d for d in dicts if isinstance(d, dict)]
    if not present:
        return None
    out: dict = {}
    for d in present:
        for k, v in d.items():
            out[k] = out.get(k, 0) + int(v)
    return out


def teachers(run: Path, card: str, date: str, bench: dict | None, steps: dict, stages: dict,
             target: int | None) -> dict | None:
    tdir = run / "teachers"
    if not tdir.is_dir():
        return None
    from ugt.data.cli import kept_lengths
    from ugt.data.store import open_store
    from ugt.teachers.train import read_calls  # each teacher's calls.jsonl

    ev = (_load(tdir / "eval.json") or {}).get("objects", {})
    lib = _load(run / "library" / "library.json") or {}
    lib_objects = {o["id"]: o for o in lib.get("objects", [])} if isinstance(lib.get("objects"), list) else {}
    cats = {k: o.get("category") for k, o in lib_objects.items()}

    def physical(oid: str) -> dict:  # what the object weighs and measures: does a teacher's failure follow it?
        o = lib_objects.get(oid, {})
        return {"mass_g": round(o["mass"] * 1000, 1) if "mass" in o else None,
                "max_dim_cm": round(o["max_dim"] * 100, 1) if "max_dim" in o else None}
    man = _load(run / "trajectories" / "manifest.json") or {}
    stored = man.get("objects", {})
    # per object, the kept trajectories' lengths and how many left the goal before the trim (not held)
    lengths = kept_lengths(open_store(run / "trajectories")) if man else {}
    records = []
    cfg = None
    versions = None  # the stack the teachers trained on (done.json since session 32; one per run)
    for d in sorted(p for p in tdir.iterdir() if p.is_dir()):
        done, c = _load(d / "done.json"), _load(d / "config.json")
        cfg = cfg or c
        versions = versions or (done or {}).get("versions")
        e = ev.get(d.name, {})
        if done is None:  # trained but not finished (no done.json): listed, with its eval if it had one
            records.append({"object": d.name, "category": cats.get(d.name), **physical(d.name), "finished": False,
                            "success_rate": e.get("success_rate"), "eval_episodes": e.get("episodes"),
                            "trajectories": stored.get(d.name, {}).get("trajectories", 0)})
            continue
        K = int(done.get("together", 1))
        sec = float(done.get("train_seconds") or done.get("seconds") or 0.0)
        records.append({
            "object": d.name, "category": cats.get(d.name), **physical(d.name), "finished": True,
            "success_rate": e.get("success_rate"), "eval_episodes": e.get("episodes"),
            "eval_guard_resets": e.get("guard_resets"), "eval_guard_reasons": e.get("guard_reasons"),
            "eval_guard_object_exits": e.get("guard_object_exits"),  # which way guard-cut objects left (teach eval since session 17)
            **{f"eval_{k}": e.get(k) for k in ("success_rate_before_guard", "held_rate", "contact_fraction", "lifted_fraction",
                                               "mean_max_lift_m", *HOLD_FIELDS) if k in e},
            "iterations": done.get("iterations"), "stopped_by": done.get("stopped_by"),
            "env_steps": done.get("env_steps"),
            "env_steps_per_s": _teacher_rate(done),
            "env_steps_per_s_all_teachers": done.get("env_steps_per_s_all"),
            "train_seconds": round(sec, 1), "gpu_minutes": round(sec / 60 / K, 3), "together": K,
            "trajectories": stored.get(d.name, {}).get("trajectories", 0),
            "trajectory_steps": stored.get(d.name, {}).get("steps", 0),
            "trajectory_lengths": lengths.get(d.name),  # min / median / max and left_goal_early (ugt trajectories info)
            "loop_split_s": done.get("loop_split_s"),  # the finishing call's loop: env.step / rest / update / ...
            "lockstep_iterations": done.get("lockstep_iterations"),  # that loop's iterations (all K teachers' worlds)
            # every call that trained it (teachers/<id>/calls.jsonl, from session 16 on): iterations, loop split
            "calls": [{k: c.get(k) for k in ("iterations_this_run", "seconds", "batched_update", "loop_split_s",
                                             "setup_s", "stopped_by_signal")} for c in read_calls(d)] or None,
        })
    if not records:
        return None
    rates = [r["success_rate"] for r in records if r["success_rate"] is not None]
    finished = [r for r in records if r["finished"]]
    gpu_h = sum(r["gpu_minutes"] for r in finished) / 60  # each teacher's share of the lockstep walls it ran in
    paper = ((bench or {}).get("together") or {}).get("teachers_per_gpu_hour_paper_iterations")
    t = (cfg or {}).get("teach", cfg) or {}
    out = {
        "what": "dedicated PPO teachers trained together on one GPU (configs/demo_lease.yaml via tools/device_session.sh)",
        "card": card, "date": date, "versions": versions,
        # the scene the teachers trained in (teach.env.scene, every key): a PRESET_SET such as a solver cap or the finger
        # force limits shows only there
        "config": {**{k: t.get(k) for k in ("worlds", "together", "iterations", "max_minutes", "num_steps_per_env")},
                   "scene": (t.get("env") or {}).get("scene")} if isinstance(t, dict) else None,
        "teachers": len(records),
        "teachers_finished": len(finished),
        "mean_success_rate": round(sum(rates) / len(rates), 4) if rates else None,
        "teachers_at_or_above_0.8": sum(1 for r in rates if r >= 0.8),
        # the paper's metric: a sticky success flag, so an episode the guard cut after the goal still counts
        "teachers_at_or_above_0.8_before_guard": sum(
            1 for r in records if (r.get("eval_success_rate_before_guard") or 0.0) >= 0.8) if any(
            "eval_success_rate_before_guard" in r for r in records) else None,
        # the stricter count: the object still at the goal after the last step (teach eval since session 21)
        "teachers_held_at_or_above_0.8": sum(1 for r in records if (r.get("eval_held_rate") or 0.0) >= 0.8) if any(
            "eval_held_rate" in r for r in records) else None,
        # which way the guard-cut objects left, summed over every teacher's evaluation
        "eval_guard_object_exits_total": _sum_counts(r.get("eval_guard_object_exits") for r in records),
        "teachers_per_gpu_hour": paper,
        "teachers_per_gpu_hour_this_run": round(len(finished) / gpu_h, 2) if gpu_h else None,
        # the run's own loop, scaled to the paper's iterations (each teacher counts iterations / 10,000)
        "teachers_per_gpu_hour_this_run_at_paper_iterations": round(
            sum((r["iterations"] or 0) / PAPER_ITERATIONS for r in finished) / gpu_h, 2) if gpu_h else None,
        "teachers_per_gpu_hour_note": "teachers_per_gpu_hour: at the paper's 10,000 iterations, from bench_teachers "
                                      "(K trained together, same card); _this_run: these teachers over the GPU time "
                                      "they took (gpu_minutes = train_seconds / K of the run that finished them), at "
                                      "this run's iterations; _this_run_at_paper_iterations: the same loop time "
                                      "per teacher-iteration, scaled to 10,000 iterations each",
        "trajectories_target": target,
        "trajectories_total": sum(r["trajectories"] for r in records),
        "objects": records,
        "pipeline_stage_seconds": stages,
        "session_steps": steps,
    }
    if bench:
        out["bench_teachers"] = {k: bench.get(k) for k in ("what", "card", "one_by_one", "together", "speedup_loop",
                                                            "speedup_wall", "paper_iterations", "singles_timed")}
    return out


def _seeds(run: Path) -> list[int]:
    """The extra training seeds the lease ran (device_session's STUDENT_SEEDS: eval_seed<N>/, eval_k0_seed<N>/)."""
    import re

    return sorted({int(m.group(1)) for p in run.glob("eval*_seed*") if (m := re.fullmatch(r"eval(?:_k0)?_seed(\d+)", p.name))})


def _against_teachers(run: Path, e: dict, student: str) -> dict | None:
    """The student beside its teachers (ugt.evaluation.teachers) where its eval ran without ``--teachers``
    (leases before session 24): from the lease's teach eval and the manifests of the student's stores."""
    from ugt.evaluation.teachers import compare_with_teachers, store_teachers

    teach = _load(run / "teachers" / "eval.json")
    if not teach or not isinstance(teach.get("objects"), dict):
        return None
    rec = _load(run / student / "distill.json") or {}
    stores = [run / Path(st).name for st in rec.get("stores") or []]  # the device's paths, packed under run/
    return {**compare_with_teachers(e["objects"], teach["objects"], store_teachers(stores)),
            "teacher_eval": "teachers/eval.json", "computed_by": "tools/session_results.py"}


# (name in eval_demo.json, eval folder, student folder) of every student a lease may run (extra seeds aside); their
# eval folders' reports are copied into demo/
STUDENT_RUNS = (("K=12", "eval", "student"), ("K=0", "eval_k0", "student_k0"),
                ("K=12 vision", "eval_vision", "student_vision"), ("K=12 trim 60", "eval_trim60", "student_trim60"),
                ("K=12 noise", "eval_noise", "student_noise"), ("K=12 keep held", "eval_keepheld", "student_keepheld"),
                ("K=12 DAgger round", "eval_dagger1", "student_dagger1"), ("K=12 long", "eval_long", "student_long"),
                ("DAgger", "eval_dagger", "dagger"), ("K=12 eval set", "eval_set", "student"))


def _dagger_store(store: Path) -> dict | None:
    """A DAgger round's store (``ugt rollout --policy``) in brief: its size, who acted, DAgger's beta
    (rollout.teacher_mix, 0 where the config names none) and the action noise; None where it was not packed."""
    m = _load(store / "manifest.json")
    if not m or not isinstance(m.get("config"), dict):
        return None
    c = m["config"]
    return {"trajectories": m.get("trajectories"), "steps": m.get("steps"),
            "acting": (c.get("acting") or {}).get("policy"), "teacher_mix": c.get("teacher_mix", 0.0),
            "action_noise": c.get("action_noise", 0.0)}


def eval_demo(run: Path, card: str, date: str) -> dict | None:
    out = {"card": card, "date": date, "setting": "state", "students": {}}
    seeds = _seeds(run)
    seeded = [(f"{k} seed {sd}", f"eval{sfx}_seed{sd}", f"student{sfx}_seed{sd}")
              for sd in seeds for k, sfx in (("K=12", ""), ("K=0", "_k0"))]
    for name, folder, student in (*STUDENT_RUNS, *seeded):
        e = _load(run / folder / "eval.json")
        if e is None:
            continue
        tr = _student_train(run / student) if student != "dagger" else _dagger_train(run / student)
        out["students"][name] = {
            "splits": e["splits"], "sizes": e["sizes"], "timing": e["timing"], "device": e["device"],
            "versions": e.get("versions"),  # eval.json since session 32
            # the scene it was evaluated in (env.scene, every key): a PRESET_SET such as a solver cap shows only there
            "scene": ((e.get("config") or {}).get("env") or {}).get("scene"),
            "parameters": e["policy"].get("parameters"), "student_steps": e["policy"].get("step"),
            "train": {**{k: tr.get(k) for k in ("steps", "loss", "seconds", "device", "world_size")},
                      **{k: tr[k] for k in ("env_steps", "worlds") if k in tr},  # DAgger's online samples
                      **({"from_log_csv": True} if tr.get("from_log_csv") else {}),
                      **(_student_rate(run / student) if student != "dagger" else {})},
            "objects": {k: {kk: v[kk] for kk in ("split", "category", "success", "held", *HOLD_FIELDS, "episodes",
                                                 "broken", "guard_reasons") if kk in v}
                        for k, v in e["objects"].items()},
            "against_teachers": e.get("against_teachers") or _against_teachers(run, e, student),
        }
        if folder == "eval_dagger1":  # what the round trained on beside the first store: its DAgger rollout
            out["students"][name]["dagger_store"] = _dagger_store(run / "trajectories_dagger1")
    if "K=12 vision" in out["students"]:
        out["setting"] = "state and vision"
    if "K=12" in out["students"] and "K=0" in out["students"]:
        out["k12_vs_k0"] = paired_comparison(out["students"]["K=12"]["objects"], out["students"]["K=0"]["objects"])
    st = out["students"]
    # device_session's variants: the same teachers rolled out again under other rollout keys, or the same store
    # learnt for longer
    same = ", same teachers, rollout poses, S-Encoder and eval poses"
    for key, other, names, what in (
            ("trim_vs_trim60", "K=12 trim 60", ("trim", "trim60"),
             "K = 12 on the preset's rollout.trim_after_success (K=12) against the paper's 60 (K=12 trim 60)" + same),
            ("noise_vs_none", "K=12 noise", ("none", "noise"),
             "K = 12 on the preset's rollout (K=12) against one with rollout.action_noise (K=12 noise)" + same),
            ("keepheld_vs_success", "K=12 keep held", ("success", "keep_held"),
             "K = 12 on the preset's rollout, which keeps the successful episodes (K=12), against one keeping only those "
             "still at the goal at the end (rollout.keep: held; K=12 keep held)" + same),
            ("daggerround_vs_k12", "K=12 DAgger round", ("k12", "dagger_round"),
             "K = 12 distilled from the store (K=12) against the same student trained on from its weights on that store "
             "and a DAgger round's (the student acting from the rollout poses, its teachers labelling; K=12 DAgger "
             "round)" + same),
            ("long_vs_default", "K=12 long", ("default", "long"),
             "K = 12 trained the preset's length (student.steps or student.epochs; K=12) against one trained longer on the same store (K=12 long)"
             + same),
            ("evalset_vs_k12", "K=12 eval set", ("preset", "eval_set"),
             "the same K = 12 checkpoint evaluated under the run's preset (K=12) and again under device_session's "
             "EVAL_SET keys (K=12 eval set; each one's scene names what it ran under), same teachers and eval poses"),
            ("dagger_vs_k12", "DAgger", ("k12", "dagger"),
             "K = 12 distilled offline from the store (K=12) against the paper's DAgger baseline, an MLP distilled "
             "online from the same teachers on their train poses (DAgger), same S-Encoder and eval poses")):
        if "K=12" in st and other in st:
            out[key] = {"what": what + "; success object by object, held and mean steps at the goal per split",
                        "success": paired_comparison(st["K=12"]["objects"], st[other]["objects"], names),
                        # per split, as eval.json has them (mean_steps_at_goal since session 23)
                        **{f: {sp: {n: st[who]["splits"][sp].get(f) for n, who in zip(names, ("K=12", other))}
                               for sp in st["K=12"]["splits"] if sp in st[other]["splits"]}
                           for f in ("held", "mean_steps_at_goal")}}
    pairs = [("", "K=12", "K=0")] + [(f" seed {sd}", f"K=12 seed {sd}", f"K=0 seed {sd}") for sd in seeds]
    pairs = [(tag, a, b) for tag, a, b in pairs if a in st and b in st]
    if len(pairs) > 1:  # more than one training seed of both: each seed's comparison, and over the seeds
        out["k12_vs_k0_by_seed"] = {("seed 0" if not tag else tag.strip()): paired_comparison(st[a]["objects"], st[b]["objects"])
                                    for tag, a, b in pairs}
        out["k12_vs_k0_over_seeds"] = seed_summary([(st[a], st[b]) for _, a, b in pairs])
    return out if out["students"] else None


def seed_summary(pairs: list[tuple[dict, dict]]) -> dict:
    """K = 12 against K = 0 over several training seeds (each pair: one seed's two students, same eval poses):
    per split, each student's success per seed, their mean and range, and object by object the mean over seeds
    of the difference, with how many objects each student wins on that mean."""
    out = {}
    for split in pairs[0][0]["splits"]:
        a = [p[0]["splits"].get(split, {}).get("success") for p in pairs]
        b = [p[1]["splits"].get(split, {}).get("success") for p in pairs]
        if None in a or None in b:  # a split without objects, or missing from a seed's eval: nothing to compare
            continue
        diffs: dict[str, list[float]] = {}
        for sa, sb in pairs:
            for obj, r in sa["objects"].items():
                if r["split"] == split and obj in sb["objects"]:
                    diffs.setdefault(obj, []).append(r["success"] - sb["objects"][obj]["success"])
        per_obj = [sum(d) / len(d) for d in diffs.values() if len(d) == len(pairs)]
        out[split] = {"seeds": len(pairs),
                      "k12_success": {"per_seed": a, "mean": round(sum(a) / len(a), 4), "range": [min(a), max(a)]},
                      "k0_success": {"per_seed": b, "mean": round(sum(b) / len(b), 4), "range": [min(b), max(b)]},
                      **_wins(per_obj)}
    return out


def _wins(diffs: list[float], names: tuple[str, str] = ("k12", "k0")) -> dict:
    """Per-object differences (A minus B: K = 12 minus K = 0 unless ``names`` says otherwise): their count and
    mean, and how many objects each student wins."""
    return {"objects": len(diffs), "mean_difference": round(sum(diffs) / len(diffs), 4) if diffs else None,
            f"{names[0]}_better": sum(x > 0 for x in diffs), f"{names[1]}_better": sum(x < 0 for x in diffs),
            "ties": sum(x == 0 for x in diffs)}


def paired_comparison(a: dict, b: dict, names: tuple[str, str] = ("k12", "k0")) -> dict:
    """Two students object by object on the same eval poses (K = 12 against K = 0 by default), per split: the
    mean of the per-object differences and how many objects each wins. One training seed each, so a split's mean
    over a handful of objects says little by itself; the win count shows whether a gap is broad or one object's."""
    out = {}
    for obj, r in a.items():
        if obj in b:
            out.setdefault(r["split"], []).append(r["success"] - b[obj]["success"])
    return {split: _wins(d, names) for split, d in out.items()}


def _student_train(folder: Path) -> dict:
    """The student's train.json; where a later call found the run finished and rewrote it with loss NaN and its
    own seconds (before session 16's fix in ugt.student.train), the loss and elapsed seconds of log.csv's last row."""
    from ugt.io import csv_rows

    tr = dict(_load(folder / "train.json") or {})
    loss = tr.get("loss")
    if tr and (loss is None or loss != loss) and tr.get("resumed_from") == tr.get("step"):
        rows = csv_rows(folder / "log.csv")
        if rows:
            tr["loss"], tr["seconds"] = float(rows[-1]["loss"]), float(rows[-1]["elapsed_s"])
            tr["from_log_csv"] = True
    return tr


def _student_rate(folder: Path) -> dict:
    """The student's training speed from its log.csv (ugt.student.train.log_speed)."""
    from ugt.io import csv_rows
    from ugt.student.train import log_speed

    return log_speed(csv_rows(folder / "log.csv"))


def _dagger_train(folder: Path) -> dict:
    """The DAgger run's last training call as ``ugt dagger`` recorded it in dagger.json (since session 24), in the
    students' keys (steps = Distillation updates, loss = the last behaviour loss)."""
    last = (_load(folder / "dagger.json") or {}).get("last_run") or {}
    whole = last.get("resumed_from") == 0  # one call trained it all: its seconds and samples are the run's
    return {"steps": last.get("iterations"), "loss": last.get("behavior"),
            "seconds": last.get("seconds") if whole else None, "device": last.get("device"), "world_size": 1,
            "env_steps": last.get("env_steps") if whole else None, "worlds": last.get("worlds")} if last else {}


def encoder_training(run: Path, card: str, date: str) -> dict | None:
    """The pipeline's S-Encoder run as the encoder's training-speed figure (its own train.json)."""
    from ugt.io import csv_rows

    tr = _load(run / "encoder_s" / "train.json")
    if not tr:
        return None
    cfg = tr.get("config") or {}
    rate, source = tr.get("samples_per_s"), "train.json"
    if rate is None:  # a no-op re-run overwrote train.json (fixed since); the run's own log windows still have it
        rows = csv_rows(run / "encoder_s" / "log.csv")
        rates = sorted(float(r["samples_per_s"]) for r in rows[1:] if r.get("samples_per_s"))  # first window: warm-up
        rate, source = (rates[len(rates) // 2], "median of log.csv windows after the first") if rates else (None, None)
    return {"card": card, "date": date, "what": "S-Encoder training inside the demo pipeline (ugt encoder train --kind s)",
            "samples_per_s": rate, "samples_per_s_source": source, "batch_size": cfg.get("batch_size"),
            "points": cfg.get("points"), "iterations": tr.get("iterations"), "elapsed_s": tr.get("elapsed_s"),
            "bf16": tr.get("bf16"), "final_loss": tr.get("final_loss"), "device": tr.get("device")}


def teachers_trained_earlier(res: Path, logs: Path) -> str | None:
    """Where this lease's teachers came from, if it did not train them: device_session's TEACHERS_FROM record
    (since session 29), else the pipeline's own line that every teacher was already done (session 29's tarball)."""
    marker = res / "teachers_from.txt"
    if marker.is_file():
        return marker.read_text().strip() or "an earlier lease"
    log = logs / "pipeline.log"
    if log.is_file():
        m = re.search(r"^teach: (\d+) objects on this rank \((\d+) done, 0 to train\)", log.read_text(), re.M)
        if m and m.group(1) == m.group(2):
            return "an earlier lease (the pipeline found every teacher done)"
    return None


def teachers_reeval(run: Path, card: str, date: str, source: str, earlier: dict | None) -> dict | None:
    """Teach eval of teachers trained in an earlier lease: this card's success and held per teacher, beside the
    figures that teachers.json (the lease that trained them) holds for the same checkpoints."""
    ev = _load(run / "teachers" / "eval.json") or {}
    objs = ev.get("objects") or {}
    if not objs:
        return None
    before = {r["object"]: r for r in (earlier or {}).get("objects", []) if isinstance(r, dict) and "object" in r}
    rows, diffs = [], []
    for oid, e in sorted(objs.items()):
        b = before.get(oid, {})
        if b.get("iterations") is not None and e.get("iterations") is not None and b["iterations"] != e["iterations"]:
            b = {}  # teachers.json is another lease's teachers: no comparison
        row = {"object": oid, "checkpoint": e.get("checkpoint"), "teacher_hash": e.get("teacher_hash"),
               "success_rate": e.get("success_rate"), "held_rate": e.get("held_rate"), "episodes": e.get("episodes"),
               "earlier_success_rate": b.get("success_rate"), "earlier_held_rate": b.get("eval_held_rate")}
        if row["success_rate"] is not None and row["earlier_success_rate"] is not None:
            diffs.append(row["success_rate"] - row["earlier_success_rate"])
        rows.append(row)
    rates = [r["success_rate"] for r in rows if r["success_rate"] is not None]
    return {
        "what": "ugt teach eval of teachers trained in an earlier lease, on this lease's card (not trained here: "
                "teachers.json keeps the lease that trained them)",
        "card": card, "date": date, "teachers_from": source,
        "earlier": {k: (earlier or {}).get(k) for k in ("card", "date", "mean_success_rate")} if earlier else None,
        "teachers": len(rows),
        "mean_success_rate": round(sum(rates) / len(rates), 4) if rates else None,
        "teachers_at_or_above_0.8": sum(1 for r in rates if r >= 0.8),
        "success_diff_vs_earlier": {"objects": len(diffs), "mean": round(sum(diffs) / len(diffs), 4),
                                    "max_abs": round(max(abs(d) for d in diffs), 4),
                                    "same": sum(1 for d in diffs if abs(d) < 1e-9)} if diffs else None,
        "objects": rows,
    }


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("session", type=Path, help="session.tar.gz from tools/device_session.sh")
    ap.add_argument("--out", type=Path, default=Path("docs/results"))
    ap.add_argument("--preset", default="configs/demo_lease.yaml", help="the preset the session ran (for M)")
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        with tarfile.open(a.session) as tf:
            tf.extractall(tmp, filter="data")
        root = Path(tmp)
        res, logs, run = root / "results", root / "logs", root / "results" / "run"
        card = (res / "card.txt").read_text().strip() if (res / "card.txt").is_file() else "unknown"
        # CPU model, cores and a CPU probe (device_session since session 34): the launch-bound loops follow the host
        host = (res / "host.txt").read_text().strip() if (res / "host.txt").is_file() else None
        date = _load(res / "bench_env.json").get("date") if (res / "bench_env.json").is_file() else None
        date = date or time.strftime("%Y-%m-%d", time.gmtime(a.session.stat().st_mtime))
        steps, stages = _steps(logs), _stage_seconds(logs)
        bench_t = _load(res / "bench_teachers.json")
        from ugt.config import load_section
        from ugt.teachers.config import RolloutConfig

        target = load_section(a.preset, "rollout", RolloutConfig).trajectories_per_object
        source = teachers_trained_earlier(res, logs)
        if source:  # evaluated here, trained elsewhere: teachers.json stays the training lease's record
            r = teachers_reeval(run, card, date, source, _load(a.out / "teachers.json"))
            if r:
                _write(a.out / "teachers_reeval.json", r)
        else:
            t = teachers(run, card, date, bench_t, steps, stages, target)
            if t:
                t["host"] = host
                _write(a.out / "teachers.json", t)
            else:
                print("teachers: not in this session")
        e = eval_demo(run, card, date)
        if e:
            e["pipeline_stage_seconds"] = stages
            e["host"] = host
            _write(a.out / "eval_demo.json", e)
            for _, folder, _ in STUDENT_RUNS:
                src = run / folder
                if src.is_dir():
                    dst = a.out / "demo" / folder
                    dst.mkdir(parents=True, exist_ok=True)
                    for f in src.iterdir():
                        if f.suffix in (".md", ".png", ".json") and f.name != "eval.json":
                            shutil.copy2(f, dst / f.name)
        else:
            print("eval_demo: not in this session")
        sm = smoke_gpu(res, logs, card, date, steps)
        if sm:
            sm["host"] = host
            _write(a.out / "smoke_gpu.json", sm)
        for name in ("bench_teachers.json", "bench_camera.json", "bench_ppo_update.json", "bench_reader_gpuhost.json",
                     "bench_env_policy.json", "bench_env_scripted.json", "bench_distill.json", "bench_student.json",
                     "bench_env_alt.json"):
            if (res / name).is_file():
                _write(a.out / name, _load(res / name))
        enc = encoder_training(run, card, date)
        if enc:
            _write(a.out / "encoders.json", {**(_load(a.out / "encoders.json") or {}), "gpu_training": enc})
        for name in ("bench_env.json", "bench_env_more.json"):  # bench_env_more: the same lease's later cases
            append_bench_env_run(a.out / "bench_env.json", _load(res / name))
        tgz = a.session.with_name("teacher_curves.tar.gz")
        if tgz.is_file():
            with tarfile.open(tgz) as tf:
                tf.extractall(root / "curves", filter="data")
            curves = teacher_curves(root / "curves" / "teachers", card, date)
            if curves:
                _write(a.out / "teacher_curves.json", curves)
                plot_teacher_curves(curves, a.out / "teacher_curves.png")
        else:
            print(f"teacher curves: no {tgz.name} beside {a.session.name}")
        for f in sorted(logs.glob("*.log")):
            print(f"log: {f.name} ({f.stat().st_size} bytes)")


if __name__ == "__main__":
    main()

"""``ugt pipeline``: every stage end to end, resuming whatever is already done.

    hand -> library -> poses -> teachers -> teacher eval -> rollout -> S-Encoder -> student -> eval/report
    (pipeline.dagger_rounds, ours) -> per round: the student's DAgger rollout -> student trained on -> eval
    (pipeline.vision)  -> vision rollout -> V-Encoder pairs -> V-Encoder -> vision student -> vision eval
                       -> (pipeline.dagger_rounds) the same rounds for the vision student, its cameras on
                       -> one report with the state and vision rows side by side (out/report.md)

Each stage is the same sub-command a user runs by hand (called in-process), so the pipeline behaves exactly
like the documented commands, and each stage resumes on its own (the library skips built objects, poses
and teachers skip finished objects, rollout skips stored episodes, the encoder and student continue their
checkpoints). The ``pipeline`` section of the preset says which library and how many objects per split,
and whether the vision branch runs (``vision``). The vision branch reuses the state branch's teachers and
S-Encoder: the teachers (state policies) are rolled out again with the cameras on (``ugt rollout --vision``,
cameras from the preset's ``rollout.cameras``) into ``trajectories_vision``; ``pairs_vision.npz`` is built
once from that store (delete it to rebuild); the V-Encoder is distilled from the S-Encoder; the vision
student is evaluated in an env rendering the same cameras (``StudentPolicy``).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from pydantic import Field

from ugt import UgtError
from ugt.config import StrictModel, load_section, validate_config
from ugt.io import out_folder


class PipelineConfig(StrictModel):
    """The ``pipeline`` section: the library and how many of its objects each stage uses (None = all)."""

    library: str = "default"  # a library preset in configs/libraries
    train_objects: int | None = Field(None, ge=1)  # teachers, rollout and the student's seen objects
    test_seen_objects: int | None = Field(None, ge=0)  # unseen objects of seen categories (eval only)
    test_unseen_objects: int | None = Field(None, ge=0)  # unseen categories (eval only)
    vision: bool = False  # also run the vision branch (cameras: slow on a CPU) after the state stages
    vision_trajectories: int | None = Field(None, ge=1)  # M of the vision rollout (None: rollout's); its store
    # holds a [1024, 3] float16 cloud per step, ~40x a state step
    # Roll out (state and vision) only the teachers whose `teach eval` success rate is above this; None: all.
    # A teacher that succeeded on none of its evaluation poses fills no quota: in the session-4 H100 lease 11 of
    # 16 such teachers ran all 500 rollout poses for nothing.
    rollout_min_teacher_success: float | None = Field(None, ge=0.0, lt=1.0)
    # DAgger rounds after each student (ours, not the paper's; 0 = the paper's method): round k lets the
    # previous student act from the rollout poses while the teachers label its states (trajectories_dagger<k>),
    # trains on from its weights over every store so far (student_dagger<k>) and evaluates it (eval_dagger<k>);
    # with the vision branch on, the same for the vision student (*_vision_dagger<k>, rendering its cameras).
    dagger_rounds: int = Field(0, ge=0)
    dagger_round_epochs: float | None = Field(None, gt=0)  # passes a round trains (None: student.epochs/steps)


def select_objects(library: Path, cfg: PipelineConfig) -> dict[str, list[str]]:
    """The first N objects of each split in library order (index-first: one per family before repeats)."""
    from ugt.assets.library import load_library

    lib = load_library(library)
    counts = {"train": cfg.train_objects, "test_seen_category": cfg.test_seen_objects,
              "test_unseen_category": cfg.test_unseen_objects}
    return {split: lib.ids(split=split)[:n] if n is not None else lib.ids(split=split) for split, n in counts.items()}


def check_one_env(preset: str) -> None:
    """The teachers train and roll out in the preset's ``teach.env``, the students are evaluated in its ``env``:
    a preset where the two differ (one of them given a setting the other lacks) would compare students and
    teachers in different physics or tasks, which eval only notes afterwards. Refused before the first stage.
    The reward's weights and shaping are left out: they shape only the teachers' training, and a variant may set
    them in teach.env alone (tools/preset_set.py); its success threshold decides success in both."""
    from ugt.sim.env import EnvConfig, env_differences
    from ugt.teachers.config import TeachConfig

    def met(env) -> dict:  # what a policy meets: all but the reward's weights and shaping
        d = env.model_dump(mode="json")
        d["reward"] = {"success_threshold": d["reward"]["success_threshold"]}
        return d

    differs = env_differences(met(load_section(preset, "teach", TeachConfig).env),
                              met(load_section(preset, "env", EnvConfig)))
    if differs:
        raise UgtError(f"{preset}: the env section (the students' evaluation) and teach.env (the teachers' training "
                       f"and rollout) differ: {'; '.join(differs)}; give both the same settings (a YAML anchor, as "
                       f"configs/presets/smoke.yaml does)")


def run_pipeline(preset: str, out: Path, device: str | None = None, vision: bool | None = None) -> Path:
    """Run every stage for ``preset`` into ``out``; return the path of the evaluation report (with the
    vision branch: the combined state + vision report ``out/report.md``)."""
    from ugt.assets.config import library_preset_path
    from ugt.cli import main
    from ugt.devices import resolve_device

    cfg = load_section(preset, "pipeline", PipelineConfig, None if vision is None else {"vision": vision})
    # Everything the stages will read is checked before the first one writes: a typo in the teach section
    # or a wrong --device must not surface after the library has been built.
    validate_config(preset)
    check_one_env(preset)
    library_preset_path(cfg.library)
    if device:
        resolve_device(device)
    out = out_folder(out, "pass a folder for the run (it is created if missing)")
    out.mkdir(parents=True, exist_ok=True)
    lib, teachers, store = out / "library", out / "teachers", out / "trajectories"
    encoder, student, evaluation = out / "encoder_s", out / "student", out / "eval"
    dev = ["--device", device] if device else []
    timings: dict[str, float] = {}

    def stage(name: str, argv: list[str], partial_ok: bool = False) -> None:
        print(f"\n=== {name}: ugt {' '.join(argv)}", flush=True)
        t0 = time.perf_counter()
        code = main(argv)
        timings[name] = round(time.perf_counter() - t0, 1)
        if code == 1 and partial_ok:
            # teach's "some teachers did not finish" and rollout's "some objects have fewer than M
            # trajectories": a few weak or stopped teachers should not sink the run; the later stages use
            # the finished teachers and the trajectories kept (a stage fails if there are none), and the
            # shortfall is printed above (and recorded in the store's manifest)
            print(f"pipeline: stage '{name}' is incomplete (exit 1); continuing with what it produced", flush=True)
            return
        if code != 0:
            raise UgtError(f"pipeline stage '{name}' failed (exit {code}); fix the error above and re-run to resume")

    if not (out / "hand" / "hand.xml").is_file():
        stage("hand", ["assets", "hand", "--out", str(out / "hand")])
    stage("library", ["assets", "build", "--preset", cfg.library, "--out", str(lib)])
    chosen = select_objects(lib, cfg)
    train_ids = chosen["train"]
    every = [i for ids in chosen.values() for i in ids]
    if not train_ids:
        raise UgtError(f"{lib}: no train objects selected; check the pipeline section of preset '{preset}'")
    stage("poses", ["poses", "--library", str(lib), "--preset", preset, "--objects", *every] + dev)
    stage("teach", ["teach", "--library", str(lib), "--objects", *train_ids, "--out", str(teachers),
                    "--preset", preset] + dev, partial_ok=True)
    stage("teach eval", ["teach", "eval", "--library", str(lib), "--teachers", str(teachers),
                         "--out", str(teachers / "eval.json")] + dev)
    rolled = rollout_objects(teachers / "eval.json", cfg.rollout_min_teacher_success)
    stage("rollout", ["rollout", "--library", str(lib), "--teachers", str(teachers), "--store", str(store),
                      "--preset", preset] + rolled + dev, partial_ok=True)
    stage("encoder", ["encoder", "train", "--kind", "s", "--library", str(lib), "--out", str(encoder),
                      "--preset", preset] + dev)
    resume = ["--resume"] if (student / "checkpoint.pt").is_file() else []
    stage("distill", ["distill", "--store", str(store), "--library", str(lib), "--s-encoder", str(encoder),
                      "--out", str(student), "--preset", preset, "--no-progress"] + resume + dev)
    every, dropped = evaluated_objects(chosen, store)
    if dropped:
        print(f"pipeline: {len(dropped)} train objects have no trajectories and are left out of the evaluation: "
              + " ".join(dropped), flush=True)
    stage("eval", ["eval", "--library", str(lib), "--policy", f"student:{student}", "--s-encoder", str(encoder),
                   "--teachers", str(teachers), "--out", str(evaluation), "--preset", preset, "--no-progress",
                   "--objects", *every] + dev)
    report = evaluation / "report.md"
    # (name, the eval folder before round 1, each round's report)
    rounds = [("dagger", evaluation,
               _dagger_rounds(stage, cfg, preset, out, lib, teachers, encoder, store, every, rolled, dev))]
    if cfg.vision:
        report = _vision_branch(stage, cfg, preset, out, lib, teachers, encoder, every, dev, evaluation, rolled)
        rounds.append(("vision dagger", out / "eval_vision",
                       _dagger_rounds(stage, cfg, preset, out, lib, teachers, out / "encoder_v",
                                      out / "trajectories_vision", every, rolled, dev, setting="vision")))
    print("\nstage seconds: " + ", ".join(f"{k} {v}" for k, v in timings.items()))
    for name, before, reports in rounds:
        for k, r in enumerate(reports, 1):
            print(f"{name} round {k} report: {r}")
            print(f"{name} round {k} against the student before it: {round_change(before, r.parent)}")
            before = r.parent
    print(f"report: {report}")
    return report


def _dagger_rounds(stage, cfg: PipelineConfig, preset: str, out: Path, lib: Path, teachers: Path, encoder: Path,
                   store: Path, every: list[str], rolled: list[str], dev: list[str],
                   setting: str = "state") -> list[Path]:
    """``pipeline.dagger_rounds`` rounds after the student of ``setting`` (``ugt rollout --policy``, ``ugt distill
    --init``): state from ``student``, vision from ``student_vision`` (whose rollouts render its cameras; folders
    ``*_vision_dagger<k>``); returns each round's evaluation report."""
    vision = setting == "vision"
    tag, enc = ("vision_", ["--v-encoder", str(encoder)]) if vision else ("", ["--s-encoder", str(encoder)])
    roll = vision_rollout_args(cfg) if vision else []
    stores, prev, reports = [store], out / ("student_vision" if vision else "student"), []
    epochs = ["--epochs", str(cfg.dagger_round_epochs)] if cfg.dagger_round_epochs else []
    for k in range(1, cfg.dagger_rounds + 1):
        name = f"{'vision ' if vision else ''}dagger {k}"
        store_k, student_k, eval_k = (out / f"{what}_{tag}dagger{k}" for what in ("trajectories", "student", "eval"))
        stage(f"rollout {name}", ["rollout", "--library", str(lib), "--teachers", str(teachers), "--store",
                                  str(store_k), "--preset", preset, "--policy", f"student:{prev}", *roll, *rolled,
                                  *dev], partial_ok=True)
        stores.append(store_k)
        start = ["--resume"] if (student_k / "checkpoint.pt").is_file() else ["--init", str(prev)]
        stage(f"distill {name}", ["distill", *(a for s in stores for a in ("--store", str(s))), "--library",
                                  str(lib), *(["--setting", "vision"] if vision else []), *enc, "--out",
                                  str(student_k), "--preset", preset, "--no-progress"] + start + epochs + dev)
        stage(f"eval {name}", ["eval", "--library", str(lib), "--policy", f"student:{student_k}", *enc, "--teachers",
                               str(teachers), "--out", str(eval_k), "--preset", preset, "--no-progress",
                               "--objects", *every] + dev)
        prev = student_k
        reports.append(eval_k / "report.md")
    return reports


def vision_rollout_args(cfg: PipelineConfig) -> list[str]:
    """``ugt rollout``'s arguments for a vision rollout of the run: the cameras on, M from vision_trajectories."""
    return ["--vision", *(["--trajectories", str(cfg.vision_trajectories)] if cfg.vision_trajectories else [])]


def round_change(before: Path, after: Path) -> str:
    """Per split of two ``ugt eval`` folders, success and held before -> after (what a DAgger round changed)."""
    import json

    def pct(sp: dict) -> str:
        return f"{100 * sp['success']:.1f}/{100 * sp.get('held', float('nan')):.1f}%"

    a, b = (json.loads((d / "eval.json").read_text())["splits"] for d in (before, after))
    return "success/held " + ", ".join(f"{name} {pct(a[name])} -> {pct(b[name])}" for name in b if name in a)


def rollout_objects(teach_eval: Path, min_success: float | None) -> list[str]:
    """``--objects`` for rollout: the teachers whose evaluation success is above ``min_success`` ([] = every
    finished teacher, rollout's default). Raises when the threshold leaves none."""
    import json

    if min_success is None:
        return []
    rates = {o: r["success_rate"] for o, r in json.loads(Path(teach_eval).read_text())["objects"].items()}
    keep = [o for o, r in rates.items() if r > min_success]
    if not keep:
        raise UgtError(f"no teacher in {teach_eval} has an evaluation success rate above "
                       f"pipeline.rollout_min_teacher_success={min_success} (best {max(rates.values(), default=0):.2f}); "
                       "train the teachers longer or lower the threshold")
    print(f"pipeline: rolling out {len(keep)} of {len(rates)} teachers (evaluation success > {min_success}); "
          f"left out: {' '.join(o for o in rates if o not in keep) or 'none'}", flush=True)
    return ["--objects", *keep]


def evaluated_objects(chosen: dict[str, list[str]], store: Path) -> tuple[list[str], list[str]]:
    """(objects the student is evaluated on, train objects left out): the train objects it has trajectories
    of (its seen objects; a teacher that did not finish left none), then every test object."""
    import json

    manifest = json.loads((Path(store) / "manifest.json").read_text()).get("objects", {})
    seen = [o for o in chosen["train"] if manifest.get(o, {}).get("trajectories", 0) > 0]
    dropped = [o for o in chosen["train"] if o not in seen]
    return seen + [o for split, ids in chosen.items() if split != "train" for o in ids], dropped


def _vision_branch(stage, cfg: PipelineConfig, preset: str, out: Path, lib: Path, teachers: Path, encoder_s: Path,
                   every: list[str], dev: list[str], state_eval: Path, rolled: list[str]) -> Path:
    """The vision stages (after the state ones); returns the combined report's path."""
    from ugt.evaluation.report import write_combined_report

    store, pairs = out / "trajectories_vision", out / "pairs_vision.npz"
    encoder, student, evaluation = out / "encoder_v", out / "student_vision", out / "eval_vision"
    stage("rollout vision", ["rollout", "--library", str(lib), "--teachers", str(teachers), "--store", str(store),
                             "--preset", preset, *vision_rollout_args(cfg)] + rolled + dev, partial_ok=True)
    if not pairs.is_file():  # written atomically once the store is complete (rollout fails the pipeline before)
        stage("encoder pairs", ["encoder", "pairs", "--store", str(store), "--library", str(lib), "--out", str(pairs)])
    stage("encoder v", ["encoder", "train", "--kind", "v", "--pairs", str(pairs), "--s-checkpoint", str(encoder_s),
                        "--out", str(encoder), "--preset", preset] + dev)
    resume = ["--resume"] if (student / "checkpoint.pt").is_file() else []
    stage("distill vision", ["distill", "--store", str(store), "--library", str(lib), "--setting", "vision",
                             "--v-encoder", str(encoder), "--out", str(student), "--preset", preset,
                             "--no-progress"] + resume + dev)
    stage("eval vision", ["eval", "--library", str(lib), "--policy", f"student:{student}", "--v-encoder", str(encoder),
                          "--teachers", str(teachers), "--out", str(evaluation), "--preset", preset, "--no-progress",
                          "--objects", *every] + dev)
    write_combined_report({"state": state_eval / "eval.json", "vision": evaluation / "eval.json"}, out)
    return out / "report.md"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("pipeline", help="run every stage end to end (resumes what is done)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", default="smoke", help="smoke (CPU, minutes) | demo (one GPU) | paper | a YAML file")
    p.add_argument("--out", type=Path, default=None, help="run folder (default: runs/<preset>)")
    p.add_argument("--device", default=None, help="override every stage's device (cpu | cuda[:N] | auto)")
    p.add_argument("--vision", action=argparse.BooleanOptionalAction, default=None,
                   help="override pipeline.vision: --vision runs the vision branch after the state stages, "
                        "--no-vision skips it (default: the preset's; on in smoke, demo and paper)")
    p.set_defaults(func=_pipeline)


def _pipeline(args) -> int:
    out = args.out or Path("runs") / Path(str(args.preset)).stem
    run_pipeline(args.preset, out, args.device, args.vision)
    return 0

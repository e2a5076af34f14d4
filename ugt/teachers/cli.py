"""``ugt teach`` (train per-object PPO teachers), ``ugt teach eval`` and ``ugt rollout``."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

SPLITS = ("train", "test_seen_category", "test_unseen_category")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "teach", help="train one PPO teacher per object (resumable; torchrun shards the object list)",
        description="Train into --out/<object_id>/ (TensorBoard log, model_<it>.pt, done.json). A re-run skips "
                    "finished objects and resumes unfinished ones. Under torchrun each rank takes "
                    "objects[RANK::WORLD_SIZE]. `ugt teach eval --help` for evaluation.")
    p.add_argument("--library", type=Path, default=None, help="object library with poses (`ugt poses`)")
    which = p.add_mutually_exclusive_group()
    which.add_argument("--objects", nargs="+", default=None, metavar="ID", help="object ids")
    which.add_argument("--split", choices=SPLITS, default=None, help="every object of this library split")
    p.add_argument("--limit", type=int, default=None, help="only the first N objects (in library order)")
    p.add_argument("--out", type=Path, default=None, help="teachers folder")
    p.add_argument("--preset", default="paper",
                   help="smoke | demo | paper, or a YAML file with a teach: section (default: paper)")
    p.add_argument("--resume", action="store_true", help="require every unfinished object to have a checkpoint")
    p.add_argument("--iterations", type=int, default=None, help="override teach.iterations")
    p.add_argument("--worlds", type=int, default=None, help="override teach.worlds (per teacher)")
    p.add_argument("--together", type=int, default=None, help="override teach.together (K teachers in one env)")
    p.add_argument("--max-minutes", type=float, default=None,
                   help="override teach.max_minutes (wall-clock budget per teacher, summed over resumes)")
    p.add_argument("--device", default=None, help="cpu | cuda[:N] | auto (default: the preset's)")
    p.set_defaults(func=_teach)
    a = p.add_subparsers(dest="teach_command", metavar="ACTION")

    e = a.add_parser("eval", help="success rate per object on its evaluation poses -> results JSON",
                     description="Deterministic (mean) actions; teach.eval_episodes episodes per object from the "
                                 "config each teacher was trained with. Resumable: objects already in --out with "
                                 "the same checkpoint are kept.")
    e.add_argument("--library", type=Path, required=True, help="object library with poses")
    e.add_argument("--teachers", type=Path, required=True, help="the --out folder of `ugt teach`")
    e.add_argument("--out", type=Path, required=True, help="results JSON file")
    e.add_argument("--objects", nargs="+", default=None, metavar="ID", help="object ids (default: all teachers)")
    e.add_argument("--episodes", type=int, default=None, help="episodes per object (default: the teacher's config)")
    e.add_argument("--worlds", type=int, default=None, help="worlds per batch (default: the teacher's config)")
    e.add_argument("--device", default=None, help="cpu | cuda[:N] | auto (default: auto)")
    e.set_defaults(func=_eval)

    r = sub.add_parser(
        "rollout", help="teachers' mean actions from the rollout poses -> M successful trajectories per object",
        description="Writes every observation group, the action and the object pose per step into the trajectory "
                    "store; successful episodes only (rollout.keep), trimmed to min(last success, first success + "
                    "rollout.trim_after_success); with --policy, every episode the guard did not cut, whole. "
                    "Resumable: stored (object, pose) pairs and the poses the same teacher failed before (STORE/rollout_failed.json)"
                    " are skipped, an object stops at M.")
    r.add_argument("--library", type=Path, required=True, help="object library with poses")
    r.add_argument("--teachers", type=Path, required=True, help="the --out folder of `ugt teach`")
    r.add_argument("--store", type=Path, required=True, help="trajectory store folder (created or resumed)")
    r.add_argument("--preset", default="paper", help="smoke | demo | paper, or a YAML file with a rollout: section")
    r.add_argument("--objects", nargs="+", default=None, metavar="ID", help="object ids (default: finished teachers)")
    r.add_argument("--trajectories", type=int, default=None, help="override rollout.trajectories_per_object (M)")
    r.add_argument("--worlds", type=int, default=None, help="override rollout.worlds")
    r.add_argument("--vision", action="store_true", default=None,
                   help="override rollout.vision: true (render the cameras of rollout.cameras and store the "
                        "partial clouds, for the V-Encoder and the vision student)")
    r.add_argument("--policy", default=None, metavar="SPEC",
                   help="DAgger data: this policy acts (student:CKPT of `ugt distill`, either setting: a vision "
                        "student renders the cameras of its stores; or dagger:DIR) "
                        "and each world's teacher labels every state with its mean action; every episode the guard "
                        "did not cut is kept whole, M per object (then `ugt distill --init CKPT` on both stores)")
    r.add_argument("--s-encoder", type=Path, default=None,
                   help="with --policy student:...: the S-Encoder it was distilled with (default: its distill.json's)")
    r.add_argument("--v-encoder", type=Path, default=None,
                   help="with --policy student:... of the vision setting: its V-Encoder (default: its distill.json's)")
    r.add_argument("--device", default=None, help="cpu | cuda[:N] | auto (default: the preset's)")
    r.set_defaults(func=_rollout)


def _overrides(args, names: dict[str, str]) -> dict:
    return {key: getattr(args, attr) for attr, key in names.items() if getattr(args, attr, None) is not None}


def _teach(args) -> int:
    from ugt import UgtError
    from ugt.config import load_section
    from ugt.teachers.config import TeachConfig
    from ugt.teachers.train import train_teachers

    if args.library is None or args.out is None:
        raise UgtError("ugt teach needs --library DIR and --out DIR (and --objects ID... or --split NAME)")
    if args.objects:
        ids = list(args.objects)
    else:
        from ugt.assets.library import load_library

        ids = load_library(args.library).ids(split=args.split)
    if args.limit is not None:
        ids = ids[:max(0, args.limit)]
    if not ids:
        raise UgtError(f"no objects selected from {args.library}; check --objects / --split / --limit")
    cfg = load_section(args.preset, "teach", TeachConfig,
                       _overrides(args, {"iterations": "iterations", "worlds": "worlds", "together": "together",
                                         "max_minutes": "max_minutes", "device": "device"}))
    from ugt.teachers.train import done_enough

    res = train_teachers(args.library, ids, cfg, args.out, require_resume=args.resume)
    done = sum(1 for r in res.values() if done_enough(r, cfg))  # iterations reached, or the time budget spent
    print(f"teach: {done}/{len(res)} teachers of this rank finished in {args.out}")
    return 0 if done == len(res) else 1


def _eval(args) -> int:
    from ugt.teachers.evaluate import evaluate_teachers

    r = evaluate_teachers(args.library, args.teachers, args.out, objects=args.objects, episodes=args.episodes,
                          worlds=args.worlds, device=args.device)
    print(f"teach eval: {len(r['objects'])} objects, mean success {r.get('mean_success_rate', 0):.3f} -> {args.out}")
    return 0


def _rollout(args) -> int:
    from ugt.config import load_section
    from ugt.teachers.config import RolloutConfig
    from ugt.teachers.rollout import rollout_teachers

    cfg = load_section(args.preset, "rollout", RolloutConfig,
                       _overrides(args, {"trajectories": "trajectories_per_object", "worlds": "worlds",
                                         "vision": "vision", "device": "device"}))
    acting = None
    if args.policy is not None:
        from ugt.teachers.rollout import acting_policy
        from ugt.teachers.train import teacher_device

        acting = acting_policy(args.policy, args.s_encoder, teacher_device(cfg.device), args.v_encoder)
    elif args.s_encoder is not None or args.v_encoder is not None:
        from ugt import UgtError

        flag = "--s-encoder" if args.s_encoder is not None else "--v-encoder"
        raise UgtError(f"{flag} goes with --policy student:CKPT (the student that acts); drop it")
    s = rollout_teachers(args.library, args.teachers, args.store, cfg, objects=args.objects, acting=acting)
    full = sum(1 for v in s.values() if v["complete"])
    what = "DAgger episodes" if acting else "trajectories"
    print(f"rollout: {full}/{len(s)} objects have {cfg.trajectories_per_object} {what} in {args.store}")
    print(json.dumps(s, indent=1))
    return 0 if full == len(s) else 1

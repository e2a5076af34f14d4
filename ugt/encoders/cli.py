"""``ugt encoder``: train the S-/V-Encoder, evaluate reconstruction per split, write object features."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("encoder", help="train / evaluate / apply the point-cloud encoders (S- and V-Encoder)")
    a = p.add_subparsers(dest="encoder_command", metavar="ACTION", required=True)

    t = a.add_parser("train", help="train an S-Encoder (library clouds) or a V-Encoder (partial/complete pairs)",
                     description="Train into --out; a re-run with a checkpoint there resumes from it. "
                                 "Pairs for --kind v: a .npz (or a folder of them) with partial [N,P,3], "
                                 "complete [N,C,3], object_id [N] (see ugt.encoders.train).")
    t.add_argument("--kind", choices=["s", "v"], required=True, help="s: S-Encoder; v: V-Encoder")
    t.add_argument("--library", type=Path, default=None, help="object library (--kind s: its train split)")
    t.add_argument("--pairs", type=Path, default=None, help="--kind v: pairs .npz file or folder")
    t.add_argument("--s-checkpoint", type=Path, default=None,
                   help="--kind v: the frozen S-Encoder (checkpoint file or run folder) to distil from")
    t.add_argument("--no-distill", action="store_true", help="--kind v: distill_weight 0 (the ablation)")
    t.add_argument("--out", type=Path, required=True, help="run folder (checkpoint.pt, log.csv, train.json)")
    src = t.add_mutually_exclusive_group()
    src.add_argument("--preset", default=None, help="smoke | demo | paper (default: paper = 800K iterations)")
    src.add_argument("--config", type=Path, default=None, help="a YAML file with an encoder: section")
    t.add_argument("--resume", action="store_true", help="require a checkpoint in --out (resuming is automatic)")
    t.add_argument("--iterations", type=int, default=None, help="override the config's iterations")
    t.add_argument("--device", default=None, help="cpu | cuda[:N] | auto (default: the config's)")
    t.add_argument("--bf16", action="store_true", help="bf16 autocast on CUDA")
    t.set_defaults(func=_train)

    e = a.add_parser("eval", help="reconstruction Chamfer per split (library clouds, random rotations) or on a "
                                  "pairs file (partial + complete, feature distance to the S-Encoder) -> JSON",
                     description="--library: every object's centred canonical cloud under random rotations, "
                                 "Chamfer per split. --pairs: the partial (V-Encoder) or complete (S-Encoder) "
                                 "cloud of each pair is reconstructed; Chamfer against the partial and the "
                                 "complete posed cloud, and with --s-checkpoint the distance ||z - z_S||.")
    e.add_argument("--checkpoint", type=Path, required=True, help="checkpoint file or run folder")
    e.add_argument("--library", type=Path, default=None, help="object library (Chamfer per split)")
    e.add_argument("--pairs", type=Path, default=None, help="a pairs .npz (or folder) from `ugt encoder pairs`")
    e.add_argument("--s-checkpoint", type=Path, default=None, help="--pairs: S-Encoder for the feature distance")
    e.add_argument("--input", choices=["partial", "complete"], default=None,
                   help="--pairs: the cloud fed to the encoder (default: partial for a V-, complete for an S-Encoder)")
    e.add_argument("--out", type=Path, default=None,
                   help="JSON path (default: eval.json / eval_pairs.json beside the checkpoint)")
    e.add_argument("--rotations", type=int, default=None, help="--library: random rotations per object (default: config's)")
    e.add_argument("--seed", type=int, default=0, help="--library: rotation seed (default 0)")
    e.add_argument("--device", default="auto", help="cpu | cuda[:N] | auto")
    e.set_defaults(func=_eval)

    q = a.add_parser("pairs", help="V-Encoder training pairs (partial + posed complete clouds): from a vision store, "
                                   "or rendered from the library's settled poses (no teachers)",
                     description="Exactly one source: --store (steps of a vision rollout store) or --split "
                                 "(reset a grasp env to the split's stored poses, optionally take random-action "
                                 "steps, render the five cameras once per pose). Pose set: train -> rollout "
                                 "poses, held-out splits -> eval poses (--pose-use overrides). Writes a .npz "
                                 "that `ugt encoder train --kind v --pairs` reads.")
    q.add_argument("--library", type=Path, required=True, help="the object library (with settled poses for --split)")
    q.add_argument("--out", type=Path, required=True, help="pairs .npz for `ugt encoder train --kind v --pairs`")
    q.add_argument("--store", type=Path, default=None, help="source 1: a trajectory store written by a vision rollout")
    q.add_argument("--max-pairs", type=int, default=None, help="--store: sampled steps (default 100,000)")
    q.add_argument("--split", default=None, help="source 2: train | test_seen_category | test_unseen_category")
    q.add_argument("--objects", nargs="+", default=None, help="--split: only these objects of the split")
    q.add_argument("--poses-per-object", type=int, default=None, help="--split: the first N stored poses per object")
    q.add_argument("--pose-use", choices=["train", "rollout", "eval"], default=None,
                   help="--split: pose set (default: rollout for train, eval for the held-out splits)")
    q.add_argument("--random-steps", type=int, default=None,
                   help="--split: control steps of uniform random actions after each reset, so the hand moves "
                        "and occludes (default 0: the hand at its start pose above the object)")
    q.add_argument("--action-scale", type=float, default=None, help="--split: random actions in [-s, s] (default 1)")
    q.add_argument("--descend", type=float, default=None,
                   help="--split: add a downward palm-force action drawn per world in [0, d] over the random "
                        "steps, so hands come down over the object (default 0)")
    q.add_argument("--worlds", type=int, default=None, help="--split: worlds per env (default 64)")
    q.add_argument("--resolution", type=int, default=None, help="--split: camera pixels per side (default 256)")
    q.add_argument("--points", type=int, default=None,
                   help="--split: points per partial and per complete cloud (default 1024)")
    q.add_argument("--device", default=None, help="--split: cpu | cuda[:N] | auto (default auto)")
    q.add_argument("--seed", type=int, default=0, help="sampling / random-action seed (default 0)")
    q.set_defaults(func=_pairs)

    f = a.add_parser("features", help="encode every object's centred canonical cloud -> .npz/.npy features")
    f.add_argument("--checkpoint", type=Path, required=True, help="checkpoint file or run folder")
    f.add_argument("--library", type=Path, required=True, help="object library")
    f.add_argument("--out", type=Path, required=True, help="features.npz (features, object_id, split) or .npy")
    f.add_argument("--split", choices=["train", "test_seen_category", "test_unseen_category"], default=None,
                   help="only this split (default: all objects)")
    f.add_argument("--device", default="auto", help="cpu | cuda[:N] | auto")
    f.set_defaults(func=_features)


def _train(args) -> int:
    from ugt.config import load_section
    from ugt.encoders.train import EncoderConfig, train

    overrides = {}
    if args.iterations is not None:
        overrides["iterations"] = args.iterations
    if args.device is not None:
        overrides["device"] = args.device
    if args.bf16:
        overrides["bf16"] = True
    if args.no_distill:
        overrides["distill_weight"] = 0.0
    cfg = load_section(args.config or args.preset or "paper", "encoder", EncoderConfig, overrides)
    s = train(args.kind, args.out, cfg, library=args.library, pairs=args.pairs,
              s_checkpoint=None if args.no_distill and args.s_checkpoint is None else args.s_checkpoint,
              resume=args.resume)
    how = f"resumed at {s['resumed_from']}, " if s["resumed_from"] else ""
    loss = "n/a" if s["final_loss"] is None else f"{s['final_loss']:.4g}"
    print(f"encoder {args.kind}: {s['iterations']} iterations ({how}{s['device']}), final loss {loss}; "
          f"{args.out / 'checkpoint.pt'}, log {args.out / 'log.csv'}")
    return 0


_ENV_ONLY = ("objects", "poses_per_object", "pose_use", "random_steps", "action_scale", "descend", "worlds",
             "resolution", "points", "device")


def _pairs(args) -> int:
    from ugt import UgtError
    from ugt.encoders.pairs import pairs_from_env, pairs_from_store, save_pairs

    if (args.store is None) == (args.split is None):
        raise UgtError("encoder pairs needs exactly one source: --store DIR (a vision rollout store) or --split NAME "
                       "(render the library's settled poses)" + (", not both" if args.store is not None else ""))
    if args.store is not None:
        extra = [k for k in _ENV_ONLY if getattr(args, k) is not None]
        if extra:
            raise UgtError(f"--{extra[0].replace('_', '-')} goes with --split, not --store")
        pairs = pairs_from_store(args.store, args.library, 100_000 if args.max_pairs is None else args.max_pairs,
                                 args.seed)
        save_pairs(pairs, args.out)
        print(f"encoder pairs: {len(pairs['object_id'])} pairs from {args.store} -> {args.out}")
        return 0
    if args.max_pairs is not None:
        raise UgtError("--max-pairs goes with --store; with --split the count is objects x --poses-per-object")
    if args.poses_per_object is None:
        raise UgtError("--split needs --poses-per-object N (the first N stored poses of each object)")
    from ugt.config import validate
    from ugt.devices import resolve_device
    from ugt.sim.cameras import CameraConfig

    given = {k: v for k, v in (("resolution", args.resolution), ("num_points", args.points)) if v is not None}
    for key, flag in (("resolution", "--resolution"), ("num_points", "--points")):
        if key in given:  # one flag at a time, so the message names the flag that is wrong
            validate(CameraConfig, {key: given[key]}, f"encoder pairs {flag} {given[key]}")
    cams = validate(CameraConfig, given, "encoder pairs camera options")
    device = resolve_device(args.device or "auto")
    pairs = pairs_from_env(args.library, args.split, args.poses_per_object, objects=args.objects,
                           pose_use=args.pose_use, random_steps=args.random_steps or 0,
                           action_scale=1.0 if args.action_scale is None else args.action_scale,
                           descend=args.descend or 0.0, complete_points=args.points or 1024,
                           worlds=64 if args.worlds is None else args.worlds, cameras=cams, seed=args.seed,
                           device=device)
    save_pairs(pairs, args.out)
    m = pairs["meta"]
    print(f"encoder pairs: {m['pairs']} pairs of {m['objects']} {args.split} objects ({m['pose_use']} poses, "
          f"{m['random_steps']} random steps; dropped {m['dropped']['empty']} empty views, "
          f"{m['dropped']['guard_reset']} guard resets) in {m['seconds']:.0f} s -> {args.out}")
    return 0


def _eval(args) -> int:
    from ugt import UgtError
    from ugt.encoders.train import evaluate, evaluate_pairs

    if (args.library is None) == (args.pairs is None):
        raise UgtError("encoder eval needs exactly one of --library DIR (Chamfer per split) or --pairs FILE "
                       "(partial/complete pairs)" + (", not both" if args.library is not None else ""))
    if args.pairs is not None:
        if args.rotations is not None:
            raise UgtError("--rotations goes with --library, not --pairs")
        r = evaluate_pairs(args.checkpoint, args.pairs, s_checkpoint=args.s_checkpoint, out=args.out,
                           input=args.input, device=args.device)
        for k, v in r["metrics"].items():
            print(f"  {k}: mean {v['mean']:.3e} over {r['objects']} objects (median {v['median']:.3e})")
        print(f"eval ({r['kind']}-encoder, iteration {r['iteration']}, {r['input']} input, {r['pairs_count']} pairs): "
              f"{r['path']}")
        return 0
    if args.s_checkpoint is not None or args.input is not None:
        raise UgtError("--s-checkpoint and --input go with --pairs, not --library")
    r = evaluate(args.checkpoint, args.library, out=args.out, rotations=args.rotations, seed=args.seed,
                 device=args.device)
    for split, v in r["splits"].items():
        val = "no objects" if v["mean"] is None else f"mean {v['mean']:.3e} m^2, median {v['median']:.3e}"
        print(f"  {split}: {v['objects']} objects, Chamfer {val}")
    print(f"eval ({r['kind']}-encoder, iteration {r['iteration']}, {r['rotations']} rotations/object): {r['path']}")
    return 0


def _features(args) -> int:
    from ugt.encoders.train import encode_library

    r = encode_library(args.checkpoint, args.library, args.out, split=args.split, device=args.device)
    print(f"features: {r['shape'][0]} objects x {r['shape'][1]} ({r['kind']}-encoder, iteration "
          f"{r['iteration']}) -> {r['path']}")
    return 0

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

    e = a.add_parser("eval", help="reconstruction Chamfer per split on centred, randomly rotated clouds -> JSON")
    e.add_argument("--checkpoint", type=Path, required=True, help="checkpoint file or run folder")
    e.add_argument("--library", type=Path, required=True, help="object library")
    e.add_argument("--out", type=Path, default=None, help="JSON path (default: eval.json beside the checkpoint)")
    e.add_argument("--rotations", type=int, default=None, help="random rotations per object (default: config's)")
    e.add_argument("--seed", type=int, default=0, help="rotation seed (default 0)")
    e.add_argument("--device", default="auto", help="cpu | cuda[:N] | auto")
    e.set_defaults(func=_eval)

    q = a.add_parser("pairs", help="V-Encoder training pairs (partial + posed complete clouds) from a vision store")
    q.add_argument("--store", type=Path, required=True, help="trajectory store written by a vision rollout")
    q.add_argument("--library", type=Path, required=True, help="the object library the store came from")
    q.add_argument("--out", type=Path, required=True, help="pairs .npz for `ugt encoder train --kind v --pairs`")
    q.add_argument("--max-pairs", type=int, default=100_000, help="sampled steps (default 100,000)")
    q.add_argument("--seed", type=int, default=0, help="sampling seed (default 0)")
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


def _pairs(args) -> int:
    from ugt.encoders.pairs import pairs_from_store, save_pairs

    pairs = pairs_from_store(args.store, args.library, args.max_pairs, args.seed)
    save_pairs(pairs, args.out)
    print(f"encoder pairs: {len(pairs['object_id'])} pairs from {args.store} -> {args.out}")
    return 0


def _eval(args) -> int:
    from ugt.encoders.train import evaluate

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

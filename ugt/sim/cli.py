"""``ugt poses``: settle tabletop poses for a library's objects (stored with the library, resumable)."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("poses", help="drop each object onto the table with random rotations and store settled poses")
    p.add_argument("--library", type=Path, required=True, help="library folder (holding library.json)")
    p.add_argument("--preset", default="paper", help="smoke | demo | paper, or a YAML file (default: paper = 12,500 poses: 10,000 train, 1,500 rollout, 1,000 eval)")
    p.add_argument("--objects", nargs="+", default=None, help="object ids (default: all)")
    p.add_argument("--device", default=None, help="cpu | cuda[:N] | auto (default: the preset's)")
    p.add_argument("--worlds", type=int, default=None, help="worlds per batch (default: the preset's)")
    p.set_defaults(func=_poses)


def _poses(args) -> int:
    from ugt.config import load_section
    from ugt.sim.poses import PosesConfig, generate_poses

    overrides = {k: v for k, v in (("device", args.device), ("worlds", args.worlds)) if v is not None}
    cfg = load_section(args.preset, "poses", PosesConfig, overrides)
    manifest = generate_poses(args.library, cfg, ids=args.objects)
    done = len(manifest["objects"])
    print(f"poses: {done} objects with {cfg.count} settled poses each "
          f"(train {cfg.train} / rollout {cfg.rollout} / eval {cfg.eval}) in {args.library / 'poses.json'}")
    for oid, why in manifest["failed"].items():
        print(f"  failed {oid}: {why}")
    return 0 if done else 1

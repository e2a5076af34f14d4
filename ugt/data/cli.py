"""``ugt trajectories``: summarise or verify a trajectory store."""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("trajectories", help="summarise or verify a trajectory store (from `ugt rollout`)")
    a = p.add_subparsers(dest="trajectories_command", metavar="ACTION", required=True)
    i = a.add_parser("info", help="objects, trajectories and steps per object, groups, size on disk")
    i.add_argument("store", type=Path, help="store folder (holding manifest.json)")
    i.add_argument("--json", action="store_true", help="print the summary as JSON")
    i.set_defaults(func=_info)
    v = a.add_parser("verify", help="recompute every chunk's checksums against the manifest")
    v.add_argument("store", type=Path, help="store folder (holding manifest.json)")
    v.set_defaults(func=_verify)


def summary(root: Path) -> dict:
    from ugt.data.store import open_store, store_bytes

    s = open_store(root)
    return {"store": str(root), "objects": len(s.objects), "trajectories": s.trajectories, "steps": s.steps,
            "chunks": len(s.chunks), "bytes": store_bytes(root), "per_object": s.counts(),
            "groups": {k: list(v) if isinstance(v, (list, tuple)) else v for k, v in s.groups.items()},
            "orphan_chunks": list(s.orphans)}


def _info(args) -> int:
    info = summary(args.store)
    if args.json:
        print(json.dumps(info, indent=1, default=str))
        return 0
    print(f"store {info['store']}: {info['objects']} objects, {info['trajectories']} trajectories, "
          f"{info['steps']} steps in {info['chunks']} chunks, {info['bytes'] / 2**20:.1f} MiB")
    for oid, c in info["per_object"].items():
        print(f"  {oid}: {c}")
    if info["orphan_chunks"]:
        print(f"  chunks not in the manifest (a writer was killed; the next writer adopts or drops them): "
              f"{', '.join(info['orphan_chunks'])}")
    return 0


def _verify(args) -> int:
    from ugt.data.store import open_store

    n = open_store(args.store).verify()
    print(f"store {args.store}: {n} chunks verified")
    return 0

"""``ugt trajectories``: summarise or verify a trajectory store."""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("trajectories", help="summarise or verify a trajectory store (from `ugt rollout`)")
    a = p.add_subparsers(dest="trajectories_command", metavar="ACTION", required=True)
    i = a.add_parser("info", help="objects, trajectories and steps per object, kept lengths, groups, size on disk")
    i.add_argument("store", type=Path, help="store folder (holding manifest.json)")
    i.add_argument("--json", action="store_true", help="print the summary as JSON")
    i.set_defaults(func=_info)
    v = a.add_parser("verify", help="recompute every chunk's checksums against the manifest")
    v.add_argument("store", type=Path, help="store folder (holding manifest.json)")
    v.set_defaults(func=_verify)


def kept_lengths(store) -> dict[str, dict]:
    """Per object, the kept trajectories' lengths (min, median, max) and ``left_goal_early``: how many are
    shorter than ``trim_after_success + 1`` steps. Rollout keeps steps up to min(last step at the goal, first
    step at the goal + trim), so such a trajectory's object was at the goal at no step from ``trim`` on: it was
    thrown through the goal or dropped, not held (the sticky success flag counts it all the same). None where
    the store's config has no trim (not written by ``ugt rollout``)."""
    import numpy as np

    trim = store.config.get("trim_after_success")
    lengths: dict[str, list[int]] = {}
    for e in store.episodes():
        lengths.setdefault(e.object_id, []).append(e.length)
    out = {}
    for oid, v in lengths.items():
        a = np.asarray(v)
        out[oid] = {"min": int(a.min()), "median": float(np.median(a)), "max": int(a.max()),
                    "left_goal_early": None if trim is None else int((a < int(trim) + 1).sum())}
    return out


def summary(root: Path) -> dict:
    from ugt.data.store import open_store, store_bytes

    s = open_store(root)
    per_object = s.counts()
    for oid, lengths in kept_lengths(s).items():
        per_object[oid]["lengths"] = lengths
    return {"store": str(root), "objects": len(s.objects), "trajectories": s.trajectories, "steps": s.steps,
            "chunks": len(s.chunks), "bytes": store_bytes(root), "per_object": per_object,
            "trim_after_success": s.config.get("trim_after_success"),
            "groups": {k: list(v) if isinstance(v, (list, tuple)) else v for k, v in s.groups.items()},
            "orphan_chunks": list(s.orphans)}


def _info(args) -> int:
    info = summary(args.store)
    if args.json:
        print(json.dumps(info, indent=1, default=str))
        return 0
    print(f"store {info['store']}: {info['objects']} objects, {info['trajectories']} trajectories, "
          f"{info['steps']} steps in {info['chunks']} chunks, {info['bytes'] / 2**20:.1f} MiB")
    trim = info["trim_after_success"]
    if trim is not None:
        print(f"  lengths: min / median / max steps kept; early: trajectories shorter than {trim + 1} steps, whose "
              f"object was at the goal at no step from {trim} on (thrown through the goal or dropped, not held)")
    for oid, c in info["per_object"].items():
        n = c["lengths"]
        early = "" if n["left_goal_early"] is None else f", early {n['left_goal_early']}"
        print(f"  {oid}: {c['trajectories']} trajectories, {c['steps']} steps; lengths {n['min']} / "
              f"{n['median']:g} / {n['max']}{early}")
    if info["orphan_chunks"]:
        print(f"  chunks not in the manifest (a writer was killed; the next writer adopts or drops them): "
              f"{', '.join(info['orphan_chunks'])}")
    return 0


def _verify(args) -> int:
    from ugt.data.store import open_store

    n = open_store(args.store).verify()
    print(f"store {args.store}: {n} chunks verified")
    return 0

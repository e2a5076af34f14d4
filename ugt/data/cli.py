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


def early_length(config: dict) -> int | None:
    """Kept trajectories shorter than this left the goal early: min(trim_after_success + 1, T). Rollout keeps
    steps up to min(last step at the goal, first step at the goal + trim), so a shorter one ended at its last
    step at the goal, before step ``trim`` and before the episode's last step T - 1: its object left the goal
    (dropped, thrown or carried away), not held. None where the store's config has no trim (not ``ugt rollout``'s)."""
    trim = config.get("trim_after_success")
    if trim is None:
        return None
    T = (config.get("env") or {}).get("episode_length")
    return int(trim) + 1 if T is None else min(int(trim) + 1, int(T))


def kept_lengths(store) -> dict[str, dict]:
    """Per object, the kept trajectories' lengths (min, median, max) and ``left_goal_early``: how many are
    shorter than ``early_length`` (the sticky success flag counts those all the same)."""
    import numpy as np

    cut = early_length(store.config)
    lengths: dict[str, list[int]] = {}
    for e in store.episodes():
        lengths.setdefault(e.object_id, []).append(e.length)
    out = {}
    for oid, v in lengths.items():
        a = np.asarray(v)
        out[oid] = {"min": int(a.min()), "median": float(np.median(a)), "max": int(a.max()),
                    "left_goal_early": None if cut is None else int((a < cut).sum())}
    return out


def summary(root: Path) -> dict:
    from ugt.data.store import open_store, store_bytes

    s = open_store(root)
    per_object = s.counts()
    for oid, lengths in kept_lengths(s).items():
        per_object[oid]["lengths"] = lengths
    return {"store": str(root), "objects": len(s.objects), "trajectories": s.trajectories, "steps": s.steps,
            "chunks": len(s.chunks), "bytes": store_bytes(root), "per_object": per_object,
            "trim_after_success": s.config.get("trim_after_success"), "early_below": early_length(s.config),
            "groups": {k: list(v) if isinstance(v, (list, tuple)) else v for k, v in s.groups.items()},
            "orphan_chunks": list(s.orphans)}


def _info(args) -> int:
    info = summary(args.store)
    if args.json:
        print(json.dumps(info, indent=1, default=str))
        return 0
    print(f"store {info['store']}: {info['objects']} objects, {info['trajectories']} trajectories, "
          f"{info['steps']} steps in {info['chunks']} chunks, {info['bytes'] / 2**20:.1f} MiB")
    cut = info["early_below"]
    if cut is not None:
        print(f"  lengths: min / median / max steps kept; early: trajectories shorter than {cut} steps, whose "
              f"object was at the goal at no step from {cut - 1} on (it left the goal: dropped, thrown or carried away)")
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

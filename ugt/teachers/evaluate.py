"""``ugt teach eval``: each teacher's success rate (deterministic mean action) on its evaluation poses.

E episodes per object (``teach.eval_episodes``, paper 1,000) in batches of worlds; episode i starts
from evaluation pose i mod (number of poses), so every pose is used equally and a re-run gives the
same episodes. Success = the env's sticky success flag after T steps; a world the env's guard reset
mid-episode counts as a failure. Results are merged into the JSON file after every object, and an
object whose entry names the same checkpoint hash is not evaluated again.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Sequence

from ugt import UgtError
from ugt.sim.env import pose_env
from ugt.teachers.rollout import run_batch
from ugt.teachers.train import file_sha256, load_policy, teacher_device, write_json


def evaluate_teachers(library: Path | None, teachers_dir: Path, out: Path, *, objects: Sequence[str] | None = None,
                      episodes: int | None = None, worlds: int | None = None, device: str | None = None,
                      env_objects: dict | None = None, env=None, log=print) -> dict:
    """Evaluate teachers; write ``{"objects": {id: {"success_rate", "episodes", ...}}, "mean_success_rate"}``.

    ``env_objects``: {id: EnvObject} whose ``poses`` are the evaluation poses (tests); ``env``: an
    EnvConfig to use instead of each teacher's own.
    """
    from ugt.sim.env import objects_from_library

    teachers_dir, out = Path(teachers_dir), Path(out)
    if objects is None:
        objects = sorted(p.name for p in teachers_dir.iterdir() if (p / "config.json").is_file()) \
            if teachers_dir.is_dir() else []
    if not objects:
        raise UgtError(f"no teachers under {teachers_dir}; pass the --out folder of `ugt teach`")
    results: dict = {"objects": {}}
    if out.is_file():
        try:
            results = json.loads(out.read_text())
        except ValueError:
            raise UgtError(f"{out} is not a results JSON file; pass another --out or delete it") from None
    out.parent.mkdir(parents=True, exist_ok=True)
    for i, oid in enumerate(objects):
        dev = teacher_device(device or "auto")
        actor, tcfg, ck = load_policy(teachers_dir / oid, dev)
        h = file_sha256(ck)
        E = int(episodes or tcfg.eval_episodes)
        prev = results["objects"].get(oid)
        if prev and prev.get("teacher_hash") == h and prev.get("episodes") == E:
            continue
        env_cfg = (env or tcfg.env).model_copy(update={"device": dev, "seed": tcfg.seed})
        obj = env_objects[oid] if env_objects else objects_from_library(Path(library), [oid], "eval")[0]
        P = len(obj.poses)
        W = min(int(worlds or tcfg.eval_worlds), E)
        e = pose_env([obj], [0] * W, env_cfg)
        successes = broken = done = 0
        while done < E:
            n = min(W, E - done)
            idx = [(done + w) % P for w in range(W)]
            e.reset_to(idx)
            r = run_batch(e, [(slice(0, W), actor)], env_cfg.episode_length)
            successes += int(r["success"][:n].sum())
            broken += int(r["broken"][:n].sum())
            done += n
        del e
        results["objects"][oid] = {"success_rate": successes / E, "episodes": E, "successes": successes,
                                   "guard_resets": broken, "poses": P, "checkpoint": ck.name, "teacher_hash": h,
                                   "iterations": int(ck.stem.split("_")[1]) + 1}
        rates = [v["success_rate"] for v in results["objects"].values()]
        results["mean_success_rate"] = sum(rates) / len(rates)
        write_json(out, results)
        log(f"teach eval: {oid} {successes}/{E} = {successes / E:.3f} ({i + 1}/{len(objects)})")
    return results

"""``ugt teach eval``: each teacher's success rate (deterministic mean action) on its evaluation poses.

E episodes per object (``teach.eval_episodes``, paper 1,000) in batches of worlds; episode i starts
from evaluation pose i mod (number of poses), so every pose is used equally and a re-run gives the
same episodes. Success = the env's sticky success flag after T steps; a world the env's guard reset
mid-episode counts as a failure (``success_rate_before_guard`` also counts those that had succeeded before
the reset, as the paper's sticky flag would; ``held_rate`` counts only those whose object is still at the goal
after the last step, not one that reached the goal and left it). All teachers that share an env config run in
one env, a block of worlds each, every block driven by its own teacher. Results are merged into the JSON file after every
env, and an object whose entry names the same checkpoint hash is not evaluated again.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from ugt import UgtError, stack_versions
from ugt.io import read_json
from ugt.sim.env import pose_env
from ugt.sim.episodes import GUARD_REASONS, add_tallies, guard_reason_counts, hold_fields, hold_summary
from ugt.teachers.rollout import run_batch
from ugt.teachers.train import file_sha256, load_policy, teacher_device, write_json


GUARD_EXITS = ("sideways", "below", "above", "inside")
LIFTED_M = 0.02  # an episode "lifted" its object when it rose this far above its start at some step


def object_exit(pos, max_dist: float, top: float) -> list[str]:
    """Which workspace bound each guard-reset world's object was nearest to crossing on its last step, from its
    position then ([N, 3]; the guard's box: |x|, |y| < max_dist, 0 < z < top + 2 max_dist): "sideways",
    "below", "above", or "inside" where the object stayed more than 0.35 m (20 m/s for one step) from every
    bound, i.e. the palm or a speed or NaN tripped the guard."""
    import numpy as np

    p = np.asarray(pos, np.float64).reshape(-1, 3)
    margin = np.stack([np.abs(p[:, :2]).max(axis=1) - max_dist, -p[:, 2], p[:, 2] - (top + 2 * max_dist)], axis=1)
    names = np.array(GUARD_EXITS[:3])[margin.argmax(axis=1)]
    return [str(n) if m > -0.35 else "inside" for n, m in zip(names, margin.max(axis=1))]


def evaluate_teachers(library: Path | None, teachers_dir: Path, out: Path, *, objects: Sequence[str] | None = None,
                      episodes: int | None = None, worlds: int | None = None, device: str | None = None,
                      env_objects: dict | None = None, env=None, log=print) -> dict:
    """Evaluate teachers; write ``{"objects": {id: {"success_rate", "episodes", ...}}, "mean_success_rate"}``.

    ``env_objects``: {id: EnvObject} whose ``poses`` are the evaluation poses (tests); ``env``: an
    EnvConfig to use instead of each teacher's own.
    """
    from ugt.sim.env import stage_objects

    teachers_dir, out = Path(teachers_dir), Path(out)
    for flag, v in (("--episodes", episodes), ("--worlds", worlds)):
        if v is not None and int(v) < 1:
            raise UgtError(f"{flag} {v}: give at least 1 (or leave it out for the teacher's config)")
    if objects is None:
        objects = sorted(p.name for p in teachers_dir.iterdir() if (p / "config.json").is_file()) \
            if teachers_dir.is_dir() else []
    if not objects:
        raise UgtError(f"no teachers under {teachers_dir}; pass the --out folder of `ugt teach`")
    results: dict = {"objects": {}}
    if out.is_file():
        results = read_json(out, "teach eval results file", "pass another --out or delete it")
        if not isinstance(results.get("objects"), dict):
            raise UgtError(f"{out} is not a results file of `ugt teach eval` (no 'objects' mapping); "
                           "pass another --out or delete it")
    dev = teacher_device(device or "auto")
    todo: dict[str, list] = {}  # env config (JSON) -> [(oid, actor, ckpt, hash, E, worlds)]
    cfgs: dict[str, object] = {}
    for oid in objects:
        actor, tcfg, ck = load_policy(teachers_dir / oid, dev)
        h = file_sha256(ck)
        E = int(episodes if episodes is not None else tcfg.eval_episodes)
        prev = results["objects"].get(oid)
        if isinstance(prev, dict) and prev.get("teacher_hash") == h and prev.get("episodes") == E:
            continue
        env_cfg = (env or tcfg.env).model_copy(update={"device": dev, "seed": tcfg.seed})
        key = env_cfg.model_dump_json()
        cfgs[key] = env_cfg
        W = int(worlds if worlds is not None else tcfg.eval_worlds)
        todo.setdefault(key, []).append((oid, actor, ck, h, E, min(W, E)))
    # every object and its evaluation poses, loaded before the results file is written
    group_objs = {key: stage_objects(library, [g[0] for g in group], "eval",
                                     [env_objects[g[0]] for g in group] if env_objects else None)
                  for key, group in todo.items()}
    if todo:
        out.parent.mkdir(parents=True, exist_ok=True)
    done_n = 0
    for key, group in todo.items():
        # One env for every teacher that shares this env config: world block k holds object k and is
        # driven by teacher k (heterogeneous worlds keep the GPU busy where one teacher's 100 would not).
        env_cfg = cfgs[key]
        objs = group_objs.pop(key)
        sizes = [g[5] for g in group]
        starts = [sum(sizes[:k]) for k in range(len(group))]
        e = pose_env(objs, [k for k, n in enumerate(sizes) for _ in range(n)], env_cfg)
        policies = [(slice(a, a + n), g[1]) for a, n, g in zip(starts, sizes, group)]
        successes, broken, done = [0] * len(group), [0] * len(group), [0] * len(group)
        early, held = [0] * len(group), [0] * len(group)
        reasons = [dict.fromkeys(GUARD_REASONS.values(), 0) for _ in group]
        exits = [dict.fromkeys(GUARD_EXITS, 0) for _ in group]
        touch, lifted, lift_sum = [0.0] * len(group), [0] * len(group), [0.0] * len(group)
        holds = [None] * len(group)  # how long at the goal (hold_summary)
        while any(d < g[4] for d, g in zip(done, group)):
            idx = []
            for k, (o, n) in enumerate(zip(objs, sizes)):  # episode i starts from pose i mod P
                idx += [(done[k] + w) % len(o.poses) for w in range(n)]
            e.reset_to(idx)
            r = run_batch(e, policies, env_cfg.episode_length)
            ok, ok_early, ok_held, bad, why, steps_touched, lift, exit_pos, at, last = (r[k].cpu().numpy() for k in (
                "success", "success_before_guard", "held", "broken", "guard_flags", "contact_steps", "max_lift",
                "guard_object_pos", "steps_at_goal", "last_at_goal"))
            for k, (a, n, g) in enumerate(zip(starts, sizes, group)):
                m = max(0, min(n, g[4] - done[k]))  # a block that has its E episodes runs on, unused
                successes[k] += int(ok[a:a + m].sum())
                early[k] += int(ok_early[a:a + m].sum())
                held[k] += int(ok_held[a:a + m].sum())
                broken[k] += int(bad[a:a + m].sum())
                touch[k] += float(steps_touched[a:a + m].sum()) / env_cfg.episode_length
                lifted[k] += int((lift[a:a + m] > LIFTED_M).sum())
                lift_sum[k] += float(lift[a:a + m].sum())
                block = np.zeros(m, np.int64)  # one group: this teacher's worlds
                for name, (c,) in guard_reason_counts(why[a:a + m], block, 1).items():
                    reasons[k][name] += c
                holds[k] = add_tallies(holds[k], hold_summary(at[a:a + m], last[a:a + m], ok[a:a + m],
                                                              ok_held[a:a + m], block, 1)[0])
                hit = why[a:a + m] != 0
                for name in object_exit(exit_pos[a:a + m][hit], env_cfg.scene.max_dist, env_cfg.scene.table_top):
                    exits[k][name] += 1
                done[k] += m
        del e
        for k, (oid, _, ck, h, E, _) in enumerate(group):
            results["objects"][oid] = {"success_rate": successes[k] / E, "episodes": E, "successes": successes[k],
                                       "success_rate_before_guard": early[k] / E,
                                       # still at the goal on the last step: a hold, not a pass through it
                                       "held_rate": held[k] / E,
                                       # how long at the goal, when those that left it were last there
                                       **hold_fields(holds[k]),
                                       "guard_resets": broken[k], "guard_reasons": reasons[k],
                                       "guard_object_exits": exits[k],  # which way the object left (object_exit)
                                       # how far a failing teacher got: in contact, lifting at all
                                       "contact_fraction": round(touch[k] / E, 4),
                                       "lifted_fraction": lifted[k] / E, "mean_max_lift_m": round(lift_sum[k] / E, 4),
                                       "poses": len(objs[k].poses), "checkpoint": ck.name,
                                       "teacher_hash": h, "iterations": int(ck.stem.split("_")[1]) + 1}
            done_n += 1
            log(f"teach eval: {oid} {successes[k]}/{E} = {successes[k] / E:.3f}, held at the end {held[k]}/{E} "
                f"({done_n}/{len(objects)})")
        rates = [v["success_rate"] for v in results["objects"].values()]
        results["mean_success_rate"] = sum(rates) / len(rates)
        results["versions"] = stack_versions()  # of the call that evaluated last
        write_json(out, results)
    return results

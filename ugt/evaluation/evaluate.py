"""Evaluate a policy on many objects at once (``ugt eval``): per-object success rates, per-split scores.

Heterogeneous worlds: the objects are dealt into batches; one GraspEnv holds a batch, each object repeated
``worlds_per_object`` times (default min(episodes_per_object, worlds)), at most ``worlds`` worlds. The
worlds run synchronous rounds of T steps; in round r, world j of an object runs that object's episode
i = r * worlds_per_object + j from its stored *evaluation* pose i mod (number of eval poses), so E episodes
on E poses use each pose once, and a re-run gives the same episodes. Surplus episodes of the last round are
not counted. The policy's deterministic action is applied every step.

Success of an episode = the env's sticky success flag (object centre within success_threshold of the goal
at any step) read after T steps, T from the env config (the paper's, T = 200). An episode the env's guard
cut short (non-finite or exploding world, reset at once) counts as a failure, reported under ``broken``;
``success_before_guard`` also counts those that had succeeded before the reset (the paper's sticky flag, which
no guard clears); ``held`` counts only the episodes whose object is still at the goal after the last step (the
sticky flag also counts one that reached the goal and left it: dropped, thrown or carried away), and per object
``mean_steps_at_goal``, ``left_goal`` (reached it, not held) and ``left_goal_last_step_median`` say how long a
hold lasted and when it gave way (``ugt.sim.episodes.hold_summary``). A split's
score is the mean over its objects of the per-object success rates (the paper's). A split without objects is reported with ``success: null`` and a note.

Also recorded per world, at each step before acting: the mean over the 22 finger joints of the joint angle
normalised to [0, 1] by its limits; the first ``diversity_trajectories`` successful episodes per object keep
that [T] curve for ``ugt.evaluation.diversity``.
"""

from __future__ import annotations

import math
import os
import platform
import sys
import time
from pathlib import Path
from typing import Sequence

import numpy as np
import torch
from pydantic import Field

from ugt import UgtError, stack_versions
from ugt.io import atomic_save_npz, atomic_write_json, make_out_folder, out_folder
from ugt.config import StrictModel

SPLIT_NAMES = ("train", "test_seen_category", "test_unseen_category")
EVAL_JSON = "eval.json"
CURVES = "curves.npz"


class EvalConfig(StrictModel):
    """The ``eval`` section."""

    episodes_per_object: int = Field(1000, ge=1)  # the paper: 1K evaluation poses per object
    worlds: int = Field(16384, ge=1)  # most worlds in one env (one batch of objects)
    worlds_per_object: int | None = Field(None, ge=1)  # None: min(episodes_per_object, worlds)
    objects_per_split: int | None = Field(None, ge=1)  # None: every object of each split (first N by id)
    episode_length: int | None = Field(None, ge=1)  # None: the env config's (T = 200)
    diversity_trajectories: int = Field(10, ge=1)  # successful trajectories per object for the diversity curve
    device: str = "auto"  # auto = cuda if available, else cpu
    seed: int = 0  # the env's seed (poses are assigned, not drawn)


def env_config(source, cfg: EvalConfig):
    """EnvConfig from the config's ``env`` section (when that section exists), with eval's overrides."""
    from ugt.config import SECTIONS, load_section
    from ugt.sim.env import EnvConfig

    env = load_section(source, "env", EnvConfig) if (source is not None and "env" in SECTIONS) else EnvConfig()
    upd = {"device": cfg.device, "seed": cfg.seed}
    if cfg.episode_length is not None:
        upd["episode_length"] = cfg.episode_length
    return env.model_copy(update=upd)


def device_info(torch_device: torch.device) -> dict:
    if torch_device.type == "cuda":
        return {"type": "cuda", "name": torch.cuda.get_device_name(torch_device), "count": 1}
    return {"type": "cpu", "name": platform.processor() or platform.machine(), "threads": torch.get_num_threads()}


def plan_batches(n_objects: int, episodes: int, worlds: int, worlds_per_object: int | None) -> tuple[int, list[range]]:
    """(worlds per object, object index ranges per env)."""
    wpo = min(worlds_per_object or episodes, episodes, worlds)
    per_env = max(1, worlds // wpo)
    return wpo, [range(a, min(a + per_env, n_objects)) for a in range(0, n_objects, per_env)]


def run_batch(policy, objects: Sequence, cfg: EvalConfig, env_cfg, progress=None) -> dict:
    """Evaluate ``policy`` on ``objects`` (EnvObjects) in one env: synchronous rounds of T steps, each world
    one episode per round. Returns per-object tallies and the kept success curves."""
    import warp as wp

    E, K, T = cfg.episodes_per_object, cfg.diversity_trajectories, env_cfg.episode_length
    wpo, _ = plan_batches(len(objects), E, cfg.worlds, cfg.worlds_per_object)
    world_objects = np.repeat(np.arange(len(objects)), wpo)
    slot = np.tile(np.arange(wpo), len(objects))
    n_poses = np.array([len(o.poses) for o in objects])[world_objects]
    t0 = time.perf_counter()
    from ugt.sim.env import pose_env
    from ugt.sim.episodes import GUARD_REASONS, GuardedEpisodes, add_tallies, guard_reason_counts, hold_summary

    env = pose_env(objects, world_objects, env_cfg)
    policy.bind(env)
    build_s = time.perf_counter() - t0
    W, dev, sc = env.num_envs, env.torch_device, env.scene
    coord = torch.as_tensor(sc.finger_coord, dtype=torch.long, device=dev)
    lo = torch.as_tensor(sc.finger_lo, device=dev)
    span = (torch.as_tensor(sc.finger_hi, device=dev) - lo).clamp_min(1e-6)
    curves = torch.zeros(W, T, device=dev)
    n = len(objects)
    episodes, successes, broken = np.zeros(n, np.int64), np.zeros(n, np.int64), np.zeros(n, np.int64)
    successes_early, held = np.zeros(n, np.int64), np.zeros(n, np.int64)
    reasons = {name: np.zeros(n, np.int64) for name in GUARD_REASONS.values()}  # why the guard cut episodes
    holds: list[dict | None] = [None] * n  # how long each object stayed at the goal (hold_summary)
    poses: list[set] = [set() for _ in range(n)]
    kept: list[list[np.ndarray]] = [[] for _ in range(n)]
    # where a step's time goes (the vision eval ran 13x slower than the state one in session 16): env.step
    # (physics, our kernels, the cameras where the env renders) apart from the policy's forward
    from ugt.gpu_timer import StepTimer

    env_timer, policy_timer = StepTimer(dev), StepTimer(dev)
    t1 = time.perf_counter()
    steps = 0
    for r in range(math.ceil(E / wpo)):
        episode = r * wpo + slot  # per world: which of its object's episodes this round runs
        pose = episode % n_poses
        env.reset_to(pose)
        batch = GuardedEpisodes(env)  # only the guard ends an episode here: restarted mid-round = failure
        for t in range(T):
            q = wp.to_torch(sc.state_0.joint_q)[coord]  # [W, 22]; state_0 re-read, the scene may swap it
            curves[:, t] = ((q - lo) / span).clamp_(0, 1).mean(1)
            t_act = policy_timer.start()
            actions = policy.act(env)
            policy_timer.stop(t_act)
            t_env = env_timer.start()
            batch.step(actions)
            env_timer.stop(t_env)
            steps += 1
            if progress is not None:
                progress.update(1)
        ok, ok_early = batch.success().cpu().numpy(), batch.success_before_guard().cpu().numpy()
        ok_held = batch.held().cpu().numpy()
        bad = batch.broken.cpu().numpy()
        valid = episode < E  # the last round's surplus worlds are not counted
        wo = world_objects[valid]
        episodes += np.bincount(wo, minlength=n)
        successes += np.bincount(wo, weights=ok[valid], minlength=n).astype(np.int64)
        successes_early += np.bincount(wo, weights=ok_early[valid], minlength=n).astype(np.int64)
        held += np.bincount(wo, weights=ok_held[valid], minlength=n).astype(np.int64)
        broken += np.bincount(wo, weights=bad[valid], minlength=n).astype(np.int64)
        for name, c in guard_reason_counts(batch.guard_flags.cpu().numpy()[valid], wo, n).items():
            reasons[name] += c
        at, last = batch.steps_at_goal.cpu().numpy()[valid], batch.last_at_goal.cpu().numpy()[valid]
        for o, h in enumerate(hold_summary(at, last, ok[valid], ok_held[valid], wo, n)):
            holds[o] = add_tallies(holds[o], h)
        for o, p in zip(wo, pose[valid]):
            poses[o].add(int(p))
        take = []
        for w in np.flatnonzero(valid & ok):
            o = world_objects[w]
            if len(kept[o]) + sum(1 for x in take if world_objects[x] == o) < K:
                take.append(w)
        if take:
            for w, c in zip(take, curves[torch.as_tensor(take, device=dev)].cpu().numpy()):
                kept[world_objects[w]].append(c)
    rollout_s = time.perf_counter() - t1
    return {"episodes": episodes, "successes": successes, "successes_before_guard": successes_early, "held": held,
            "broken": broken, "guard_reasons": reasons, "holds": holds, "poses": poses, "curves": kept,
            "build_s": build_s, "rollout_s": rollout_s, "env_step_s": env_timer.read(), "policy_s": policy_timer.read(),
            "steps": steps, "worlds": W, "worlds_per_object": wpo,
            "env_steps": steps * W, "episode_length": T, "device": dev}


def mean_present(values, digits: int | None = None) -> float | None:
    """The mean of the values that are not None (rounded to ``digits`` where given); None where none are."""
    v = [x for x in values if x is not None]
    if not v:
        return None
    m = float(np.mean(v))
    return m if digits is None else round(m, digits)


def evaluate(policy, objects: Sequence, splits: dict[str, list[str]], cfg: EvalConfig, env_cfg,
             progress: bool = True) -> dict:
    """Evaluate ``policy`` on EnvObjects ``objects`` (ids = ``o.asset.id``); ``splits`` maps each split name
    to its object ids. Returns the eval.json dict plus ``curves`` (object id -> list of [T] arrays)."""
    from tqdm import tqdm

    from ugt.sim.episodes import GUARD_REASONS, hold_fields

    by_id = {o.asset.id: o for o in objects}
    for s, ids in splits.items():
        bad = [i for i in ids if i not in by_id]
        if bad:
            raise UgtError(f"split {s!r} names objects {bad[:3]} that were not loaded; pass their EnvObjects")
    order = list(dict.fromkeys(i for ids in splits.values() for i in ids))
    split_of = {i: s for s, ids in splits.items() for i in ids}
    objs = [by_id[i] for i in order]
    t0 = time.perf_counter()
    per_object: dict[str, dict] = {}
    curves: dict[str, list] = {}
    totals = {"build_s": 0.0, "rollout_s": 0.0, "env_step_s": 0.0, "policy_s": 0.0, "env_steps": 0, "batches": 0}
    wpo, groups = plan_batches(len(objs), cfg.episodes_per_object, cfg.worlds, cfg.worlds_per_object) if objs else (0, [])
    T = env_cfg.episode_length
    rounds = math.ceil(cfg.episodes_per_object / wpo) if objs else 0
    bar = tqdm(total=len(groups) * rounds * T, desc="eval", unit="step", disable=not progress, dynamic_ncols=True)
    dev = None
    worlds_max = 0
    try:
        for g in groups:
            batch = [objs[i] for i in g]
            r = run_batch(policy, batch, cfg, env_cfg, bar)
            dev = r["device"]
            worlds_max = max(worlds_max, r["worlds"])
            for k in ("build_s", "rollout_s", "env_step_s", "policy_s", "env_steps"):
                totals[k] += r[k]
            totals["batches"] += 1
            for j, o in enumerate(batch):
                oid = o.asset.id
                e = int(r["episodes"][j])
                per_object[oid] = {
                    "split": split_of[oid], "category": o.category, "success": r["successes"][j] / e if e else None,
                    "success_before_guard": r["successes_before_guard"][j] / e if e else None,
                    "held": r["held"][j] / e if e else None,  # at the goal after the last step
                    # how long at the goal, and when those that reached it and let go were last there
                    **hold_fields(r["holds"][j]),
                    "episodes": e, "successes": int(r["successes"][j]), "broken": int(r["broken"][j]),
                    # of the broken episodes, how many showed each guard reason (one may show several)
                    "guard_reasons": {k: int(v[j]) for k, v in r["guard_reasons"].items()},
                    "eval_poses": int(len(o.poses)), "distinct_poses": len(r["poses"][j]),
                    "diversity_trajectories": len(r["curves"][j]),
                }
                curves[oid] = r["curves"][j]
    finally:
        bar.close()
    wall = time.perf_counter() - t0
    out_splits = {}
    for s in splits:
        rates = [per_object[i]["success"] for i in splits[s] if per_object[i]["success"] is not None]
        eps = sum(per_object[i]["episodes"] for i in splits[s])
        early = [per_object[i]["success_before_guard"] for i in splits[s] if per_object[i]["success"] is not None]
        held = [per_object[i]["held"] for i in splits[s] if per_object[i]["success"] is not None]
        entry = {"success": float(np.mean(rates)) if rates else None,
                 "success_before_guard": float(np.mean(early)) if early else None,  # the paper's sticky flag
                 "held": float(np.mean(held)) if held else None,  # still at the goal after the last step
                 "objects": len(splits[s]), "episodes": eps,
                 "successes": sum(per_object[i]["successes"] for i in splits[s]),
                 "broken": sum(per_object[i]["broken"] for i in splits[s]),
                 "left_goal": sum(per_object[i]["left_goal"] for i in splits[s]),
                 "mean_steps_at_goal": mean_present((per_object[i]["mean_steps_at_goal"] for i in splits[s]), 2),
                 "guard_reasons": {k: sum(per_object[i]["guard_reasons"][k] for i in splits[s])
                                   for k in GUARD_REASONS.values()}}
        if not splits[s]:
            entry["note"] = "no objects in this split"
        out_splits[s] = entry
    dev = dev or torch.device("cpu")
    env_steps = totals["env_steps"]
    return {
        "splits": out_splits,
        "objects": per_object,
        "sizes": {"objects": len(objs), "episodes": int(sum(p["episodes"] for p in per_object.values())),
                  "episodes_per_object": cfg.episodes_per_object, "episode_length": T,
                  "eval_poses": int(sum(p["eval_poses"] for p in per_object.values())),
                  "distinct_poses": int(sum(p["distinct_poses"] for p in per_object.values())),
                  "worlds_per_object": wpo, "worlds_max": worlds_max, "envs": totals["batches"]},
        "device": device_info(dev), "versions": stack_versions(),
        "timing": {"wall_s": round(wall, 3), "build_s": round(totals["build_s"], 3),
                   "rollout_s": round(totals["rollout_s"], 3), "env_steps": env_steps,
                   "env_steps_per_s": round(env_steps / totals["rollout_s"], 1) if totals["rollout_s"] else None,
                   # of rollout_s: env.step (physics, our kernels, cameras) and the policy's forward (encoder
                   # included), each its GPU time on CUDA; the rest is resets, curves and bookkeeping
                   "env_step_s": round(totals["env_step_s"], 3), "policy_s": round(totals["policy_s"], 3)},
        "policy": policy.describe(),
        "config": {"eval": cfg.model_dump(mode="json"), "env": env_cfg.model_dump(mode="json")},
        "curves": curves,
    }


def select_splits(library, names: Sequence[str], limit: int | None, only: Sequence[str] | None = None
                  ) -> dict[str, list[str]]:
    """Object ids per requested split (sorted, first ``limit``; only those in ``only`` when given)."""
    bad = [s for s in names if s not in SPLIT_NAMES]
    if bad:
        raise UgtError(f"--splits: unknown split {bad[0]!r}; choose from {', '.join(SPLIT_NAMES)}")
    out = {}
    if only is not None:
        missing = [i for i in only if i not in library]
        if missing:
            raise UgtError(f"--objects: no object '{missing[0]}' in the library; see `ugt assets info`")
    for s in names:
        ids = sorted(o.id for o in library.split(s) if only is None or o.id in only)
        out[s] = ids[:limit] if limit else ids
    return out


def write_json(path: Path, data: dict) -> None:
    atomic_write_json(path, data, default=_json_default)


def _json_default(x):
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.floating,)):
        return float(x)
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"not JSON-serialisable: {type(x).__name__}")


def save_curves(path: Path, curves: dict[str, list]) -> None:
    """curves.npz (object id -> [n, T] successful curves), compressed in memory and written atomically: a full
    disk fails naming the file and leaves no torn or empty npz."""
    atomic_save_npz(path, {k: np.stack(v) for k, v in curves.items() if len(v)}, compressed=True)


def check_out_dir(out: Path) -> None:
    """``--out`` can be made (or is a folder) and written into, checked without creating it: the folder is made
    only when there are results to write, so a run that fails on its inputs leaves nothing behind."""
    out_folder(out)
    parent = out if out.exists() else next((a for a in out.absolute().parents if a.exists()), None)
    if parent is None or not parent.is_dir():
        raise UgtError(f"cannot create {out} ({parent} is not a folder); pass a writable --out")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise UgtError(f"cannot write into {parent} (permission denied); pass a writable --out")


def run_eval(library, policy_spec: str, out, preset="smoke", splits: Sequence[str] = SPLIT_NAMES,
             s_encoder=None, cfg: EvalConfig | None = None, progress: bool = True,
             objects: Sequence[str] | None = None, v_encoder=None, teachers=None) -> dict:
    """``ugt eval``: load the library's objects with their eval poses, evaluate, write eval.json, the
    diversity curves/plot and the report into ``out``. Returns the eval.json dict.

    The env is the config's ``env`` section with eval's overrides, then adapted by the policy's
    ``adapt_env_config`` when it has one (a vision-setting student turns the cameras on, rendered as its
    stores were: see StudentPolicy). ``teachers``: a folder ``ugt teach eval`` wrote into; its per-object
    results go beside the student's on the train objects (``against_teachers``, ugt.evaluation.teachers)."""
    from ugt.assets.library import load_library
    from ugt.config import load_section, read_yaml
    from ugt.evaluation.diversity import diversity, plot_diversity
    from ugt.evaluation.policies import make_policy
    from ugt.evaluation.report import write_report
    from ugt.sim.env import env_differences, objects_from_library

    cfg = cfg or load_section(preset, "eval", EvalConfig)
    env_cfg = env_config(preset, cfg)
    preset_path, _ = read_yaml(preset)
    out = Path(out)
    check_out_dir(out)
    lib = load_library(library)
    chosen = select_splits(lib, list(splits), cfg.objects_per_split, objects)
    ids = list(dict.fromkeys(i for v in chosen.values() for i in v))
    if not ids:
        raise UgtError(f"the library {library} has no objects in the splits {', '.join(splits)}; pass other --splits")
    from ugt.devices import resolve_device

    device = torch.device(resolve_device(env_cfg.device))  # "cpu" or "cuda:N", as the env will use
    teacher_eval = None
    if teachers is not None:  # read before any work: a missing or broken file fails here, not after the rollouts
        from ugt.evaluation.teachers import load_teacher_eval

        teacher_eval = load_teacher_eval(teachers)
    policy = make_policy(policy_spec, s_encoder, device, v_encoder)
    adapt = getattr(policy, "adapt_env_config", None)
    if adapt is not None:
        env_cfg = adapt(env_cfg)
    objects = objects_from_library(Path(library), ids, "eval")  # their poses: checked before any output
    # A student evaluated in another scene than its teachers acted in (session 23: teachers trained and rolled
    # out with multiccd off, the students evaluated with it on) is told so, and eval.json keeps the list.
    recorded = getattr(policy, "store_env", None)
    differs = env_differences(recorded, env_cfg.model_dump(mode="json")) if recorded else None
    if differs:
        print(f"eval: note: this env differs from the one the student's trajectories were recorded in "
              f"({'; '.join(differs)}); give the preset an env section that matches if that was not meant",
              file=sys.stderr)
    result = evaluate(policy, objects, chosen, cfg, env_cfg, progress)
    result["env_vs_trajectories"] = differs  # None: the policy records no trajectory env
    if teacher_eval is not None:
        from ugt.evaluation.teachers import compare_with_teachers, store_teachers, teacher_eval_file

        result["against_teachers"] = compare_with_teachers(result["objects"], teacher_eval,
                                                           store_teachers(getattr(policy, "stores", None)))
        result["against_teachers"]["teacher_eval"] = str(teacher_eval_file(teachers).resolve())
    make_out_folder(out)  # only now, with results to write: a run that failed on its inputs leaves no empty --out
    curves = result.pop("curves")
    result["config"]["preset"] = str(preset)
    result["config"]["preset_file"] = str(preset_path)
    result["library"] = str(Path(library).resolve())
    div = diversity(curves, {i: p["split"] for i, p in result["objects"].items()}, cfg.diversity_trajectories)
    save_curves(out / CURVES, curves)
    result["diversity"] = {k: v for k, v in div.items() if k not in ("curves", "range")}
    write_json(out / "diversity.json", div)
    plot = plot_diversity(div, out / "diversity.png")
    result["diversity"]["plot"] = str(plot) if plot else None
    write_json(out / EVAL_JSON, result)
    write_report(result, out, setting=result["policy"].get("setting", "state"))
    return result


__all__ = ["EvalConfig", "SPLIT_NAMES", "evaluate", "run_batch", "run_eval", "plan_batches", "select_splits",
           "env_config", "save_curves", "check_out_dir"]

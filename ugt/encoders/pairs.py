"""V-Encoder training pairs: (partial cloud the cameras saw, complete cloud in the same pose).

Two sources, one format:

* ``pairs_from_store`` - a vision rollout store (``rollout.vision: true``; needs trained teachers): a pair
  is one stored step, drawn uniformly from the steps with ``partial_count > 0``.
* ``pairs_from_env`` - teacher-free: a grasp env of the library's objects is reset to stored settled poses,
  optionally stepped ``random_steps`` times with uniformly random actions (the hand moves off its start pose
  above the object and occludes parts of it, the fingers flex), and the five cameras render each world once
  (``ugt.sim.cameras.PartialCloudSensor``, the sensor the vision env uses, with the same config). Pose set
  per split (``SPLIT_POSES``): ``train`` uses the ``rollout`` poses (the paper's V-Encoder learns from the
  trajectories rolled out from those), the held-out splits the ``eval`` poses (what evaluation starts
  from); ``pose_use`` overrides it. A world whose guard reset it during the random steps (object knocked
  off, non-finite) and a world whose cameras saw no object pixel (``partial_count == 0``) give no pair;
  both are counted in ``meta``.

The partial cloud: P points (the sensor fills the P slots cyclically when fewer pixels were kept, so all P
are valid); the complete cloud = the object's canonical library cloud posed by the object's pose at the
render (x, y, z, qx, qy, qz, qw: rotate, then translate). Both in the world frame, metres; the encoder
centres each cloud itself. ``save_pairs`` writes the ``.npz`` that ``ugt encoder train --kind v --pairs``
reads: partial, complete, object_id (what training needs) + partial_count, object_pose, pose_index and
palm_pose (bookkeeping; the env source only has the last two) and ``meta`` (a JSON string: source, split, pose use, cameras, counts; ``read_pairs_meta``).
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ugt import UgtError

PAIR_GROUPS = ("partial_cloud", "partial_count", "object_pose")
SPLITS = ("train", "test_seen_category", "test_unseen_category")
# Which stored pose set each split's pairs start from (see the module docstring).
SPLIT_POSES = {"train": "rollout", "test_seen_category": "eval", "test_unseen_category": "eval"}
POSE_USES = ("train", "rollout", "eval")


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate points ``v`` [..., N, 3] by unit quaternions ``q`` [..., 4] (x, y, z, w)."""
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    u, w = q[..., None, :3], q[..., None, 3:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def pose_cloud(cloud: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """World-frame copy of an object-frame cloud [N, 3] (or [B, N, 3]) at pose(s) [7] (or [B, 7])."""
    pose = np.asarray(pose, np.float64)
    return (quat_rotate(pose[..., 3:7], np.asarray(cloud, np.float64)) + pose[..., None, :3]).astype(np.float32)


def _resample(cloud: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    if len(cloud) == n:
        return cloud
    return cloud[rng.choice(len(cloud), n, replace=len(cloud) < n)]


def pairs_from_store(store_root, library_dir, max_pairs: int, seed: int = 0, *, complete_points: int = 1024,
                     objects=None) -> dict[str, np.ndarray]:
    """Up to ``max_pairs`` steps drawn uniformly without replacement from the store's steps with a
    non-empty partial cloud. Returns ``partial`` float32 [N, P, 3], ``complete`` float32
    [N, complete_points, 3], ``object_id`` str [N] (world frame, metres) and ``object_pose`` float32
    [N, 7]. A canonical cloud of another size than ``complete_points`` is resampled (seeded)."""
    from ugt.assets.library import load_library
    from ugt.data.store import open_store

    if int(max_pairs) < 1:
        raise UgtError(f"max_pairs={max_pairs} must be >= 1")
    store = open_store(store_root)
    missing = [g for g in PAIR_GROUPS if g not in store.groups]
    if missing:
        raise UgtError(f"store {store.root} has no {missing[0]} group; roll out with rollout.vision: true "
                       "to store the camera clouds")
    lib = load_library(library_dir)
    rng = np.random.default_rng(seed)
    want = None if objects is None else set(objects)
    # Pass 1 reads only the small count group: which (chunk, row) steps have a partial cloud.
    cand = []  # (chunk index, row, object id)
    for ci, c in enumerate(store.chunks):
        counts = store.read_chunk(c["name"], ["partial_count"])["partial_count"]
        for oi, _pose, start, length, _ti in c["episodes"]:
            oid = c["objects"][oi]
            if want is not None and oid not in want:
                continue
            rows = start + np.flatnonzero(counts[start:start + length] > 0)
            cand.extend((ci, int(r), oid) for r in rows)
    if not cand:
        raise UgtError(f"store {store.root} has no step with a non-empty partial cloud; check the cameras "
                       "(rollout.cameras: resolution, crop box) and roll out again")
    pick = rng.choice(len(cand), min(int(max_pairs), len(cand)), replace=False)
    pick.sort()  # chunk order: each chunk is decoded once
    clouds: dict[str, np.ndarray] = {}
    partial, complete, ids, poses, counts = [], [], [], [], []
    by_chunk: dict[int, list[tuple[int, str]]] = {}
    for i in pick:
        ci, r, oid = cand[i]
        by_chunk.setdefault(ci, []).append((r, oid))
    for ci, items in by_chunk.items():
        data = store.read_chunk(store.chunks[ci]["name"], ["partial_cloud", "object_pose", "partial_count"])
        for r, oid in items:
            if oid not in clouds:
                clouds[oid] = np.asarray(lib[oid].cloud(), np.float32)
            partial.append(data["partial_cloud"][r].astype(np.float32))
            counts.append(int(data["partial_count"][r]))
            complete.append(pose_cloud(_resample(clouds[oid], complete_points, rng), data["object_pose"][r]))
            ids.append(oid)
            poses.append(data["object_pose"][r])
    # object_pose and partial_count are bookkeeping (load_pairs ignores them)
    return {"partial": np.stack(partial), "complete": np.stack(complete), "object_id": np.asarray(ids, dtype=str),
            "object_pose": np.stack(poses).astype(np.float32), "partial_count": np.asarray(counts, np.int32),
            "meta": {"source": "store", "store": str(Path(store.root).resolve()), "seed": int(seed),
                     "candidates": len(cand)}}


def pairs_from_env(library_dir, split: str, poses_per_object: int, *, objects: Sequence[str] | None = None,
                   pose_use: str | None = None, random_steps: int = 0, action_scale: float = 1.0,
                   descend: float = 0.0,
                   worlds: int = 64, cameras=None, env_cfg=None, complete_points: int = 1024, seed: int = 0,
                   device: str = "cpu", progress: bool | None = None) -> dict[str, Any]:
    """Pairs of ``split``'s objects (all, or ``objects``), ``poses_per_object`` each, rendered in a grasp env.

    The first ``poses_per_object`` stored poses of the use ``pose_use`` (default ``SPLIT_POSES[split]``) of
    every object; worlds are batched ``worlds`` to an env (``worlds // poses_per_object`` objects share one
    env, each with one world per pose; more poses than worlds take several reset rounds). ``random_steps``
    control steps of uniform random actions in [-action_scale, action_scale]^24 (seeded) follow each reset;
    ``descend`` > 0 adds a downward palm-force action, constant over the steps and drawn per world uniformly
    in [0, descend], so that hands come down towards the object by different amounts and occlude it (palm
    speed ~1.9 m/s per unit action: 0.5 for 6 steps lowers the palm ~9 cm from its start 20 cm above the table).
    ``cameras``: a ``CameraConfig`` (default: the reference cameras, 256 px); ``env_cfg``: an ``EnvConfig``
    for the physics (its vision flag and cameras are ignored: the sensor here renders once per pose).
    Returns the arrays ``save_pairs`` writes (see the module docstring) and ``meta``.
    """
    import torch
    from tqdm import tqdm

    from ugt.assets.library import load_library
    from ugt.sim.cameras import CameraConfig, PartialCloudSensor
    from ugt.sim.env import EnvConfig, objects_from_library, pose_env
    from ugt.sim.poses import load_poses

    if split not in SPLITS:
        raise UgtError(f"unknown split '{split}': choose one of {', '.join(SPLITS)}")
    use = pose_use or SPLIT_POSES[split]
    if use not in POSE_USES:
        raise UgtError(f"unknown pose use '{use}': choose one of {', '.join(POSE_USES)}")
    n = int(poses_per_object)
    if n < 1:
        raise UgtError(f"--poses-per-object {n}: give at least 1")
    if int(worlds) < 1:
        raise UgtError(f"--worlds {worlds}: give at least 1")
    if int(random_steps) < 0:
        raise UgtError(f"--random-steps {random_steps}: give 0 or more")
    if not 0.0 <= float(descend) <= 1.0 or not 0.0 <= float(action_scale) <= 1.0:
        raise UgtError(f"--descend {descend} and --action-scale {action_scale} must lie in [0, 1] (action units)")
    lib = load_library(library_dir)
    in_split = lib.ids(split=split)
    if objects:
        for oid in objects:
            if oid not in lib:
                raise UgtError(f"no object '{oid}' in library {lib.root}; see `ugt assets info {lib.root}`")
            if lib[oid].split != split:
                raise UgtError(f"object '{oid}' is in split {lib[oid].split}, not {split}; pass --split {lib[oid].split}")
        ids = list(dict.fromkeys(objects))
    else:
        ids = in_split
    if not ids:
        raise UgtError(f"library {lib.root} has no objects in split {split}")
    for oid in ids:  # fail before any env is built: poses.json present, every object settled, enough poses
        have = len(load_poses(library_dir, oid, use))
        if have < n:
            raise UgtError(f"object '{oid}' has {have} '{use}' poses, fewer than --poses-per-object {n}; "
                           f"ask for at most {have} or settle more with `ugt poses` (a preset with {use}: {n})")
    cams = cameras or CameraConfig()
    base = (env_cfg or EnvConfig()).model_copy(update={"vision": False, "device": device, "seed": int(seed)})
    per = min(n, int(worlds))  # worlds per object in one env
    per_env = max(1, int(worlds) // per)  # objects per env
    rounds = -(-n // per)
    gen = torch.Generator().manual_seed(int(seed))
    partial, counts, complete, out_ids, poses, pose_idx, palms = [], [], [], [], [], [], []
    dropped = {"empty": 0, "guard_reset": 0}
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    t_render = 0.0
    bar = tqdm(total=len(ids) * n, desc=f"pairs {split}", unit="pose", dynamic_ncols=True,
               disable=(not progress) if progress is not None else None)
    try:
        for c0 in range(0, len(ids), per_env):
            chunk = ids[c0:c0 + per_env]
            env_objs = objects_from_library(Path(library_dir), chunk, use)
            world_obj = np.repeat(np.arange(len(chunk)), per)
            env = pose_env(env_objs, world_obj, base)
            sensor = PartialCloudSensor(env.scene, cams)
            W = env.num_envs
            clouds = [_resample(np.asarray(o.cloud, np.float32), complete_points, rng) for o in env_objs]
            local = np.tile(np.arange(per), len(chunk))
            for r in range(rounds):
                want = r * per + local
                valid = want < n
                idx = np.minimum(want, n - 1)
                env.reset_to(torch.as_tensor(idx, dtype=torch.long))
                broken = torch.zeros(W, dtype=torch.bool, device=env.torch_device)
                down = torch.rand(W, generator=gen) * float(descend)
                with torch.inference_mode():
                    for _ in range(int(random_steps)):
                        a = (torch.rand(W, env.num_actions, generator=gen) * 2.0 - 1.0) * float(action_scale)
                        a[:, 2] -= down  # the env clamps actions to [-1, 1]
                        _, _, dones, _ = env.step(a.to(env.torch_device))
                        broken |= dones.bool()
                tr = time.perf_counter()
                sensor.update()
                t_render += time.perf_counter() - tr
                pts = sensor.points.detach().cpu().numpy().copy()
                cnt = sensor.count.detach().cpu().numpy().copy()
                obj_pose = env.scene.object_pose().astype(np.float32)
                palm = env.scene.palm_pose().astype(np.float32)
                brk = broken.cpu().numpy()
                for w in np.flatnonzero(valid):
                    if brk[w]:
                        dropped["guard_reset"] += 1
                        continue
                    if cnt[w] <= 0:
                        dropped["empty"] += 1
                        continue
                    k = int(world_obj[w])
                    partial.append(pts[w].astype(np.float32))
                    counts.append(int(cnt[w]))
                    complete.append(pose_cloud(clouds[k], obj_pose[w]))
                    out_ids.append(chunk[k])
                    poses.append(obj_pose[w])
                    pose_idx.append(int(idx[w]))
                    palms.append(palm[w])
                bar.update(int(valid.sum()))
            del sensor, env
    finally:
        bar.close()
    if not partial:
        raise UgtError(f"no pose of split {split} gave a non-empty partial cloud ({dropped['empty']} empty views, "
                       f"{dropped['guard_reset']} guard resets); check the cameras (resolution, crop box) "
                       "or use fewer --random-steps")
    meta = {"source": "env", "library": str(Path(library_dir).resolve()), "split": split, "pose_use": use,
            "objects": len(ids), "poses_per_object": n, "random_steps": int(random_steps),
            "action_scale": float(action_scale), "descend": float(descend), "worlds": int(worlds), "seed": int(seed), "device": device,
            "cameras": cams.model_dump(mode="json"), "pairs": len(partial), "dropped": dropped,
            "partial_count": {"min": int(min(counts)), "median": float(np.median(counts)), "max": int(max(counts)),
                              "below_points": int(sum(c < cams.num_points for c in counts))},
            "seconds": round(time.perf_counter() - t0, 2), "render_seconds": round(t_render, 2)}
    return {"partial": np.stack(partial), "complete": np.stack(complete), "object_id": np.asarray(out_ids, dtype=str),
            "object_pose": np.stack(poses).astype(np.float32), "partial_count": np.asarray(counts, np.int32),
            "pose_index": np.asarray(pose_idx, np.int32), "palm_pose": np.stack(palms), "meta": meta}


def save_pairs(pairs: dict, path) -> Path:
    """Write ``pairs`` as the ``.npz`` that ``ugt encoder train --kind v --pairs FILE`` reads (atomically)."""
    from ugt.io import atomic_save_npz

    path = Path(path)
    if path.suffix != ".npz":
        raise UgtError(f"pairs file {path} must end in .npz; name it e.g. {path.with_suffix('.npz').name}")
    path.parent.mkdir(parents=True, exist_ok=True)
    arrs = {"partial": np.asarray(pairs["partial"], np.float32), "complete": np.asarray(pairs["complete"], np.float32),
            "object_id": np.asarray(pairs["object_id"], dtype=str)}
    for k, dt in (("object_pose", np.float32), ("partial_count", np.int32), ("pose_index", np.int32),
                  ("palm_pose", np.float32)):
        if k in pairs:
            arrs[k] = np.asarray(pairs[k], dt)
    if "meta" in pairs:
        arrs["meta"] = np.asarray(json.dumps(pairs["meta"]))
    atomic_save_npz(path, arrs)
    return path


def read_pairs_meta(path) -> dict[str, Any]:
    """The ``meta`` dict a pairs file was written with ({} for files without one)."""
    with np.load(Path(path), allow_pickle=False) as d:
        return json.loads(str(d["meta"])) if "meta" in d.files else {}

"""V-Encoder training pairs from a vision rollout store (``rollout.vision: true``).

A pair is one stored step: the partial cloud the cameras saw (``partial_cloud``, kept only when
``partial_count > 0``; the sensor already fills the P slots cyclically, so all P points are valid) and
the complete cloud = the object's canonical library cloud posed by the stored ``object_pose``
(x, y, z, qx, qy, qz, qw: rotate, then translate). Both are in the world frame; the encoder centres
each cloud itself. ``save_pairs`` writes the ``.npz`` that ``ugt encoder train --kind v --pairs`` reads.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ugt import UgtError

PAIR_GROUPS = ("partial_cloud", "partial_count", "object_pose")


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
    partial, complete, ids, poses = [], [], [], []
    by_chunk: dict[int, list[tuple[int, str]]] = {}
    for i in pick:
        ci, r, oid = cand[i]
        by_chunk.setdefault(ci, []).append((r, oid))
    for ci, items in by_chunk.items():
        data = store.read_chunk(store.chunks[ci]["name"], ["partial_cloud", "object_pose"])
        for r, oid in items:
            if oid not in clouds:
                clouds[oid] = np.asarray(lib[oid].cloud(), np.float32)
            partial.append(data["partial_cloud"][r].astype(np.float32))
            complete.append(pose_cloud(_resample(clouds[oid], complete_points, rng), data["object_pose"][r]))
            ids.append(oid)
            poses.append(data["object_pose"][r])
    # object_pose is bookkeeping (load_pairs ignores it): which stored pose each complete cloud is in
    return {"partial": np.stack(partial), "complete": np.stack(complete), "object_id": np.asarray(ids, dtype=str),
            "object_pose": np.stack(poses).astype(np.float32)}


def save_pairs(pairs: dict, path) -> Path:
    """Write ``pairs`` as the ``.npz`` that ``ugt encoder train --kind v --pairs FILE`` reads (atomically)."""
    from ugt.io import atomic_write

    path = Path(path)
    if path.suffix != ".npz":
        raise UgtError(f"pairs file {path} must end in .npz; name it e.g. {path.with_suffix('.npz').name}")
    path.parent.mkdir(parents=True, exist_ok=True)
    arrs = {"partial": np.asarray(pairs["partial"], np.float32), "complete": np.asarray(pairs["complete"], np.float32),
            "object_id": np.asarray(pairs["object_id"], dtype=str)}
    if "object_pose" in pairs:
        arrs["object_pose"] = np.asarray(pairs["object_pose"], np.float32)
    atomic_write(path, lambda f: np.savez(f, **arrs))
    return path

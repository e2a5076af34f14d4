"""Benchmark the keypoint-to-cloud distance kernels against torch (cdist + min) on the same data and device.

    python tools/bench_kernels.py                       # CUDA, 16,384 worlds x 36 keypoints x 1,024 points
    python tools/bench_kernels.py --device cpu --worlds 64   # smoke check

Timed (median of --runs after --warmup; on a GPU, CUDA events around host-synchronised calls, so launch
overhead is included; variants_gpu_event_ms brackets Warp's stream alone; on CPU, perf_counter):
  object_{simple,blocked}   object_distance: keypoint -> object frame, nearest point, per-world mean;
                            ours_ms is object_blocked, the default variant
  partial_{simple,blocked}  partial_distance with every world its own world-frame cloud (n_valid = P):
                            no cross-world cache sharing, the vision setting's worst case
  torch_ms                  the same work in torch: keypoints into the object frame, cdist to the
                            per-world cloud (gathered once, outside the timing, which favours torch), min,
                            mean
Agreement: max |ours - torch| over all distances, and each against a float64 numpy reference on a subset.
Writes JSON (default docs/results/bench_kernels.json; --out to choose).
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import statistics
import time
from pathlib import Path

import numpy as np
import torch
import warp as wp

from ugt import stack_versions
from ugt.kernels import distance as kd
from ugt.kernels import keypoints as kk
from ugt.kernels import observations as ko
from ugt.kernels import rewards as kr


def _quat_xyzw_to_matrix(q: np.ndarray) -> np.ndarray:
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def make_data(n_worlds: int, n_kp: int, n_pts: int, n_obj: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    clouds = (rng.normal(size=(n_obj, n_pts, 3)) * 0.05).astype(np.float32)
    q = rng.normal(size=(n_worlds, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    pos = np.array([0.0, 0.0, 0.65]) + rng.uniform(-0.1, 0.1, size=(n_worlds, 3))
    pose = np.concatenate([pos, q], 1).astype(np.float32)
    kp = (pos[:, None, :] + rng.uniform(-0.25, 0.25, size=(n_worlds, n_kp, 3))).astype(np.float32)
    world_object = rng.integers(0, n_obj, size=n_worlds).astype(np.int32)
    return clouds, pose, kp, world_object


def reference(clouds, pose, kp, world_object):
    """float64 numpy: cloud into the world frame, brute-force nearest distance."""
    rot = _quat_xyzw_to_matrix(pose[:, 3:].astype(np.float64))
    world = np.einsum("wij,wpj->wpi", rot, clouds[world_object].astype(np.float64)) + pose[:, None, :3]
    diff = kp.astype(np.float64)[:, :, None, :] - world[:, None, :, :]
    return np.sqrt((diff**2).sum(-1)).min(-1)


def timed(fn, device: str, warmup: int, runs: int) -> float:
    """Median milliseconds of fn() over `runs`, after `warmup` calls."""
    for _ in range(warmup):
        fn()
    times = []
    if device.startswith("cuda"):
        torch.cuda.synchronize()
        wp.synchronize_device(device)
        for _ in range(runs):
            start, stop = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
            # Warp launches on its own stream: synchronise around the events so they bracket its work.
            wp.synchronize_device(device)
            start.record()
            fn()
            wp.synchronize_device(device)
            stop.record()
            torch.cuda.synchronize()
            times.append(start.elapsed_time(stop))
    else:
        for _ in range(runs):
            t0 = time.perf_counter()
            fn()
            wp.synchronize_device(device)
            times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def warp_event_timed(fn, device: str, warmup: int, runs: int) -> float:
    """Median milliseconds from Warp events on Warp's stream (no host synchronisation inside the window)."""
    for _ in range(warmup):
        fn()
    wp.synchronize_device(device)
    times = []
    for _ in range(runs):
        e0, e1 = wp.Event(device, enable_timing=True), wp.Event(device, enable_timing=True)
        wp.record_event(e0)
        fn()
        wp.record_event(e1)
        wp.synchronize_event(e1)
        times.append(wp.get_event_elapsed_time(e0, e1))
    return statistics.median(times)


def other_kernels(n_worlds: int, device: str, warmup: int, runs: int) -> dict:
    """Time the keypoint, observation and reward kernels on Newton-shaped random state (24 hand bodies +
    1 object per world; 36 coordinates and 34 dofs per world)."""
    rng = np.random.default_rng(1)
    nb, nc, nd = 25, 36, 34
    q = rng.normal(size=(n_worlds * nb, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    body_np = np.concatenate([rng.uniform(-0.5, 0.5, size=(n_worlds * nb, 3)), q], 1).astype(np.float32)

    def arr(x, dtype):
        return wp.array(x, dtype=dtype, device=device)

    def i32(x):
        return arr(np.asarray(x, np.int32), wp.int32)

    def f32(shape):
        return arr(rng.uniform(-1, 1, size=shape).astype(np.float32), wp.float32)

    body_q = arr(body_np, wp.transform)
    body_qd = arr(rng.normal(size=(n_worlds * nb, 6)).astype(np.float32), wp.spatial_vector)
    hand_start = i32(np.arange(n_worlds) * nb)
    object_body = i32(np.arange(n_worlds) * nb + 24)
    kp_body, kp_off = i32(rng.integers(0, 24, size=36)), arr(np.zeros((36, 3), np.float32), wp.vec3)
    kp = kk.compute_keypoints(body_q, kp_body, kp_off, hand_start)
    q_start, qd_start, offs = i32(np.arange(n_worlds) * nc + 7), i32(np.arange(n_worlds) * nd + 6), i32(np.arange(22))
    joint_q, joint_qd, joint_f = f32(n_worlds * nc), f32(n_worlds * nd), f32(n_worlds * nd)
    lo, hi = arr(np.full(22, -1.0, np.float32), wp.float32), arr(np.full(22, 1.0, np.float32), wp.float32)
    actions = arr(rng.uniform(-1, 1, size=(n_worlds, 24)).astype(np.float32), wp.float32)
    goal = arr(np.tile(np.float32([0, 0, 0.9]), (n_worlds, 1)), wp.vec3)
    dist = arr(rng.uniform(0, 0.3, size=(n_worlds, 36)).astype(np.float32), wp.float32)
    mean = arr(rng.uniform(0, 0.3, size=n_worlds).astype(np.float32), wp.float32)
    progress = i32(rng.integers(0, 200, size=n_worlds))
    obs = wp.empty((n_worlds, ko.TEACHER_DIM), dtype=wp.float32, device=device)
    q_open = arr(np.float32(kr.Q_OPEN), wp.float32)
    success = wp.zeros(n_worlds, dtype=wp.int32, device=device)
    reward = wp.empty(n_worlds, dtype=wp.float32, device=device)
    terms = wp.empty((n_worlds, 6), dtype=wp.float32, device=device)
    wrench = wp.zeros(n_worlds * nb, dtype=wp.spatial_vector, device=device)
    tips = i32([5, 9, 13, 18, 23])
    params = kr.RewardParams()
    cloud = arr(rng.uniform(-0.05, 0.05, size=(1, 1024, 3)).astype(np.float32), wp.vec3)
    world_object = i32(np.zeros(n_worlds))
    lift = kr.object_lift(cloud, world_object, body_q, object_body, 0.6)
    low = wp.empty((n_worlds, kr.LIFT_SPLIT), dtype=wp.float32, device=device)  # the env keeps its scratch too
    fns = {
        "keypoints": lambda: kk.compute_keypoints(body_q, kp_body, kp_off, hand_start, out=kp),
        "teacher_obs": lambda: ko.assemble_teacher_obs(
            obs, body_q=body_q, body_qd=body_qd, hand_body_start=hand_start, palm_body=0, fingertip_body=tips,
            joint_q=joint_q, joint_qd=joint_qd, finger_q_start=q_start, finger_q_offset=offs,
            finger_qd_start=qd_start, finger_qd_offset=offs, q_lower=lo, q_upper=hi, actions=actions,
            object_body=object_body, goal=goal, dist=dist, progress=progress, joint_force=joint_f,
            body_wrench=wrench,
        ),
        "object_lift": lambda: kr.object_lift(cloud, world_object, body_q, object_body, 0.6, lift=lift, low=low),
        "rewards": lambda: kr.compute_rewards(
            params, mean, joint_q, q_start, offs, q_open, actions, body_q, object_body, goal, success, lift,
            reward=reward, terms=terms,
        ),
    }  # fmt: skip
    out = {name: timed(fn, device, warmup, runs) for name, fn in fns.items()}
    if device.startswith("cuda"):
        out.update({f"{name}_gpu_event": warp_event_timed(fn, device, warmup, runs) for name, fn in fns.items()})
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cuda:0")
    ap.add_argument("--worlds", type=int, default=16384)
    ap.add_argument("--keypoints", type=int, default=36)
    ap.add_argument("--points", type=int, default=1024)
    ap.add_argument("--objects", type=int, default=1, help="distinct canonical clouds (a teacher uses 1)")
    ap.add_argument("--warmup", type=int, default=10)
    ap.add_argument("--runs", type=int, default=50)
    ap.add_argument("--check-worlds", type=int, default=256, help="worlds checked against float64 numpy")
    ap.add_argument("--out", default="docs/results/bench_kernels.json")
    args = ap.parse_args(argv)

    wp.init()
    device = args.device
    tdev = torch.device(device)
    clouds_np, pose_np, kp_np, wo_np = make_data(args.worlds, args.keypoints, args.points, args.objects)

    # Warp inputs. body_q here is a [W] pose array, so object_body = arange(W).
    clouds = wp.array(clouds_np, dtype=wp.vec3, device=device)
    body_q = wp.array(pose_np, dtype=wp.transform, device=device)
    object_body = wp.array(np.arange(args.worlds, dtype=np.int32), dtype=wp.int32, device=device)
    world_object = wp.array(wo_np, dtype=wp.int32, device=device)
    kp = wp.array(kp_np, dtype=wp.vec3, device=device)
    dist = wp.empty((args.worlds, args.keypoints), dtype=wp.float32, device=device)
    mean = wp.empty(args.worlds, dtype=wp.float32, device=device)

    # Partial setting: each world its own world-frame copy of its cloud.
    rot_np = _quat_xyzw_to_matrix(pose_np[:, 3:].astype(np.float64))
    world_clouds_np = (
        np.einsum("wij,wpj->wpi", rot_np, clouds_np[wo_np].astype(np.float64)) + pose_np[:, None, :3]
    ).astype(np.float32)
    wclouds = wp.array(world_clouds_np, dtype=wp.vec3, device=device)
    n_valid = wp.full(args.worlds, args.points, dtype=wp.int32, device=device)

    outs = {}

    def make(setting: str, variant: str):
        d, m = wp.empty_like(dist), wp.empty_like(mean)
        outs[f"{setting}_{variant}"] = (d, m)
        if setting == "object":
            return lambda: kd.object_distance(
                kp, clouds, world_object, body_q, object_body, dist=d, mean=m, variant=variant
            )
        return lambda: kd.partial_distance(kp, wclouds, n_valid, dist=d, mean=m, variant=variant)

    fns = {f"{s_}_{v}": make(s_, v) for s_ in ("object", "partial") for v in ("simple", "blocked")}

    # Torch inputs on the same device; the per-world cloud gather is done once, outside the timing.
    t_clouds = torch.from_numpy(clouds_np).to(tdev)[torch.from_numpy(wo_np).long().to(tdev)]
    t_pos = torch.from_numpy(pose_np[:, :3]).to(tdev)
    t_rot = torch.from_numpy(rot_np.astype(np.float32)).to(tdev)
    t_kp = torch.from_numpy(kp_np).to(tdev)
    t_out = {}

    def torch_fn():
        local = torch.einsum("wji,wkj->wki", t_rot, t_kp - t_pos[:, None, :])  # R^T (p - t)
        d = torch.cdist(local, t_clouds).min(dim=-1).values
        t_out["d"], t_out["m"] = d, d.mean(dim=-1)

    with torch.no_grad():
        variant_ms = {name: timed(fn, device, args.warmup, args.runs) for name, fn in fns.items()}
        torch_ms = timed(torch_fn, device, args.warmup, args.runs)
        event_ms = (
            {name: warp_event_timed(fn, device, args.warmup, args.runs) for name, fn in fns.items()}
            if device.startswith("cuda")
            else None
        )

    default = "object_blocked"  # what object_distance() uses unless told otherwise
    ours_d = outs[default][0].numpy()
    torch_d = t_out["d"].cpu().numpy()
    n_chk = min(args.check_worlds, args.worlds)
    ref = reference(clouds_np[:, :, :], pose_np[:n_chk], kp_np[:n_chk], wo_np[:n_chk])
    result = {
        "card": torch.cuda.get_device_name(tdev) if device.startswith("cuda") else "cpu",
        "date": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        "versions": stack_versions(),
        "config": {
            "device": device,
            "worlds": args.worlds,
            "keypoints": args.keypoints,
            "points": args.points,
            "objects": args.objects,
            "warmup": args.warmup,
            "runs": args.runs,
            "timing": "CUDA events around synchronised calls" if device.startswith("cuda") else "perf_counter",
        },
        "ours": default,
        "ours_ms": variant_ms[default],
        "torch_ms": torch_ms,
        "speedup": torch_ms / variant_ms[default],
        "max_abs_diff": float(np.abs(ours_d - torch_d).max()),
        "max_abs_diff_mean": float(np.abs(outs[default][1].numpy() - t_out["m"].cpu().numpy()).max()),
        "max_abs_err_ours_vs_fp64": float(np.abs(ours_d[:n_chk] - ref).max()),
        "max_abs_err_torch_vs_fp64": float(np.abs(torch_d[:n_chk] - ref).max()),
        "variants_ms": variant_ms,
        "variants_gpu_event_ms": event_ms,
        "variants_max_abs_diff_vs_torch": {
            name: float(np.abs(d.numpy() - torch_d).max()) for name, (d, _) in outs.items()
        },
        "other_kernels_ms": other_kernels(args.worlds, device, args.warmup, args.runs),
        "warp_version": wp.__version__,
        "torch_version": torch.__version__,
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))
    print(f"wrote {out}")
    return result


if __name__ == "__main__":
    main()

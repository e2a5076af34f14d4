"""Benchmark PartialCloudSensor: partial clouds per second for W worlds x 5 cameras.

Example (CPU, tiny):  python tools/bench_camera.py --worlds 2 --resolution 64 --iters 3 --out /tmp/cam.json
GPU:                  python tools/bench_camera.py --device cuda:0 --worlds 4096 --resolution 256 --out ...

Scene: the grasp scene (hand at its start pose above the object, table) with a 6.9 cm cube (the smallest
cube of the dataset's 0.06 scale) resting at the table centre in every world. Each timed update = BVH refit
+ render + back-projection + reduction; the split (ms per update) synchronises between stages, so
``clouds_per_s`` comes from separate unsynchronised-stage runs (one sync per update).
"""

from __future__ import annotations

import argparse
import datetime
import json
import platform
import time
from pathlib import Path

from ugt import stack_versions


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--worlds", type=int, nargs="+", default=[2])
    ap.add_argument("--resolution", type=int, nargs="+", default=[64])
    ap.add_argument("--device", default=None, help="warp device (default: cuda:0 if present, else cpu)")
    ap.add_argument("--iters", type=int, default=5)
    ap.add_argument("--max-worlds-per-render", type=int, default=1024)
    ap.add_argument("--size", type=float, default=0.069, help="cube edge [m]")
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args(argv)

    import warp as wp

    wp.config.quiet = True
    from ugt.sim.cameras import CameraConfig, PartialCloudSensor
    from ugt.sim.scene import ObjectAsset, SceneConfig, build_scene

    dev = wp.get_device(a.device or ("cuda:0" if wp.is_cuda_available() else "cpu"))
    card = wp.get_device(dev).name if dev.is_cuda else platform.processor() or "cpu"
    runs = []
    for W in a.worlds:
        scene = build_scene([ObjectAsset.box(a.size)], [0] * W, SceneConfig(), device=dev)
        for res in a.resolution:
            cfg = CameraConfig(resolution=res, max_worlds_per_render=a.max_worlds_per_render)
            t0 = time.perf_counter()
            sensor = PartialCloudSensor(scene, cfg)
            sensor.update()  # compiles / loads kernels
            wp.synchronize_device(dev)
            first = time.perf_counter() - t0
            split: dict = {}
            for _ in range(a.iters):
                sensor.update(timings=split)
            t0 = time.perf_counter()
            for _ in range(a.iters):
                sensor.update()
            wp.synchronize_device(dev)
            dt = (time.perf_counter() - t0) / a.iters
            count = sensor.count_wp.numpy()
            run = dict(
                worlds=W, resolution=res, cameras=sensor.num_cameras, points=cfg.num_points,
                batches=len(sensor._batches), rays_per_update=W * sensor.num_cameras * res * res,
                ms_per_update=1e3 * dt, clouds_per_s=W / dt, mrays_per_s=W * sensor.num_cameras * res * res / dt / 1e6,
                ms_split={k: 1e3 * v / a.iters for k, v in split.items()},
                first_update_s=first, count_mean=float(count.mean()), count_min=int(count.min()),
                image_gb=2 * 4 * sensor.depth.size / 1e9,
            )
            print(json.dumps(run))
            runs.append(run)
            del sensor
        del scene
    out = dict(card=card, device=str(dev), date=datetime.datetime.now().isoformat(timespec="seconds"),
               versions=stack_versions(),
               config=dict(iters=a.iters, cube=a.size, fov_deg=90.0, max_worlds_per_render=a.max_worlds_per_render),
               runs=runs, clouds_per_s=runs[-1]["clouds_per_s"] if runs else None)
    if a.out:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    main()

"""Physics-only throughput of the grasp scene: env-steps/s for W worlds under random actions.

Random actions cover the whole range (wrist force/torque included) and are redrawn on the device every
step; on CUDA the control step is a captured CUDA graph (Scene.step). Worlds flagged by the guard are
counted and reset (outside the timed region's graph, as the env would).

    python tools/bench_physics.py --device cuda --worlds 4096 --steps 500 --out results/bench_physics.json
    python tools/bench_physics.py --device cpu --worlds 4 --steps 20 --out /tmp/bench.json
"""

from __future__ import annotations

import argparse
import datetime
import json
import platform
import time
import warnings
from pathlib import Path

import numpy as np
from ugt import stack_versions


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--worlds", type=int, default=4096)
    ap.add_argument("--steps", type=int, default=500)
    ap.add_argument("--warmup", type=int, default=5)
    ap.add_argument("--objects", choices=["box", "mixed"], default="mixed",
                    help="one box everywhere, or box/cylinder alternating in blocks (heterogeneous worlds)")
    ap.add_argument("--substeps", type=int, default=2)
    ap.add_argument("--nconmax", type=int, default=None)
    ap.add_argument("--njmax", type=int, default=None)
    ap.add_argument("--no-graph", action="store_true")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)

    warnings.filterwarnings("ignore")
    import warp as wp

    wp.config.quiet = True
    from ugt.sim.scene import ObjectAsset, SceneConfig, build_scene

    cfg_kw = {"substeps": args.substeps}
    if args.nconmax:
        cfg_kw["nconmax"] = args.nconmax
    if args.njmax:
        cfg_kw["njmax"] = args.njmax
    cfg = SceneConfig(**cfg_kw)
    objs = [ObjectAsset.box(0.06, id="box"), ObjectAsset.cylinder(0.03, 0.08, id="cylinder")]
    W = args.worlds
    world_objects = np.zeros(W, np.int64) if args.objects == "box" else (np.arange(W) * 2 // max(W, 1)) % 2
    t0 = time.perf_counter()
    scene = build_scene(objs, world_objects, cfg, device=args.device)
    build_s = time.perf_counter() - t0
    scene.use_graph = scene.device.is_cuda and not args.no_graph
    dev = scene.device

    @wp.kernel
    def draw(seed: int, step: int, out: wp.array2d[wp.float32]):
        w, i = wp.tid()
        s = wp.rand_init(seed, (step * out.shape[0] + w) * out.shape[1] + i)
        out[w, i] = wp.randf(s) * 2.0 - 1.0

    buf = scene._actions_in  # draw straight into the scene's input buffer (no host copies)
    nan_worlds = 0
    flagged_worlds = 0

    def one(step: int) -> None:
        wp.launch(draw, dim=(W, 24), inputs=[args.seed, step], outputs=[buf], device=dev)
        scene.step()

    t0 = time.perf_counter()
    for k in range(args.warmup):
        one(k)
    wp.synchronize_device(dev)
    warm_s = time.perf_counter() - t0
    flags_total = np.zeros(W, np.int64)
    t0 = time.perf_counter()
    chunk = 50
    for k in range(args.steps):
        one(args.warmup + k)
        if (k + 1) % chunk == 0 or k + 1 == args.steps:
            f = scene.flags.numpy()  # a sync every `chunk` steps, as an env checking resets would
            if f.any():
                flags_total += f != 0
                nan_worlds += int(((f & 1) != 0).sum())
                flagged_worlds += int((f != 0).sum())
                scene.reset_worlds(f != 0)
    wp.synchronize_device(dev)
    run_s = time.perf_counter() - t0
    sps = W * args.steps / run_s
    mem = None
    card = platform.processor() or platform.machine()
    if dev.is_cuda:
        card = wp.get_device(dev).name
        try:
            import subprocess

            mem = int(subprocess.check_output(["nvidia-smi", "--query-gpu=memory.used", "--format=csv,noheader,nounits"],
                                              text=True).split()[0])
        except Exception:  # noqa: BLE001 - memory is a nice-to-have
            mem = None
    res = {
        "card": card,
        "device": str(dev),
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "versions": stack_versions(),
        "config": {"worlds": W, "steps": args.steps, "substeps": cfg.substeps, "dt": cfg.dt, "objects": args.objects,
                   "nconmax": cfg.nconmax, "njmax": cfg.njmax, "cuda_graph": bool(scene._graph is not None),
                   "integrator": cfg.integrator, "cone": cfg.cone, "multiccd": cfg.multiccd},
        "figures": {"env_steps_per_s": sps, "build_s": build_s, "warmup_s": warm_s, "run_s": run_s,
                    "nan_worlds": nan_worlds, "flagged_worlds": flagged_worlds,
                    "max_contacts_last_step": scene.contact_count(), "gpu_memory_used_mib": mem},
    }
    print(json.dumps(res, indent=2))
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(res, indent=2) + "\n")
    return res


if __name__ == "__main__":
    main()

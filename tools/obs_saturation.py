"""How much of the teacher's observation sits at the clamp: per observation sub-group, the fraction of values
at +-clip and the median |value|, along the scripted grasp of ugt/sim/scripted_grasp.py (6 cm box; approach, close,
lift) and under uniform random actions (an untrained policy), on the CPU. The scales are the reference's
(joint velocity x0.2, forces x10, clip 5; ugt/sim/env.py ObsConfig); a group that is mostly at the clamp
carries little more than a sign.

    python tools/obs_saturation.py --out docs/results/logs/obs_saturation_cpu.log
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--worlds", type=int, default=16, help="half grasp, half random actions")
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--out", type=Path, required=True, help="the text log to write")
    a = ap.parse_args()
    import torch
    import trimesh
    import warp as wp

    from ugt.sim.scripted_grasp import GRASPS, ScriptedGrasp  # the scene test's grasp

    from cpu_log import CpuLog
    from ugt.kernels.observations import SUB_LAYOUT
    from ugt.sim.env import EnvObject, GraspEnv
    from ugt.sim.scene import ObjectAsset

    wp.config.quiet = True
    box = ObjectAsset.box(0.06, id="box")
    cloud = trimesh.Trimesh(*box.pieces[0]).sample(1024, seed=0).astype(np.float32)
    pose = np.array([[0, 0, 0.6 + box.half_height, 0, 0, 0, 1]], np.float32)
    W, G = a.worlds, a.worlds // 2
    env = GraspEnv([EnvObject(box, cloud, pose)], [0] * W)
    env.max_episode_length = 1 << 30  # one episode of --steps, no time-out reset
    sc = env.scene
    env.reset_to([0] * W)
    top = sc.object_pose()[:, 2] + 0.03
    rng = np.random.default_rng(0)
    obs = []
    grasp = ScriptedGrasp(sc, [GRASPS["box"]] * W, top)  # worlds G and on get random actions below
    for t in range(a.steps):
        act = grasp.actions(t)
        act[G:] = rng.uniform(-1.0, 1.0, (W - G, 24))
        env.step(torch.from_numpy(act))
        obs.append(env.obs_t.clone().numpy())
    O, clip = np.array(obs), float(env.cfg.obs.clip)
    log = CpuLog(f"python tools/obs_saturation.py --worlds {W} --steps {a.steps}; 6 cm box; worlds 0-{G - 1} the "
                 f"scripted grasp, {G}-{W - 1} uniform random actions; per sub-group: fraction of values at +-{clip:g} "
                 "and median |value|, over all steps and dims")
    log.add(f"{'group':18s} {'grasp at clip':>14s} {'grasp |x| p50':>14s} {'random at clip':>15s} "
            f"{'random |x| p50':>15s}", echo=False)
    for name, (s, n) in SUB_LAYOUT.items():
        g, r = (np.abs(x.reshape(-1, n)) for x in (O[:, :G, s:s + n], O[:, G:, s:s + n]))
        log.add(f"{name:18s} {(g >= clip - 1e-4).mean():14.3f} {np.median(g):14.3f} "
                f"{(r >= clip - 1e-4).mean():15.3f} {np.median(r):15.3f}")
    log.write(a.out)


if __name__ == "__main__":
    main()

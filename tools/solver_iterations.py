"""Solver iterations along the scripted grasp of ugt/sim/scripted_grasp.py (6 cm box, r 3 cm cylinder), on the CPU,
under the default cap (100 iterations, 50 line-search) and tighter ones: how many MuJoCo Newton-solver
iterations a contact-rich grasp needs, and whether the grasp survives a cap (``scene.iterations`` /
``scene.ls_iterations``, ugt/sim/scene.py; ``bench_env --policy`` times the caps on the GPU).

    python tools/solver_iterations.py --out docs/results/logs/solver_iterations_cpu.log
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--caps", default="100/50,20/10,8/4,4/2", help="iterations/ls_iterations pairs")
    ap.add_argument("--out", type=Path, required=True, help="the text log to write")
    a = ap.parse_args()
    import warp as wp

    from cpu_log import CpuLog
    from ugt.sim.env import EnvConfig
    from ugt.sim.scene import SceneConfig
    from ugt.sim.scripted_grasp import ScriptedGrasp, scripted_scene, scripted_start  # the scene test's grasp

    GOAL = np.asarray(EnvConfig().goal)

    wp.config.quiet = True
    log = CpuLog(f"python tools/solver_iterations.py --caps {a.caps}; per world [box, cylinder]: solver iterations of "
                 "the last substep of each of 200 control steps, and the final distance to the goal (success < 0.05 m)")
    for cap in a.caps.split(","):
        it, ls = (int(x) for x in cap.split("/"))
        scene = scripted_scene(SceneConfig(iterations=it, ls_iterations=ls))
        scene.solver.mjw_model.opt.warn_overflow = 0  # the capped runs hit their caps on purpose
        params, top = scripted_start(scene)
        grasp = ScriptedGrasp(scene, params, top)
        niter = []
        for t in range(200):
            scene.step(grasp.actions(t))
            niter.append(scene.solver.mjw_data.solver_niter.numpy().copy())
        n = np.array(niter)
        dist = np.linalg.norm(scene.object_pose()[:, :3] - GOAL, axis=1)
        log.add(f"cap {it}/{ls}: median {np.median(n, 0).tolist()} p99 {np.percentile(n, 99, 0).round(1).tolist()} "
                f"max {n.max(0).tolist()} steps at the cap {(n >= it).mean(0).round(3).tolist()}; "
                f"final distance {dist.round(3).tolist()}")
    log.write(a.out)


if __name__ == "__main__":
    main()

"""How deep the hand sinks into a held object: along the scripted grasp of ugt/sim/scripted_grasp.py (6 cm box,
r 3 cm cylinder) on the CPU, the deepest hand-object contact of each control step (MuJoCo's soft contacts let
bodies overlap under load) while the object is lifted. The importers' wall-thickness floor
(``ProcessParams.min_thickness``, ugt/assets/process.py) rests on this figure: a sheet thinner than what the
fingers sink into is pierced.

    python tools/hold_penetration.py --out docs/results/logs/hold_penetration_cpu.log
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--lifted", type=float, default=0.02, help="object height above its start that counts as held [m]")
    ap.add_argument("--out", type=Path, required=True, help="the text log to write")
    a = ap.parse_args()
    import mujoco
    import warp as wp

    from ugt.sim.scripted_grasp import ScriptedGrasp, scripted_scene, scripted_start  # the scene test's grasp

    from cpu_log import CpuLog

    wp.config.quiet = True
    scene = scripted_scene()
    mm, d = scene.solver.mj_model, scene.solver.mjw_data
    names = [mujoco.mj_id2name(mm, mujoco.mjtObj.mjOBJ_GEOM, g) or "" for g in range(mm.ngeom)]
    is_obj = np.array(["object" in n for n in names])
    is_hand = np.array(["shadow_hand" in n for n in names])
    params, top = scripted_start(scene)
    grasp = ScriptedGrasp(scene, params, top)
    z0 = scene.object_pose()[:, 2].copy()
    W = scene.num_worlds
    deepest, held = [], []
    for t in range(200):
        scene.step(grasp.actions(t))
        n = int(d.nacon.numpy()[0])
        dist, geom, world = d.contact.dist.numpy()[:n], d.contact.geom.numpy()[:n], d.contact.worldid.numpy()[:n]
        hand_obj = (is_obj[geom[:, 0]] & is_hand[geom[:, 1]]) | (is_hand[geom[:, 0]] & is_obj[geom[:, 1]])
        deepest.append([-dist[hand_obj & (world == w)].min(initial=0.0) for w in range(W)])
        held.append(scene.object_pose()[:, 2] - z0 > a.lifted)
    deep, held = np.array(deepest) * 1e3, np.array(held)
    log = CpuLog(f"python tools/hold_penetration.py --lifted {a.lifted}; per world [box, cylinder]: the deepest "
                 "hand-object contact [mm] of each control step while the object is more than "
                 f"{a.lifted * 100:g} cm above its start")
    for w, name in enumerate(("box", "cylinder")):
        x = deep[held[:, w], w]
        log.add(f"{name}: {int(held[:, w].sum())} held steps; deepest contact median {np.median(x):.2f} mm, "
                f"p90 {np.percentile(x, 90):.2f} mm, max {x.max():.2f} mm")
    log.write(a.out)


if __name__ == "__main__":
    main()

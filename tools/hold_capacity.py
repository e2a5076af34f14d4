"""How much the hand can hold, on the CPU: the scripted grasp of ugt/sim/scripted_grasp.py (6 cm box, r 3 cm cylinder,
108 g and 113 g) lifts its object to the goal, then a downward pull on the object ramps up 0 -> 30 N over
300 steps (5 s) while the hand keeps its grasp. The pull at which the object drops 2 cm below its held height,
plus its own weight, is the hold capacity. It separates "the physics cannot hold a heavy object" (friction,
finger strength, soft contacts) from "the policy has not learnt to grasp it" (issue 4's teachers).

    python tools/hold_capacity.py --out docs/results/logs/hold_capacity_cpu.log
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def hold_capacity(scene_kw: dict, pull_max: float = 30.0, ramp: int = 300) -> dict:
    from ugt.sim.scripted_grasp import ScriptedGrasp, scripted_scene, scripted_start  # the scene test's grasp

    from ugt.sim.scene import SceneConfig

    scene = scripted_scene(SceneConfig(**scene_kw))
    params, top = scripted_start(scene)
    grasp = ScriptedGrasp(scene, params, top)
    for t in range(160):  # grasp, lift, and hold at the goal
        scene.step(grasp.actions(t))
    held = scene.object_pose()[:, 2].copy()
    mass = np.array([0.06 ** 3, np.pi * 0.03 ** 2 * 0.08]) * scene.cfg.object_density
    ob = scene.obj_body.numpy()
    drop: list[float | None] = [None, None]
    for i in range(ramp):
        pull = pull_max * i / ramp
        scene.apply_actions(grasp.actions(160 + i))
        for st in (scene.state_0, scene.state_1):  # the substeps swap states: the pull goes into both
            bf = st.body_f.numpy()
            for w in range(2):
                bf[ob[w]] = [0, 0, -pull if drop[w] is None else 0.0, 0, 0, 0]
            st.body_f.assign(bf)
        scene.step()
        z = scene.object_pose()[:, 2]
        for w in range(2):
            if drop[w] is None and z[w] < held[w] - 0.02:
                drop[w] = pull
    return {"held_z": [round(float(z), 3) for z in held], "mass_kg": [round(float(m), 3) for m in mass],
            "drop_pull_n": drop,
            "capacity_kg": [None if d is None else round(float(d / 9.81 + m), 3) for d, m in zip(drop, mass)]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True, help="the text log to write")
    a = ap.parse_args()
    import warp as wp

    from cpu_log import CpuLog

    wp.config.quiet = True
    log = CpuLog("python tools/hold_capacity.py; objects [box 6 cm, cylinder r 3 cm x 8 cm]; a null pull means the "
                 "object did not drop below 30 N (or, with held_z near 0.63, the scripted grasp never lifted it)")
    for label, kw in (("default scene (friction 1)", {}), ("friction 2", {"friction": 2.0}),
                      ("density 1500 (3x the mass: the grasp, tuned on the light objects, must acquire it)",
                       {"object_density": 1500.0}),
                      ("density 40 (9 g: the weight of the lease's bottle and L-shape, which no teacher lifted)",
                       {"object_density": 40.0})):
        r = hold_capacity(kw)
        log.add(f"{label}: {r}")
    log.write(a.out)


if __name__ == "__main__":
    main()

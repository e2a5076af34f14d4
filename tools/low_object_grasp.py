"""Can the hand lift a low object off the table at all? The scripted top-down grasp of tests/test_scene.py (palm
above the object, fingers closed, lift to the goal) over a grid of its parameters, one parameter set per world,
on a 2 x 7 cm cylinder lying on its side (the bottle_000 teacher's object, 8 g, lies so in every settled pose)
and a 5.2 x 4.7 x 1.3 cm plate lying flat (the L-shape's size and height). Both teachers are at 0% after 497
iterations (docs/results/teachers.json): this separates "no grasp of this hand lifts it" from "the teacher has
not found one".

    python tools/low_object_grasp.py --out docs/results/logs/low_object_grasp_cpu.log
"""

from __future__ import annotations

import argparse
import itertools
import sys
from pathlib import Path

import numpy as np

S45 = float(np.sin(np.pi / 4))
CASES = {  # name: (asset factory args, pose [7] on the table top at 0.6, object height)
    "cylinder r 1 cm x 7 cm lying along y": ("cylinder", (0.01, 0.07), [0, 0, 0.61, S45, 0, 0, S45], 0.02),
    "cylinder r 1 cm x 7 cm lying along x": ("cylinder", (0.01, 0.07), [0, 0, 0.61, 0, S45, 0, S45], 0.02),
    "plate 5.2 x 4.7 x 1.3 cm lying flat": ("box", ((0.052, 0.047, 0.013),), [0, 0, 0.6065, 0, 0, 0, 1], 0.013),
}
# closed finger angles J2, J1 and thumb THJ3 [rad]; palm offset dy and height dz above the object's top [m]
GRID = dict(J2=[0.9, 1.2, 1.5], J1=[0.6, 1.0, 1.4], THJ3=[0.6, 1.0, 1.3], dy=[0.06, 0.075, 0.09, 0.1, 0.12],
            dz=[-0.02, -0.01, 0.0, 0.01, 0.02])


def try_grasps(kind: str, args: tuple, pose, height: float, steps: int = 200) -> dict:
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
    from test_scene import GOAL, _scripted_actions  # the scene test's scripted grasp

    from ugt.sim.scene import ObjectAsset, SceneConfig, build_scene

    obj = getattr(ObjectAsset, kind)(*args, id=kind)
    keys = list(GRID)
    params = [dict(zip(keys, v), THJ4=1.0, THJ1=0.3, THJ0=0.0) for v in itertools.product(*GRID.values())]
    W = len(params)
    scene = build_scene([obj], [0] * W, SceneConfig(), device="cpu")
    scene.reset_worlds(object_poses=np.repeat(np.asarray(pose, np.float32)[None], W, 0))
    z0 = scene.object_pose()[:, 2].copy()
    top = z0 + height / 2
    q0 = scene.hand_start_q[3:7]
    lift, held = np.zeros(W), np.zeros(W, bool)
    for t in range(steps):
        scene.step(_scripted_actions(scene, t, params, top, q0))
        z = scene.object_pose()[:, 2]
        lift = np.maximum(lift, z - z0)
    held = np.linalg.norm(scene.object_pose()[:, :3] - GOAL, axis=1) < 0.05  # at the goal on the last step
    best = int(np.argmax(lift))
    return {"worlds": W, "lifted_5cm": int((lift > 0.05).sum()), "at_goal_at_the_end": int(held.sum()),
            "best_lift_m": round(float(lift[best]), 3), "flagged": int((scene.flags.numpy() != 0).sum()),
            "best": {k: params[best][k] for k in keys},
            "at_goal": [{k: p[k] for k in keys} for p, h in zip(params, held) if h][:5]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True, help="the text log to write")
    a = ap.parse_args()
    import warp as wp

    from cpu_log import CpuLog

    wp.config.quiet = True
    log = CpuLog(f"python tools/low_object_grasp.py; grid {GRID}; {200} steps (lift from step 80, 0.3 m/s)")
    for name, (kind, args, pose, height) in CASES.items():
        r = try_grasps(kind, args, pose, height)
        log.add(f"{name}: {r['worlds']} grasps, {r['lifted_5cm']} lift it 5 cm, {r['at_goal_at_the_end']} hold it "
                f"at the goal at the end; highest lift {r['best_lift_m']} m with {r['best']}; guard-flagged "
                f"{r['flagged']}; at the goal with e.g. {r['at_goal'][:3]}")
    log.write(a.out)


if __name__ == "__main__":
    main()

"""Can the hand lift a low object off the table at all? The scripted top-down grasp of ugt/sim/scripted_grasp.py (palm
above the object, fingers closed, lift to the goal) over a grid of its parameters, one parameter set per world,
on a 2 x 7 cm cylinder lying on its side (the bottle_000 teacher's object, 8 g, lies so in every settled pose)
and a 5.2 x 4.7 x 1.3 cm plate lying flat (the L-shape's size and height). Both teachers are at 0% after 497
iterations (docs/results/teachers.json): this separates "no grasp of this hand lifts it" from "the teacher has
not found one".

    python tools/low_object_grasp.py --out docs/results/logs/low_object_grasp_cpu.log

``--densities`` repeats the chosen cases at other object densities [kg/m^3] (the scene's default is 500): does
a light object (the bottle and the L-shape weigh 8 g) slip out of a grip that holds a heavier one of the same
shape? ``--cases`` picks cases by a word of their name and ``--dy`` narrows the palm-offset axis of the grid.

    python tools/low_object_grasp.py --cases "along y" plate --dy 0.12 --densities 50 500 5000 \
        --out docs/results/logs/low_object_grasp_density_cpu.log

``--library DIR --objects ID ...`` grasps library objects instead, each in its first stored eval pose moved to
the table centre (its mass and pieces as the teachers see them), with the palm above the top of its posed cloud:

    python tools/low_object_grasp.py --library .devdata/slim/lib64 --objects convex_hull_000 \
        --out docs/results/logs/low_object_grasp_library_cpu.log

``--finger-force-scale X ...`` repeats each case with the finger drives' force limits (the MJCF forcerange)
times X: is a heavy object's slip a grip-strength limit?

    python tools/low_object_grasp.py --library LIB --objects box_000 --finger-force-scale 2 3 \
        --out docs/results/logs/finger_force_grasp_cpu.log

``--solver ITER/LS ...`` repeats each case under those solver caps (``scene.iterations`` / ``ls_iterations``):
does a grasp that holds under MuJoCo's 100 / 50 still hold under the scene's 6 / 3?

    python tools/low_object_grasp.py --library LIB --objects convex_hull_000 --finger-force-scale 2 --solver 100/50 6/3 \
        --out docs/results/logs/solver_cap_hull_grasp_cpu.log

``--narrow-along x|y`` turns each library object about z first, so that its narrowest horizontal extent lies
along that axis (the scripted grasp cannot turn the hand to the object; a teacher can), and ``--thj4`` adds
the thumb's abduction to the grid:

    python tools/low_object_grasp.py --library .devdata/slim/lib64 --objects convex_hull_000 --narrow-along y \
        --out docs/results/logs/low_object_grasp_narrow_y_cpu.log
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


def primitive(kind: str, args: tuple):
    from ugt.sim.scene import ObjectAsset

    return getattr(ObjectAsset, kind)(*args, id=kind)


def library_case(library: Path, oid: str, narrow_along: str | None = None):
    """(asset, pose [7], top of the posed cloud above its centre [m]) of a library object's first eval pose,
    moved to x = y = 0 (the scripted grasp aims at the table centre). ``narrow_along`` "x" or "y" also turns it
    about z so that its narrowest horizontal extent lies along that axis: the scripted grasp cannot turn the
    hand, a teacher can."""
    from ugt.sim.env import objects_from_library
    from ugt.sim.scripted_grasp import cloud_top, narrowest_direction, quat_mul

    (o,) = objects_from_library(library, [oid], "eval")
    pose = np.asarray(o.poses[0], np.float64).copy()
    pose[:2] = 0.0
    if narrow_along:
        _, angle = narrowest_direction(pose, o.cloud)
        yaw = (0.0 if narrow_along == "x" else np.pi / 2) - angle
        pose[3:] = quat_mul(np.array([0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2)]), pose[3:])
    return o.asset, pose.tolist(), float(cloud_top(pose, o.cloud)[0] - pose[2])


def try_grasps(obj, pose, top_above_centre: float, steps: int = 200, density: float | None = None,
               grid: dict | None = None, finger_force_scale: float = 1.0, solver: tuple | None = None) -> dict:
    from ugt.sim.env import EnvConfig
    from ugt.sim.scripted_grasp import FIXED, PARAM_GRID, ScriptedGrasp  # the scene test's scripted grasp

    from ugt.sim.scene import SceneConfig, build_scene

    grid = grid or PARAM_GRID
    keys = list(grid)
    params = [{**FIXED, **dict(zip(keys, v))} for v in itertools.product(*grid.values())]  # the grid's win
    W = len(params)
    cfg = SceneConfig(finger_force_scale=finger_force_scale, **({} if density is None else {"object_density": density}),
                      **({} if solver is None else {"iterations": solver[0], "ls_iterations": solver[1]}))
    scene = build_scene([obj], [0] * W, cfg, device="cpu")
    scene.reset_worlds(object_poses=np.repeat(np.asarray(pose, np.float32)[None], W, 0))
    z0 = scene.object_pose()[:, 2].copy()
    top = z0 + top_above_centre
    grasp = ScriptedGrasp(scene, params, top)
    lift, held = np.zeros(W), np.zeros(W, bool)
    for t in range(steps):
        scene.step(grasp.actions(t))
        z = scene.object_pose()[:, 2]
        lift = np.maximum(lift, z - z0)
    goal = np.asarray(EnvConfig().goal)
    held = np.linalg.norm(scene.object_pose()[:, :3] - goal, axis=1) < 0.05  # at the goal on the last step
    best = int(np.argmax(lift))
    mass_g = round(float(scene.model.body_mass.numpy()[scene.obj_body.numpy()[0]]) * 1e3, 2)
    return {"mass_g": mass_g, "worlds": W, "lifted_5cm": int((lift > 0.05).sum()),
            "at_goal_at_the_end": int(held.sum()),
            "best_lift_m": round(float(lift[best]), 3), "flagged": int((scene.flags.numpy() != 0).sum()),
            "best": {k: params[best][k] for k in keys},
            "at_goal": [{k: p[k] for k in keys} for p, h in zip(params, held) if h][:5]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True, help="the text log to write")
    ap.add_argument("--cases", nargs="+", metavar="WORD", help="only the cases whose name holds one of these words")
    ap.add_argument("--densities", nargs="+", type=float, metavar="KG_M3",
                    help="object densities to repeat each case at (default: the scene's 500)")
    ap.add_argument("--dy", nargs="+", type=float, metavar="M", help="palm offsets dy to try (default: the grid's)")
    ap.add_argument("--library", type=Path, help="an object library with poses (`ugt poses`), for --objects")
    ap.add_argument("--objects", nargs="+", metavar="ID", help="library objects to grasp instead of the cases")
    ap.add_argument("--narrow-along", choices=("x", "y"),
                    help="with --objects: turn each object about z, its narrowest horizontal extent along x or y")
    ap.add_argument("--thj4", nargs="+", type=float, metavar="RAD",
                    help="thumb abductions THJ4 to try (default: the fixed 1.0)")
    ap.add_argument("--finger-force-scale", nargs="+", type=float, metavar="X", default=[1.0],
                    help="repeat each case with the finger drives' MJCF force limits times X (scene.finger_force_scale)")
    ap.add_argument("--solver", nargs="+", metavar="ITER/LS", default=[None],
                    help="repeat each case under these solver caps, e.g. 6/3 100/50 (scene.iterations / ls_iterations; "
                         "default: the scene's)")
    a = ap.parse_args()
    bad = f"--solver takes ITER/LS pairs of positive integers such as 6/3 or 100/50, got {' '.join(map(str, a.solver))}"
    try:
        a.solver = [None if v is None else tuple(int(x) for x in v.split("/")) for v in a.solver]
    except ValueError:
        ap.error(bad)
    if any(v is not None and (len(v) != 2 or min(v) < 1) for v in a.solver):
        ap.error(bad)
    if a.narrow_along and not a.objects:
        ap.error("--narrow-along turns library objects: pass it with --library and --objects")
    if bool(a.library) != bool(a.objects):
        ap.error("--library and --objects go together: pass both, or neither for the built-in cases")
    if a.objects and a.densities:
        ap.error("--densities applies to the built-in cases: a library object has its own mass (library.json)")
    if a.objects:
        cases = {oid: oid for oid in a.objects}
    else:
        cases = {n: c for n, c in CASES.items() if not a.cases or any(w in n for w in a.cases)}
        if not cases:
            ap.error(f"--cases {' '.join(a.cases)} names none of: {'; '.join(CASES)}")
    if any(d <= 0 for d in a.densities or []):
        ap.error("--densities must be positive [kg/m^3]")
    if any(x <= 0 for x in a.finger_force_scale):
        ap.error("--finger-force-scale must be positive (1 = the MJCF's force limits)")
    from ugt.sim.scripted_grasp import PARAM_GRID

    grid = dict(PARAM_GRID, **({"dy": a.dy} if a.dy else {}), **({"THJ4": a.thj4} if a.thj4 else {}))
    import warp as wp

    from cpu_log import CpuLog

    wp.config.quiet = True
    log = CpuLog(f"python tools/low_object_grasp.py {' '.join(sys.argv[1:])}; grid {grid}; {200} steps "
                 "(lift from step 80, 0.3 m/s)")
    for (name, case), density, force, solver in itertools.product(cases.items(), a.densities or [None],
                                                                  a.finger_force_scale, a.solver):
        if a.objects:
            obj, pose, top = library_case(a.library, case, a.narrow_along)
        else:
            kind, args, pose, height = case
            obj, top = primitive(kind, args), height / 2
        r = try_grasps(obj, pose, top, density=density, grid=grid, finger_force_scale=force, solver=solver)
        at = ("" if density is None else f" at {density:g} kg/m^3") + ("" if force == 1 else f" with finger force x{force:g}") \
            + ("" if solver is None else f" under solver {solver[0]}/{solver[1]}")
        log.add(f"{name}{at}: {r['mass_g']} g, {r['worlds']} grasps, {r['lifted_5cm']} lift it 5 cm, "
                f"{r['at_goal_at_the_end']} hold it at the goal at the end; highest lift {r['best_lift_m']} m with "
                f"{r['best']}; guard-flagged {r['flagged']}; at the goal with e.g. {r['at_goal'][:3]}")
    log.write(a.out)


if __name__ == "__main__":
    main()

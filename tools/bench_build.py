"""Host time to build the models that every stage builds: the pose drop scene and the grasp env.

    python tools/bench_build.py --library runs/default/library --out docs/results/bench_build_cpu.json

Drop scene (``ugt poses``): 8 objects (6 one-piece primitives, a 16-piece mug and bowl) x W worlds,
built the current way (one template world per object, ``ModelBuilder.replicate``) and the earlier way
(every world's shapes added one by one) in the same run, each with its SolverMuJoCo set-up. Grasp env: ``GraspEnv`` with one box in W
worlds, with the cumulative seconds of its three big parts from cProfile (Newton's ``replicate``, which
merges SolverMuJoCo's custom attributes copy by copy; ``finalize``; the ``SolverMuJoCo`` set-up).
``--compare-hand LABEL=hand.xml`` builds the same env again with another hand MJCF in the same run (e.g. one
written by an earlier commit), so that a change to the hand is timed as a ratio on one machine.
All of it is host work: the numbers are the same order on a GPU machine's CPU.
"""

from __future__ import annotations

import argparse
import cProfile
import json
import os
import pstats
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from provenance import cpu_model, git_commit  # tools/provenance.py (the script's folder is on sys.path)
from ugt import stack_versions

DROP_IDS = ["box_000", "cylinder_000", "sphere_000", "capsule_000", "cone_000", "ellipsoid_000", "mug_000",
            "bowl_000"]


def per_world_drop_builder(objects, world_object):
    """The drop scene as ugt.sim.poses built it before: every world's table, body and hulls added in turn."""
    import newton
    import warp as wp

    from ugt.sim.poses import TABLE_HALF

    builder = newton.ModelBuilder()
    table_cfg = newton.ModelBuilder.ShapeConfig(mu=1.0)
    obj_cfg = newton.ModelBuilder.ShapeConfig(density=500.0, mu=1.0)
    meshes = [[newton.Mesh(v.astype(np.float32), f.astype(np.int32).ravel()) for v, f in o.pieces] for o in objects]
    for k in world_object:
        builder.begin_world()
        builder.add_shape_box(-1, xform=wp.transform((0.0, 0.0, TABLE_HALF[2]), wp.quat_identity()),
                              hx=TABLE_HALF[0], hy=TABLE_HALF[1], hz=TABLE_HALF[2], cfg=table_cfg)
        body = builder.add_body(xform=wp.transform((0.0, 0.0, 1.0), wp.quat_identity()))
        for mesh in meshes[k]:
            builder.add_shape_convex_hull(body, mesh=mesh, cfg=obj_cfg)
        builder.end_world()
    model = builder.finalize(device="cpu")
    pieces = max(len(o.pieces) for o in objects)  # the solver as _DropScene sets it up, so both times match
    return newton.solvers.SolverMuJoCo(model, integrator="implicitfast", cone="elliptic", enable_multiccd=True,
                                       njmax=64 + 16 * pieces, nconmax=32 + 8 * pieces)


def env_build(objects, worlds: int, hand: str | None) -> dict:
    """Seconds to build the grasp env over ``worlds`` copies, with cProfile's cumulative time of its big parts."""
    from ugt.sim.env import EnvConfig, GraspEnv
    from ugt.sim.scene import SceneConfig

    prof = cProfile.Profile()
    t0 = time.perf_counter()
    prof.enable()
    env = GraspEnv(objects, [0] * worlds, EnvConfig(device="cpu", scene=SceneConfig(hand_path=hand)))
    prof.disable()
    env_s = time.perf_counter() - t0
    tendons = int(env.scene.solver.mjw_model.ntendon)
    del env
    parts = {"replicate": "replicate", "finalize": "finalize", "solver_mujoco_init": "__init__"}
    found = {}
    for (file, _, func), (_, _, _, cum, _) in pstats.Stats(prof).stats.items():
        for key, name in parts.items():
            want = "solver_mujoco.py" if key == "solver_mujoco_init" else "builder.py"
            if func == name and file.endswith(want):
                found[key] = round(max(found.get(key, 0.0), cum), 4)  # 2 worlds replicate in ms
    return {"build_s": round(env_s, 2), "tendons_per_world": tendons, "cprofile_cumulative_s": found}


def compare_env_builds(objects, worlds: int, hands: dict[str, str], repeats: int) -> dict:
    """The env built with the current hand and with each of ``hands`` (label -> hand.xml), ``repeats`` rounds
    interleaved so that a drift of the machine's speed hits every hand alike; the fastest build of each is kept."""
    builds = {None: [], **{label: [] for label in hands}}
    for _ in range(repeats):
        for label in builds:
            builds[label].append(env_build(objects, worlds, hands.get(label)))
    best = {label: min(runs, key=lambda r: r["build_s"]) for label, runs in builds.items()}
    out = {"worlds": worlds, "objects": len(objects), "repeats": repeats, **best[None]}
    for label in hands:
        out[f"hand_{label}"] = {"hand": hands[label], **best[label],
                                "build_ratio": round(best[label]["build_s"] / best[None]["build_s"], 3)}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--library", type=Path, required=True, help="a built library (default preset)")
    ap.add_argument("--drop-worlds", type=int, default=800)
    ap.add_argument("--env-worlds", type=int, default=4096)
    ap.add_argument("--compare-hand", action="append", default=[], metavar="LABEL=HAND_XML",
                    help="also build the grasp env with this hand MJCF (repeatable)")
    ap.add_argument("--repeats", type=int, default=1, help="env builds per hand (the fastest is kept)")
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    hands = {}
    for item in a.compare_hand:
        label, sep, path = item.partition("=")
        if not sep or not Path(path).is_file():
            ap.error(f"--compare-hand {item!r}: give LABEL=PATH to an existing hand.xml (`ugt assets hand --out DIR`)")
        hands[label] = path

    from ugt.sim.env import EnvConfig, GraspEnv, objects_from_library
    from ugt.sim.poses import PosesConfig, _DropScene, load_pose_objects

    objs = load_pose_objects(a.library, DROP_IDS)
    wo = np.repeat(np.arange(len(objs)), a.drop_worlds // len(objs))
    _DropScene(objs, wo[:len(objs)], PosesConfig(device="cpu"), "cpu")  # imports and kernel loads, untimed
    t0 = time.perf_counter()
    _DropScene(objs, wo, PosesConfig(device="cpu"), "cpu")
    replicate_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    per_world_drop_builder(objs, wo)
    per_world_s = time.perf_counter() - t0

    box = objects_from_library(a.library, ["box_000"], "train")
    GraspEnv(box, [0] * 2, EnvConfig(device="cpu"))  # warm-up
    grasp_env = compare_env_builds(box, a.env_worlds, hands, a.repeats)
    res = {
        "benchmark": "host time to build the drop scene (ugt poses) and the grasp env",
        "card": f"cpu: {cpu_model()}, {os.cpu_count()} cores", "date": datetime.now(timezone.utc).isoformat(
            timespec="seconds"), "commit": git_commit(short=True),
            "versions": stack_versions(),
        "drop_scene": {"objects": DROP_IDS, "worlds": len(wo), "replicate_s": round(replicate_s, 2),
                       "per_world_s": round(per_world_s, 2), "speedup": round(per_world_s / replicate_s, 2),
                       "note": "both: builder, finalize and the SolverMuJoCo set-up"},
        "grasp_env": grasp_env,
    }
    print(json.dumps(res, indent=1))
    if a.out:
        from ugt.io import atomic_write_text

        a.out.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(a.out, json.dumps(res, indent=1) + "\n")


if __name__ == "__main__":
    main()

"""What a trained teacher does with its object over one episode, world by world: how many steps the object is
at the goal, the first and last of them, its height and the wrist's upward action a_z at a few steps, the
highest point and the distance to the goal at the end. The success flag is sticky (the paper's and ours), so a
teacher that only passes its object through the goal scores as one that holds it there; this tells them apart
(session 21: the box teacher at 100% carried the box 4-10 cm above the goal and then, wrist down at a_z near
-1, back onto the table by step 33).

    python tools/trace_teacher.py --library .devdata/slim/lib64 --teachers .devdata/teachers21 \\
        --objects box_000 bowl_000 --worlds 4 --out docs/results/logs/trace_teacher_lease21_cpu.log
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

HEIGHT_STEPS = (0, 10, 20, 30, 40, 80)


def freeze_time(actor, at: int):
    """The actor with its observation's time group (29-d: the step and its sin/cos embedding) held at step
    ``at``'s values from that step on: does a teacher that lets go late in the episode act on the clock?"""
    from ugt.kernels.observations import TEACHER_LAYOUT

    a, n = TEACHER_LAYOUT["time"]
    state = {"step": 0, "frozen": None}

    def act(td):
        if state["step"] == at:
            state["frozen"] = td["policy"][:, a:a + n].clone()
        if state["frozen"] is not None:
            obs = td["policy"].clone()
            obs[:, a:a + n] = state["frozen"]
            td = td.clone(recurse=False)
            td["policy"] = obs
        state["step"] += 1
        return actor(td)

    return act


def trace(folder: Path, obj, worlds: int, device: str, steps=HEIGHT_STEPS, freeze_at: int | None = None) -> list[dict]:
    """One episode per world from the EnvObject's first ``worlds`` poses (cycled), the teacher's mean action;
    the object's height and a_z reported at ``steps`` (those inside the episode) and after the last step.
    ``freeze_at``: the teacher sees the time observation of that step from then on (``freeze_time``)."""
    from ugt.sim.env import pose_env
    from ugt.teachers.rollout import run_batch
    from ugt.teachers.train import load_policy

    actor, cfg, ck = load_policy(folder, device)
    if freeze_at is not None:
        actor = freeze_time(actor, freeze_at)
    env_cfg = cfg.env.model_copy(update={"device": device})
    env = pose_env([obj], [0] * worlds, env_cfg)
    poses = [w % len(obj.poses) for w in range(worlds)]
    env.reset_to(poses)
    r = run_batch(env, [(slice(0, worlds), actor)], env_cfg.episode_length, record=True)
    pos = r["arrays"]["object_pose"][:, :, :3].cpu().numpy()  # [T, W, 3], the state each action is taken in
    end = env.object_pose_t()[:, :3].cpu().numpy()  # after the last action
    hit, T = r["hit"].cpu().numpy(), env_cfg.episode_length
    a_z = r["arrays"]["action"][:, :, 2].cpu().numpy()  # [T, W], the wrist-force z action applied
    goal = np.asarray(env_cfg.goal, np.float64)
    rows = []
    for w in range(worlds):
        at = np.flatnonzero(hit[:, w])
        z = pos[:, w, 2]
        rows.append({"object": folder.name, "checkpoint": ck.name, "world": w, "pose": poses[w],
                     "success": bool(r["success"][w]), "held": bool(r["held"][w]),
                     "steps_at_goal": int(len(at)), "first": int(at[0]) if len(at) else None,
                     "last": int(at[-1]) if len(at) else None,
                     "z": {t: round(float(z[t]), 3) for t in steps if t < T} | {T: round(float(end[w, 2]), 3)},
                     "a_z": {t: round(float(a_z[t, w]), 2) for t in steps if t < T},
                     "highest_z": round(float(z.max()), 3), "highest_at": int(z.argmax()),
                     "end_distance_m": round(float(np.linalg.norm(end[w] - goal)), 3)})
    return rows


def line(r: dict) -> str:
    zs = " ".join(f"{t}:{v:.3f}" for t, v in r["z"].items())
    az = " ".join(f"{t}:{v:+.2f}" for t, v in r["a_z"].items())
    return (f"{r['object']} ({r['checkpoint']}) world {r['world']} (eval pose {r['pose']}): success {r['success']}, "
            f"held {r['held']}; {r['steps_at_goal']} steps at the goal (first {r['first']}, last {r['last']}); "
            f"object z by step {zs}; a_z by step {az}; highest {r['highest_z']:.3f} at step {r['highest_at']}; "
            f"{r['end_distance_m']:.3f} m from the goal at the end")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--library", type=Path, required=True, help="object library with eval poses")
    p.add_argument("--teachers", type=Path, required=True, help="the --out folder of `ugt teach` (one folder per object)")
    p.add_argument("--objects", nargs="+", required=True, help="teacher (object) ids")
    p.add_argument("--worlds", type=int, default=4, help="episodes per object, one per world (default 4)")
    p.add_argument("--steps", type=int, nargs="+", default=list(HEIGHT_STEPS),
                   help=f"the steps at which to report the object's height and a_z (default {' '.join(map(str, HEIGHT_STEPS))})")
    p.add_argument("--freeze-time", type=int, default=None, metavar="STEP",
                   help="from this step on, the teacher sees this step's time observation (default: the true clock)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--out", type=Path, default=None, help="also write the lines to this file")
    a = p.parse_args(argv)
    if a.freeze_time is not None and a.freeze_time < 0:
        p.error(f"--freeze-time must be 0 or more, got {a.freeze_time}")
    if a.worlds < 1:
        p.error(f"--worlds must be at least 1, got {a.worlds}")
    if min(a.steps) < 0:
        p.error(f"--steps must be 0 or more, got {min(a.steps)}")
    missing = [o for o in a.objects if not (a.teachers / o).is_dir()]
    if missing:
        p.error(f"no teacher folder for {', '.join(missing)} in {a.teachers}; pass the --out of `ugt teach`")
    from ugt import UgtError
    from ugt.sim.env import objects_from_library

    out = []
    try:
        for oid in a.objects:
            obj = objects_from_library(a.library, [oid], "eval")[0]
            for r in trace(a.teachers / oid, obj, a.worlds, a.device, sorted(set(a.steps)), a.freeze_time):
                out.append(line(r))
                print(out[-1], flush=True)
    except UgtError as e:
        print(f"trace_teacher: error: {e}", file=sys.stderr)
        return 2
    from cpu_log import CpuLog

    CpuLog.save(a.out, "trace_teacher", argv, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())

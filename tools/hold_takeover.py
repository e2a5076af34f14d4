"""Would a teacher that does not hold its object at the goal earn more if it did? Each eval pose runs in two
worlds: one follows the teacher all episode; in the other, from the first step its object is at the goal (or
``--at-lift`` metres up), a hold takes over: the teacher's finger actions of that step kept, the palm driven so
that the object goes to the goal, its orientation kept (the scripted grasp's gains); ``--take palm|fingers``
lets the hold drive only one of the two, the teacher the other. Per world: steps at the goal, held at the end,
the env's reward summed and discounted with the teacher's gamma from step 0 and from the switch step.

If the hold earns more, the teacher's way is a policy PPO has not left, not one the reward prefers (session 21's
box teacher, 100% success by the sticky flag, carries the box past the goal and back down to the table;
tools/trace_teacher.py).

    python tools/hold_takeover.py --library .devdata/slim/lib64 --teachers .devdata/teachers21 --object box_000 \\
        --out docs/results/logs/hold_takeover_box_cpu.log
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

HOLD_CAP = 1.0  # |wrist-force action| of the hold; the box teacher reaches the goal at about 3 m/s: brake hard

TAKES = ("both", "palm", "fingers")


def run(folder: Path, obj, poses: int, device: str, at_lift: float | None = None, take: str = "both") -> list[dict]:
    """``at_lift``: the hold takes over once the object's centre has risen this far [m] instead of at the goal
    (is there room to brake?). ``take``: what the hold drives, the palm and the fingers, or one of them with the
    teacher's actions on the other (which of the two lets the object go?)."""
    if take not in TAKES:
        raise ValueError(f"take must be one of {TAKES}, got {take!r}")
    import torch
    from tensordict import TensorDict

    from ugt.sim.env import pose_env
    from ugt.sim.episodes import GuardedEpisodes
    from ugt.sim.scripted_grasp import POS_GAIN, ROT_GAIN, rotation_error
    from ugt.teachers.train import load_policy

    actor, cfg, ck = load_policy(folder, device)
    env_cfg = cfg.env.model_copy(update={"device": device})
    P = min(poses, len(obj.poses))
    W = 2 * P  # worlds 0..P-1 follow the teacher, P..2P-1 switch to the hold
    env = pose_env([obj], [0] * W, env_cfg)
    env.reset_to([w % P for w in range(W)])
    T, thr, gamma = env_cfg.episode_length, float(env_cfg.reward.success_threshold), float(cfg.ppo.gamma)
    goal = np.asarray(env_cfg.goal, np.float64)
    switch = np.full(W, -1)
    grip = np.zeros((W, 18), np.float32)
    q_hold = np.zeros((W, 4))
    rewards, at_goal = np.zeros((T, W)), np.zeros((T, W), bool)
    terms = np.zeros((T, W, len(env.term_names)))  # each reward term per step, ungated (kernels/rewards.py)
    sc = env.scene
    z0 = sc.object_pose()[:, 2].astype(np.float64)
    batch = GuardedEpisodes(env)  # held at the end as teach eval counts it: guard-reset worlds are not held
    with torch.inference_mode():
        for t in range(T):
            a = actor(TensorDict({"policy": env.obs_t}, batch_size=[W], device=env.torch_device)).cpu().numpy()
            a = np.clip(a, -1.0, 1.0)
            O, palm = sc.object_pose().astype(np.float64), sc.palm_pose().astype(np.float64)
            if at_lift is None:
                near = np.linalg.norm(O[:, :3] - goal, axis=1) < thr
            else:
                near = O[:, 2] - z0 >= at_lift
            start = (np.arange(W) >= P) & (switch < 0) & near
            switch[start], grip[start], q_hold[start] = t, a[start, 6:], palm[start, 3:]
            h = switch >= 0
            if h.any() and take in ("both", "palm"):
                a[h, :3] = np.clip(POS_GAIN * (goal - O[h, :3]), -HOLD_CAP, HOLD_CAP)
                a[h, 3:6] = np.clip(ROT_GAIN * rotation_error(q_hold[h], palm[h, 3:]), -1.0, 1.0)
            if h.any() and take in ("both", "fingers"):
                a[h, 6:] = grip[h]
            _, rew, _, _ = batch.step(torch.as_tensor(a, dtype=torch.float32, device=env.torch_device))
            rewards[t], terms[t] = rew.cpu().numpy(), env.terms_t.cpu().numpy()
            at_goal[t] = np.linalg.norm(sc.object_pose()[:, :3] - goal, axis=1) < thr  # after the step
    held = batch.held().cpu().numpy()
    disc = gamma ** np.arange(T)
    rows = []
    for w in range(W):
        s = int(switch[w]) if switch[w] >= 0 else (int(switch[w + P]) if w < P else -1)
        from_s = float((rewards[s:, w] * disc[:T - s]).sum()) if s >= 0 else None
        rows.append({"world": w, "pose": w % P, "policy": "teacher" if w < P else hold_name(at_lift, take),
                     "switch_step": s, "steps_at_goal": int(at_goal[:, w].sum()), "held": bool(held[w]),
                     "reward_sum": round(float(rewards[:, w].sum()), 2),
                     "return_from_0": round(float((rewards[:, w] * disc).sum()), 2),
                     "return_from_switch": None if from_s is None else round(from_s, 2),
                     # from the switch step on (the whole episode where there is none): each term's mean a step
                     "terms_after_switch": {n: round(float(terms[max(s, 0):, w, k].mean()), 3)
                                            for k, n in enumerate(env.term_names)}})
    return rows


def hold_name(at_lift: float | None, take: str) -> str:
    where = "the goal" if at_lift is None else f"{at_lift} m up"
    return f"hold from {where}" + ("" if take == "both" else f" ({take} only)")


def line(oid: str, r: dict) -> str:
    return (f"{oid} pose {r['pose']} {r['policy']:>18s}: switch at step {r['switch_step']}, {r['steps_at_goal']} "
            f"steps at the goal, held at the end {r['held']}; reward sum {r['reward_sum']}, discounted return from "
            f"step 0 {r['return_from_0']}, from the switch step {r['return_from_switch']}; a step's terms from the "
            f"switch on: " + " ".join(f"{n} {v:+.3f}" for n, v in r["terms_after_switch"].items()))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--library", type=Path, required=True, help="object library with eval poses")
    p.add_argument("--teachers", type=Path, required=True, help="the --out folder of `ugt teach`")
    p.add_argument("--object", required=True, help="teacher (object) id")
    p.add_argument("--poses", type=int, default=4, help="eval poses, each in a teacher and a hold world (default 4)")
    p.add_argument("--at-lift", type=float, default=None, metavar="M",
                   help="start the hold once the object's centre has risen M metres (default: at the goal)")
    p.add_argument("--take", choices=TAKES, default="both",
                   help="what the hold drives: palm and fingers (default), or one of them (the teacher the other)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--out", type=Path, default=None, help="also write the lines to this file")
    a = p.parse_args(argv)
    if a.at_lift is not None and not a.at_lift > 0:
        p.error(f"--at-lift must be above 0 m, got {a.at_lift}")
    if a.poses < 1:
        p.error(f"--poses must be at least 1, got {a.poses}")
    if not (a.teachers / a.object).is_dir():
        p.error(f"no teacher folder {a.teachers / a.object}; pass the --out of `ugt teach`")
    from ugt import UgtError
    from ugt.sim.env import objects_from_library

    try:
        obj = objects_from_library(a.library, [a.object], "eval")[0]
        out = [line(a.object, r) for r in run(a.teachers / a.object, obj, a.poses, a.device, a.at_lift,
                                                       a.take)]
    except UgtError as e:
        print(f"hold_takeover: error: {e}", file=sys.stderr)
        return 2
    print("\n".join(out))
    from cpu_log import CpuLog

    CpuLog.save(a.out, "hold_takeover", argv, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())

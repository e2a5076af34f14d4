"""Does the reward pay a throwing teacher less than it would pay the hold it did not learn? Each eval pose runs in
two worlds: one follows the teacher all episode; in the other, from the first step its object is at the goal,
a hold takes over (the teacher's finger actions of that step kept, the palm driven so that the object goes to
the goal, its orientation kept; the scripted grasp's gains). Per world: steps at the goal, held at the end, the
env's reward summed and discounted with the teacher's gamma from step 0 and from the switch step.

If the hold earns more, throwing is a policy PPO has not left, not one the reward prefers (session 21's box
teacher, 100% success by the sticky flag, throws the box through the goal; tools/trace_teacher.py).

    python tools/throw_or_hold.py --library .devdata/slim/lib64 --teachers .devdata/teachers21 --object box_000 \\
        --out docs/results/logs/throw_or_hold_box_cpu.log
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

HOLD_CAP = 1.0  # |wrist-force action| of the hold; the teacher arrives at about 2 m/s, so it must brake hard


def run(folder: Path, obj, poses: int, device: str) -> list[dict]:
    import torch
    from tensordict import TensorDict

    from ugt.sim.env import pose_env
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
    sc = env.scene
    with torch.inference_mode():
        for t in range(T):
            a = actor(TensorDict({"policy": env.obs_t}, batch_size=[W], device=env.torch_device)).cpu().numpy()
            a = np.clip(a, -1.0, 1.0)
            O, palm = sc.object_pose().astype(np.float64), sc.palm_pose().astype(np.float64)
            near = np.linalg.norm(O[:, :3] - goal, axis=1) < thr
            start = (np.arange(W) >= P) & (switch < 0) & near
            switch[start], grip[start], q_hold[start] = t, a[start, 6:], palm[start, 3:]
            h = switch >= 0
            if h.any():
                a[h, :3] = np.clip(POS_GAIN * (goal - O[h, :3]), -HOLD_CAP, HOLD_CAP)
                a[h, 3:6] = np.clip(ROT_GAIN * rotation_error(q_hold[h], palm[h, 3:]), -1.0, 1.0)
                a[h, 6:] = grip[h]
            _, rew, _, _ = env.step(torch.as_tensor(a, dtype=torch.float32, device=env.torch_device))
            rewards[t] = rew.cpu().numpy()
            at_goal[t] = np.linalg.norm(sc.object_pose()[:, :3] - goal, axis=1) < thr  # after the step
    disc = gamma ** np.arange(T)
    rows = []
    for w in range(W):
        s = int(switch[w]) if switch[w] >= 0 else (int(switch[w + P]) if w < P else -1)
        from_s = float((rewards[s:, w] * disc[:T - s]).sum()) if s >= 0 else None
        rows.append({"world": w, "pose": w % P, "policy": "teacher" if w < P else "hold from the goal",
                     "switch_step": s, "steps_at_goal": int(at_goal[:, w].sum()), "held": bool(at_goal[-1, w]),
                     "reward_sum": round(float(rewards[:, w].sum()), 2),
                     "return_from_0": round(float((rewards[:, w] * disc).sum()), 2),
                     "return_from_switch": None if from_s is None else round(from_s, 2)})
    return rows


def line(oid: str, r: dict) -> str:
    return (f"{oid} pose {r['pose']} {r['policy']:>18s}: switch at step {r['switch_step']}, {r['steps_at_goal']} "
            f"steps at the goal, held at the end {r['held']}; reward sum {r['reward_sum']}, discounted return from "
            f"step 0 {r['return_from_0']}, from the switch step {r['return_from_switch']}")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--library", type=Path, required=True, help="object library with eval poses")
    p.add_argument("--teachers", type=Path, required=True, help="the --out folder of `ugt teach`")
    p.add_argument("--object", required=True, help="teacher (object) id")
    p.add_argument("--poses", type=int, default=4, help="eval poses, each in a teacher and a hold world (default 4)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--out", type=Path, default=None, help="also write the lines to this file")
    a = p.parse_args(argv)
    if a.poses < 1:
        p.error(f"--poses must be at least 1, got {a.poses}")
    if not (a.teachers / a.object).is_dir():
        p.error(f"no teacher folder {a.teachers / a.object}; pass the --out of `ugt teach`")
    from ugt import UgtError
    from ugt.sim.env import objects_from_library

    try:
        obj = objects_from_library(a.library, [a.object], "eval")[0]
        out = [line(a.object, r) for r in run(a.teachers / a.object, obj, a.poses, a.device)]
    except UgtError as e:
        print(f"throw_or_hold: error: {e}", file=sys.stderr)
        return 2
    print("\n".join(out))
    from cpu_log import CpuLog

    CpuLog.save(a.out, "throw_or_hold", argv, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())

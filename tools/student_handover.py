"""Can a student keep a hold its teacher made? The teacher acts for the first H steps of each episode, the
student from step H on; H = 0 is the student alone, H >= T the teacher alone. Per H: how many worlds had their
object at the goal when the student took over, how many still hold it after the last step, the mean steps at the
goal and, of those that reached the goal and left it, the median last step there.

Session 23: the bowl teacher held its bowl to the end in 89% of its GPU eval episodes, and its students (trained
on whole episodes) in 0%. If the student loses a hold it is handed soon after the handover, its control of the
hold is what is missing; if it keeps it, what it misses is how to get there.

    python tools/student_handover.py --library /tmp/probe23/lib --teachers .devdata/teachers23 --object bowl_000 \\
        --student /tmp/probe23/student200_s0 --handover 0 20 60 120 200 --worlds 32 \\
        --out docs/results/logs/student_handover_bowl_cpu.log
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np


def run(teacher: Path, student: Path, obj, worlds: int, handovers, device: str = "cpu") -> list[dict]:
    """One env of ``len(handovers)`` blocks of ``worlds`` worlds, block k handed to the student at step
    ``handovers[k]``; world w of each block starts from eval pose w mod (number of poses). The env is the teacher's
    (the one its trajectories, hence the student's data, were recorded in)."""
    import torch
    from tensordict import TensorDict

    from ugt.evaluation.policies import StudentPolicy
    from ugt.sim.env import pose_env
    from ugt.sim.episodes import GuardedEpisodes, hold_fields, hold_summary
    from ugt.teachers.train import load_policy

    actor, cfg, ck = load_policy(teacher, device)
    pupil = StudentPolicy(student, None, device)
    env_cfg = cfg.env.model_copy(update={"device": device})
    K, W = len(handovers), int(worlds)
    env = pose_env([obj], [0] * (K * W), env_cfg)
    pupil.bind(env)
    env.reset_to([w % len(obj.poses) for _ in range(K) for w in range(W)])
    start = torch.as_tensor(np.repeat(np.asarray(handovers), W), device=env.torch_device)  # [K W]
    T = env_cfg.episode_length
    batch = GuardedEpisodes(env)
    at_handover = torch.zeros(K * W, dtype=torch.bool, device=env.torch_device)
    with torch.inference_mode():
        for t in range(T):
            at_handover |= (start == t) & batch.at_goal() & ~batch.broken  # where the object was when handed over
            obs = TensorDict({"policy": env.obs_t}, batch_size=[K * W], device=env.torch_device)
            theirs = actor(obs)
            mine = pupil.act(env)
            batch.step(torch.where((t >= start)[:, None], mine, theirs))
    ok, held = batch.success().cpu().numpy(), batch.held().cpu().numpy()
    at, last = batch.steps_at_goal.cpu().numpy(), batch.last_at_goal.cpu().numpy()
    handed = at_handover.cpu().numpy()
    blocks = hold_summary(at, last, ok, held, np.repeat(np.arange(K), W), K)  # block k: handed over at handovers[k]
    rows = []
    for k, h in enumerate(handovers):
        s = slice(k * W, (k + 1) * W)
        rows.append({"handover": int(h), "worlds": W, "teacher": f"{teacher.name} ({ck.name})",
                     "student": str(pupil.file), "success": int(ok[s].sum()), "held": int(held[s].sum()),
                     "at_goal_at_handover": int(handed[s].sum()) if h < T else None, **hold_fields(blocks[k])})
    return rows


def line(r: dict, T: int) -> str:
    who = ("the student alone" if r["handover"] == 0 else "the teacher alone" if r["handover"] >= T else
           f"teacher to step {r['handover']}, then the student ({r['at_goal_at_handover']} of {r['worlds']} at the "
           f"goal when handed over)")
    med = r["left_goal_last_step_median"]
    return (f"handover {r['handover']:>3}: {who}: success {r['success']}/{r['worlds']}, held at the end "
            f"{r['held']}/{r['worlds']}, mean {r['mean_steps_at_goal']:.1f} steps at the goal; {r['left_goal']} left it"
            + (f", last there at median step {med:.0f}" if med is not None else ""))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--library", type=Path, required=True, help="object library with eval poses")
    p.add_argument("--teachers", type=Path, required=True, help="the --out folder of `ugt teach`")
    p.add_argument("--object", required=True, help="the object (teacher) id")
    p.add_argument("--student", type=Path, required=True, help="the student's run folder or checkpoint.pt (`ugt distill`)")
    p.add_argument("--handover", type=int, nargs="+", default=[0, 20, 60, 120, 200],
                   help="steps at which the student takes over (default 0 20 60 120 200)")
    p.add_argument("--worlds", type=int, default=16, help="episodes per handover step (default 16)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--out", type=Path, default=None, help="also write the lines to this file")
    a = p.parse_args(argv)
    if a.worlds < 1:
        p.error(f"--worlds must be at least 1, got {a.worlds}")
    if min(a.handover) < 0:
        p.error(f"--handover steps must be 0 or more, got {min(a.handover)}")
    if not (a.teachers / a.object / "config.json").is_file():
        p.error(f"no teacher {a.teachers / a.object} (config.json); pass the --out of `ugt teach` holding {a.object}")
    from ugt import UgtError
    from ugt.cli import _quiet_warp
    from ugt.sim.env import objects_from_library
    from ugt.teachers.train import load_teacher_config

    _quiet_warp()
    try:
        obj = objects_from_library(a.library, [a.object], "eval")[0]
        T = load_teacher_config(a.teachers / a.object).env.episode_length
        out = [line(r, T) for r in run(a.teachers / a.object, a.student, obj, a.worlds, a.handover, a.device)]
    except UgtError as e:
        print(f"student_handover: error: {e}", file=sys.stderr)
        return 2
    print("\n".join(out), flush=True)
    from cpu_log import CpuLog

    CpuLog.save(a.out, "student_handover", argv, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""How many contacts and constraint rows a world uses, against what the scene allocates (scene.nconmax contacts
and scene.njmax rows per world). MuJoCo Warp's solver and collision kernels launch over the allocated sizes,
so smaller buffers may be faster (issue 3; `bench_env`'s `nconmax=48/njmax=240` case measures the speed on the
GPU), but only if no world needs more: a dropped contact or row makes the physics wrong before any NaN shows.
This counts, step by step, each world's contacts (MuJoCo Warp's contact list) and rows (``nefc``) under a
trained teacher's closed loop (a grasp: the most contacts) and under random actions.

    python tools/constraint_rows.py --library .devdata/slim/lib64 --policy RUN/teachers/bowl_000 \\
        --policy RUN/teachers/mug_000 --worlds 32 --out docs/results/logs/constraint_rows_cpu.log
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np


def _counts(env) -> tuple[np.ndarray, np.ndarray]:
    """(contacts per world, constraint rows per world) after the last step."""
    d = env.scene.solver.mjw_data
    n = int(d.nacon.numpy()[0])
    contacts = np.bincount(d.contact.worldid.numpy()[:n], minlength=env.num_envs)
    return contacts, d.nefc.numpy().copy()


def count_steps(env, steps: int, actor=None, seed: int = 0) -> dict:
    """Step ``env`` from its reset poses for ``steps`` steps (``actor``'s actions, or uniform random ones) and
    count each world's contacts and constraint rows after every step."""
    import torch
    from tensordict import TensorDict

    W = env.num_envs
    env.reset_to(np.arange(W) % len(env.objects[0].poses))
    env.pop_episode_stats()
    gen = torch.Generator().manual_seed(seed)
    cmax, rmax, cmean, rmean, overflow = [], [], [], [], 0
    with torch.inference_mode():
        for _ in range(steps):
            a = (actor(TensorDict({"policy": env.obs_t}, batch_size=[W])) if actor is not None
                 else torch.rand(W, env.num_actions, generator=gen) * 2 - 1)
            _, _, _, ex = env.step(a)
            overflow += int(ex["log"]["/overflow_worlds"])
            c, r = _counts(env)
            cmax.append(int(c.max()))
            rmax.append(int(r.max()))
            cmean.append(float(c.mean()))
            rmean.append(float(r.mean()))
    _, won = env.pop_episode_stats()
    cfg = env.scene.cfg
    return {"worlds": W, "steps": steps, "successes": int(won.sum()) if actor is not None else None,
            "contacts_max": max(cmax), "contacts_p99_of_step_max": float(np.percentile(cmax, 99)),
            "contacts_mean": round(float(np.mean(cmean)), 1),
            "rows_max": max(rmax), "rows_p99_of_step_max": float(np.percentile(rmax, 99)),
            "rows_mean": round(float(np.mean(rmean)), 1),
            "nconmax": cfg.nconmax, "njmax": cfg.njmax, "overflow_world_steps": overflow}


def run(library: Path, object_id: str, worlds: int, steps: int, policy: Path | None, seed: int,
        scene: dict | None = None) -> dict:
    """``count_steps`` on ``worlds`` worlds of ``object_id`` from ``library``, driven by the teacher in ``policy``."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_env import _pick_objects

    from ugt.sim.env import EnvConfig, GraspEnv
    from ugt.sim.scene import SceneConfig

    objs = _pick_objects(library, 1, "train", object_id)
    env = GraspEnv(objs, np.zeros(worlds, dtype=int), EnvConfig(device="cpu", seed=seed, scene=SceneConfig(**(scene or {}))))
    actor = None
    if policy is not None:
        from ugt.teachers.train import load_policy

        actor, _, _ = load_policy(policy, "cpu")
    r = count_steps(env, steps, actor, seed)
    return {"object": object_id, "actions": f"teacher {policy.name}" if policy else "random", **r}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--library", type=Path, required=True)
    ap.add_argument("--policy", type=Path, action="append", default=[],
                    help="a teacher folder (config.json + model_*.pt), named like its object; repeatable")
    ap.add_argument("--random", default="box_000", help="object for the random-action case ('' to skip)")
    ap.add_argument("--worlds", type=int, default=32)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--scene", nargs="*", default=[], metavar="KEY=VALUE",
                    help="scene overrides, e.g. nconmax=48 njmax=320 (does a smaller buffer hold every world?)")
    ap.add_argument("--out", type=Path, required=True, help="the text log to write")
    a = ap.parse_args(argv)
    import warp as wp

    from cpu_log import CpuLog

    wp.config.quiet = True
    cases = [(p.name, p) for p in a.policy] + ([(a.random, None)] if a.random else [])
    from ugt import UgtError

    try:
        scene = {k: int(v) for k, v in (x.split("=", 1) for x in a.scene)}
    except ValueError:
        raise UgtError(f"--scene takes KEY=INTEGER pairs such as nconmax=48, got {a.scene}") from None
    log = CpuLog("python tools/constraint_rows.py " + " ".join(sys.argv[1:] if argv is None else argv))
    for oid, pol in cases:
        r = run(a.library, oid, a.worlds, a.steps, pol, a.seed, scene)
        log.add(f"{r['object']:12s} {r['actions']:18s} contacts/world: max {r['contacts_max']}, p99 of the "
                f"step max {r['contacts_p99_of_step_max']:.0f}, mean {r['contacts_mean']} (nconmax {r['nconmax']}); "
                f"rows/world: max {r['rows_max']}, p99 {r['rows_p99_of_step_max']:.0f}, mean {r['rows_mean']} "
                f"(njmax {r['njmax']}); overflowed world-steps {r['overflow_world_steps']}"
                + (f"; {r['successes']}/{r['worlds']} episodes at the goal" if r["successes"] is not None else ""))
    log.write(a.out)


if __name__ == "__main__":
    main()

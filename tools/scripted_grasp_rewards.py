"""The reward terms along the scripted grasp of ugt/sim/scripted_grasp.py (6 cm box, r 3 cm cylinder), on the CPU:
the measurement behind ``reward.goal_offset`` and ``reward.lift_gate`` (kernels/rewards.py); also the most
MuJoCo constraint rows a world used (``scene.njmax``, ugt/sim/scene.py). Each goal offset runs with each lift gate
(``none``: R_l ungated, the paper's written form).

    python tools/scripted_grasp_rewards.py --out docs/results/logs/scripted_grasp_rewards_cpu.log
"""

from __future__ import annotations

import argparse
import itertools
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--goal-offset", type=float, nargs="+", default=[0.9, 0.0])
    ap.add_argument("--lift-gate", type=lambda v: None if v.lower() == "none" else float(v), nargs="+",
                    default=[0.01, None], help="metres, or none (ungated)")
    ap.add_argument("--every", type=int, default=10, help="print every N control steps")
    ap.add_argument("--out", type=Path, required=True, help="the text log to write")
    a = ap.parse_args()

    import torch
    import trimesh
    import warp as wp

    from ugt.sim.scripted_grasp import GRASPS, ScriptedGrasp  # the scripted grasp the scene test checks

    from ugt.kernels.rewards import RewardParams
    from ugt.sim.env import EnvConfig, EnvObject, GraspEnv
    from ugt.sim.scene import ObjectAsset

    from cpu_log import CpuLog

    wp.config.quiet = True
    gates = " ".join("none" if g is None else str(g) for g in a.lift_gate)
    log = CpuLog(f"python tools/scripted_grasp_rewards.py --goal-offset {' '.join(map(str, a.goal_offset))} "
                 f"--lift-gate {gates}")
    fmt = lambda x: "[" + ", ".join(f"{v:.3f}" for v in np.asarray(x).ravel()) + "]"  # noqa: E731
    objs = []
    for asset in (ObjectAsset.box(0.06, id="box"), ObjectAsset.cylinder(0.03, 0.08, id="cylinder")):
        cloud = trimesh.Trimesh(*asset.pieces[0]).sample(1024, seed=0).astype(np.float32)
        objs.append(EnvObject(asset, cloud, np.array([[0, 0, 0.6 + asset.half_height, 0, 0, 0, 1]], np.float32)))
    for g0, gate in itertools.product(a.goal_offset, a.lift_gate):
        env = GraspEnv(objs, [0, 1], EnvConfig(device="cpu", reward=RewardParams(goal_offset=g0, lift_gate=gate)))
        env.reset()
        sc = env.scene
        top = sc.object_pose()[:, 2] + np.array([0.03, 0.04])
        params = [GRASPS["box"], GRASPS["cylinder"]]
        rows = 0
        grasp = ScriptedGrasp(sc, params, top)
        log.add(f"\n## goal_offset {g0}, lift_gate {gate}: reward per world [box, cylinder] and its terms", echo=False)
        for t in range(200):
            _, r, _, _ = env.step(torch.from_numpy(grasp.actions(t)))
            rows = max(rows, int(sc.solver.mjw_data.nefc.numpy().max()))
            if t % a.every == 0 or t == 199:
                terms = " ".join(f"{n}={fmt(env.terms_t[:, i].numpy())}" for i, n in enumerate(env.term_names))
                log.add(f"t={t:3d} reward={fmt(r.numpy())} {terms}")
        log.add(f"most constraint rows in a world over the episode: {rows} (scene.njmax {sc.cfg.njmax})", echo=False)
    log.write(a.out)


if __name__ == "__main__":
    main()

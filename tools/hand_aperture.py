"""How far apart can the Shadow Hand's thumb tip and each fingertip be? An upper bound on the widest object the hand
could straddle, from the converted MJCF's kinematics alone (MuJoCo, no contacts): joint angles drawn uniformly
within their limits, forward kinematics, the largest thumb-tip-to-fingertip distance kept, then refined by a
coordinate search from the best draw. It answers whether a library object's narrowest width in its settled poses
rules it out by size alone: ``--library DIR --objects ID ...`` adds, per object and pose use, the narrowest
horizontal width of its posed cloud (the least extent over 180 directions in the table plane), which is what a
top-down grasp must straddle.

    python tools/hand_aperture.py --library .devdata/slim/lib64 --objects convex_hull_000 box_000 mug_000 \\
        --out docs/results/logs/hand_aperture_cpu.log
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

TIPS = ("S_fftip", "S_mftip", "S_rftip", "S_lftip")


def tip_distances(model, data, q: np.ndarray) -> np.ndarray:
    """Thumb-tip to FF/MF/RF/LF tip distances [m] at finger joint angles ``q`` (palm fixed)."""
    import mujoco

    data.qpos[7:] = q
    mujoco.mj_kinematics(model, data)
    th = data.site("S_thtip").xpos.copy()
    return np.array([np.linalg.norm(data.site(t).xpos - th) for t in TIPS])


def widest(model, data, lo, hi, k: int, draws: int, rng) -> tuple[float, np.ndarray]:
    """The largest distance for tip ``k`` over ``draws`` random joint vectors, refined coordinate-wise."""
    qs = lo + (hi - lo) * rng.random((draws, lo.size))
    dist = np.array([tip_distances(model, data, q)[k] for q in qs])
    q, best = qs[dist.argmax()].copy(), float(dist.max())
    for step in (0.2, 0.05, 0.01):  # coordinate search: each joint in turn, either way, within its limits
        improved = True
        while improved:
            improved = False
            for j in range(lo.size):
                for s in (-step, step):
                    t = q.copy()
                    t[j] = np.clip(t[j] + s * (hi[j] - lo[j]), lo[j], hi[j])
                    d = float(tip_distances(model, data, t)[k])
                    if d > best + 1e-6:
                        q, best, improved = t, d, True
    return best, q


def narrowest_widths(cloud: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """Per pose [N, 7] (xyz xyzw), the least horizontal extent [m] of the posed cloud [P, 3]."""
    from ugt.sim.scripted_grasp import narrowest_direction

    return np.array([narrowest_direction(q, cloud)[0] for q in np.asarray(poses, np.float64)])


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--draws", type=int, default=20000, help="random joint vectors per fingertip (default 20000)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--library", type=Path, help="an object library with poses (`ugt poses`), for --objects")
    ap.add_argument("--objects", nargs="+", metavar="ID", help="library objects whose narrowest widths to add")
    ap.add_argument("--out", type=Path, required=True, help="the text log to write")
    a = ap.parse_args(argv)
    if a.draws < 1:
        ap.error(f"--draws must be at least 1, got {a.draws}")
    if bool(a.library) != bool(a.objects):
        ap.error("--library and --objects go together")
    import mujoco

    from cpu_log import CpuLog
    from ugt.assets.hand import write_hand_mjcf

    log = CpuLog("python tools/hand_aperture.py " + " ".join(sys.argv[1:] if argv is None else argv))
    with tempfile.TemporaryDirectory() as tmp:
        model = mujoco.MjModel.from_xml_path(str(write_hand_mjcf(tmp, visual_meshes=False)))
    data = mujoco.MjData(model)
    lo, hi = model.jnt_range[1:, 0].copy(), model.jnt_range[1:, 1].copy()  # joint 0 is the palm's free joint
    rng = np.random.default_rng(a.seed)
    rest = tip_distances(model, data, np.clip(np.zeros(lo.size), lo, hi))
    for k, tip in enumerate(TIPS):
        best, q = widest(model, data, lo, hi, k, a.draws, rng)
        log.add(f"thumb tip to {tip[2:]}: at most {best * 100:.1f} cm apart ({a.draws} draws + coordinate search); "
                f"{rest[k] * 100:.1f} cm with every joint at 0 (clipped to its limits)")
    if a.objects:
        from ugt.assets.library import load_library
        from ugt.sim.poses import load_poses

        lib = load_library(a.library)
    for oid in a.objects or []:
        cloud = lib[oid].cloud().astype(np.float64)
        parts = []
        for use in ("train", "rollout", "eval"):
            w = narrowest_widths(cloud, load_poses(a.library, oid, use)) * 100
            parts.append(f"{use} ({len(w)}) min {w.min():.1f} median {np.median(w):.1f} max {w.max():.1f}")
        log.add(f"{oid}: narrowest horizontal width in its settled poses [cm]: " + "; ".join(parts))
    log.write(a.out)


if __name__ == "__main__":
    main()

"""K teachers in one env vs one by one, same worlds per teacher: env-steps/s and teachers per hour.

    python tools/bench_teachers.py --k 2 --worlds 2 --iterations 3 --device cpu [--out docs/results/x.json]
    python tools/bench_teachers.py --k 16 --worlds 1024 --iterations 5 --steps 16 --episode-length 200 \
        --hidden 1024 1024 512 512 --one-by-one 2 --device cuda:0 --out docs/results/bench_teachers.json

Box objects; times the whole call (env build included) and the training loop. ``--one-by-one N`` trains
only N of the K teachers one after another and scales their mean time to K (they are the same size, so
this only saves device time). ``teachers_per_gpu_hour`` assumes the paper's 10,000 iterations per teacher.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from pathlib import Path

from ugt import stack_versions

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--k", type=int, default=2)
    ap.add_argument("--worlds", type=int, default=2)
    ap.add_argument("--iterations", type=int, default=3)
    ap.add_argument("--steps", type=int, default=8)
    ap.add_argument("--hidden", type=int, nargs="+", default=[64, 64])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--one-by-one", type=int, default=None, help="time only N single teachers (default: K)")
    ap.add_argument("--episode-length", type=int, default=32)
    ap.add_argument("--paper-iterations", type=int, default=10_000)
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()

    import torch

    from test_teachers import _box, _cfg
    from ugt.teachers.config import ModelConfig, PPOConfig
    from ugt.teachers.multi import train_teachers_together
    from ugt.teachers.train import train_teacher

    cfg = _cfg(worlds=a.worlds, iterations=a.iterations, num_steps_per_env=a.steps, checkpoint_every=a.iterations,
               model=ModelConfig(hidden_dims=a.hidden), ppo=PPOConfig(), device=a.device)
    cfg.env = cfg.env.model_copy(update={"episode_length": a.episode_length})
    singles = min(a.k, a.one_by_one or a.k)
    objs = [_box(0.04 + 0.01 * i, seed=i) for i in range(a.k)]
    ids = [f"o{i}" for i in range(a.k)]
    steps = a.k * a.worlds * a.steps * a.iterations
    # warm-up: compile/load Warp kernels once so neither side pays it
    with tempfile.TemporaryDirectory() as d:
        train_teacher(None, "w", cfg.model_copy(update={"iterations": 1}), Path(d), env_object=objs[0])
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        loop = 0.0
        for oid, o in list(zip(ids, objs))[:singles]:
            loop += train_teacher(None, oid, cfg, Path(d), env_object=o)["seconds"]
        one_wall = (time.perf_counter() - t0) * a.k / singles  # scaled to K teachers
        loop *= a.k / singles
    steps_one = singles * a.worlds * a.steps * a.iterations  # what the timed singles actually ran

    def half(wall: float, lp: float, n_steps: int, n_teachers: int) -> dict:
        per_iter = lp / (n_teachers * a.iterations)  # loop seconds per teacher-iteration
        return {"wall_s": round(wall, 2), "loop_s": round(lp, 2), "env_steps_per_s": round(n_steps / lp, 1),
                "teachers_per_hour_wall": round(a.k / wall * 3600, 1),
                "teachers_per_gpu_hour_paper_iterations": round(3600 / (per_iter * a.paper_iterations), 2)}

    res = {
        "what": f"{a.k} teachers x {a.worlds} worlds, {a.iterations} iterations x {a.steps} steps, MLP {a.hidden}",
        "batched_update": cfg.batched_update,  # the K-together half's PPO update (one-by-one: rsl-rl's own)
        "date": time.strftime("%Y-%m-%d"), "device": a.device,
        "versions": stack_versions(),
        "card": torch.cuda.get_device_name(0) if a.device.startswith("cuda") else None,
        "singles_timed": singles, "machine": f"{platform.node()} {platform.processor() or platform.machine()}, "
                                        f"torch threads {torch.get_num_threads()}",
        "env_steps": steps, "paper_iterations": a.paper_iterations,
        "one_by_one": half(one_wall, loop, steps_one * a.k / singles, a.k),  # both scaled to K
        "together": None, "partial": "the K-together half has not finished",
    }
    _save(res, a.out)  # a run cut off during the (long) K-together build still leaves the one-by-one half
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        r = train_teachers_together(None, ids, cfg, Path(d), env_objects=objs)
        k_wall = time.perf_counter() - t0
        k_loop = r[ids[0]]["seconds"]
    res["together"] = half(k_wall, k_loop, steps, a.k)
    del res["partial"]
    res["speedup_loop"] = round(loop / k_loop, 2)
    res["speedup_wall"] = round(one_wall / k_wall, 2)
    print(json.dumps(res, indent=1))
    _save(res, a.out)


def _save(res: dict, out: Path | None) -> None:
    from ugt.io import atomic_write_text

    if out:
        out.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out, json.dumps(res, indent=1) + "\n")


if __name__ == "__main__":
    main()

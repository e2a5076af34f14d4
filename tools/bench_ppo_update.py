"""Benchmark the PPO update of K teachers: K separate rsl-rl ``PPO.update`` calls against one
``BatchedPPO`` (ugt.teachers.batched), on the same rollout data, in one run.

    python tools/bench_ppo_update.py --k 16 --worlds 1024 --device cuda:0 --out docs/results/bench_ppo_update.json
    python tools/bench_ppo_update.py --k 4 --worlds 64 --hidden 64 64 --device cpu --out /tmp/p.json   # smoke

No simulator: every teacher's storage is filled with random observations and rewards through rsl-rl's own
``act`` / ``process_env_step`` / ``compute_returns``, so the update sees the shapes and the work of a real
iteration (``--steps`` x ``--worlds`` transitions per teacher, the paper's 5 epochs x 4 mini-batches).
On a GPU the batched update is timed a second time with TF32 matmuls (``teach.tf32``).
"""

from __future__ import annotations

import argparse
import copy
import datetime as dt
import json
import platform
import time
from pathlib import Path

from ugt import stack_versions


def build(k: int, worlds: int, steps: int, hidden: list[int], device: str):
    import torch
    from rsl_rl.algorithms import PPO
    from tensordict import TensorDict

    from ugt.teachers.config import ModelConfig, TeachConfig
    from ugt.teachers.multi import SliceEnv
    from ugt.teachers.train import OBS_DIM, runner_cfg

    cfg = TeachConfig(worlds=worlds, num_steps_per_env=steps, model=ModelConfig(hidden_dims=hidden), device=device)
    obs = TensorDict({"policy": torch.zeros(worlds, OBS_DIM, device=device)}, batch_size=[worlds], device=device)
    algs = []
    for i in range(k):
        torch.manual_seed(i)
        algs.append(PPO.construct_algorithm(obs, SliceEnv(worlds, device), copy.deepcopy(runner_cfg(cfg)), device))
    return algs


def fill(algs, steps: int, seed: int) -> None:
    import torch
    from tensordict import TensorDict

    from ugt.teachers.train import OBS_DIM

    g = torch.Generator(device=algs[0].device).manual_seed(seed)
    for alg in algs:
        n = alg.storage.num_envs
        with torch.inference_mode():
            for _ in range(steps):
                o = TensorDict({"policy": torch.randn(n, OBS_DIM, generator=g, device=alg.device)},
                               batch_size=[n], device=alg.device)
                alg.act(o)
                alg.process_env_step(o, torch.randn(n, generator=g, device=alg.device),
                                     (torch.rand(n, generator=g, device=alg.device) < 0.01).long(),
                                     {"time_outs": torch.zeros(n, dtype=torch.bool, device=alg.device)})
            alg.compute_returns(o)


def time_updates(run, algs, steps: int, reps: int, sync) -> float:
    """Seconds per update of all K teachers (the data refilled before each update, outside the timing)."""
    total = 0.0
    for r in range(reps + 1):  # the first one warms up (allocations, kernel selection)
        fill(algs, steps, r)
        sync()
        t0 = time.perf_counter()
        run()
        sync()
        if r:
            total += time.perf_counter() - t0
    return total / reps


def main(argv=None) -> int:
    import torch

    from ugt.teachers.batched import BatchedPPO

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--k", type=int, default=16, help="teachers")
    ap.add_argument("--worlds", type=int, default=1024, help="worlds per teacher")
    ap.add_argument("--steps", type=int, default=16, help="steps per update (the paper's 16)")
    ap.add_argument("--hidden", type=int, nargs="+", default=[1024, 1024, 512, 512])
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--device", default="cuda:0" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args(argv)
    dev = a.device

    def sync():
        if dev.startswith("cuda"):
            torch.cuda.synchronize()

    seq_algs = build(a.k, a.worlds, a.steps, a.hidden, dev)
    bat_algs = build(a.k, a.worlds, a.steps, a.hidden, dev)
    batched = BatchedPPO(bat_algs)
    seq = time_updates(lambda: [x.update() for x in seq_algs], seq_algs, a.steps, a.reps, sync)
    bat = time_updates(batched.update, bat_algs, a.steps, a.reps, sync)
    tf32 = None
    if dev.startswith("cuda"):  # teach.tf32: the batched update again with TF32 matmuls, same run
        torch.set_float32_matmul_precision("high")
        tf32 = time_updates(batched.update, bat_algs, a.steps, a.reps, sync)
        torch.set_float32_matmul_precision("highest")
    card = torch.cuda.get_device_name(dev) if dev.startswith("cuda") else f"cpu ({platform.processor() or platform.machine()}, {torch.get_num_threads()} threads)"
    samples = a.k * a.worlds * a.steps
    out = {
        "benchmark": "PPO update of K teachers: K rsl-rl PPO.update calls vs one BatchedPPO, same run",
        "card": card, "date": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        "versions": stack_versions(),
        "config": {"k": a.k, "worlds": a.worlds, "steps": a.steps, "hidden": a.hidden, "reps": a.reps,
                   "epochs": bat_algs[0].num_learning_epochs, "mini_batches": bat_algs[0].num_mini_batches},
        "sequential_s": round(seq, 4), "batched_s": round(bat, 4), "speedup": round(seq / bat, 2),
        "sequential_s_per_teacher": round(seq / a.k, 4), "batched_s_per_teacher": round(bat / a.k, 4),
        "batched_tf32_s": round(tf32, 4) if tf32 else None,
        "speedup_tf32": round(seq / tf32, 2) if tf32 else None,
        "transitions_per_update": samples,
    }
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Where rsl-rl's adaptive KL schedule puts a teacher's learning rate, mini-batch by mini-batch.

TensorBoard logs the learning rate once per PPO update, after the last mini-batch, and the session-14 CPU
teachers logged 1e-5 (the schedule's floor) at every update. This trains a teacher for a few iterations with
the paper's network and PPO, records the KL(old || new) that PPO computes before each mini-batch step, and
replays rsl-rl's rule (KL above 2 x desired_kl: lr / 1.5, floor 1e-5; below desired_kl / 2: lr x 1.5, ceiling
1e-2) to give each update's first, lowest, highest and last learning rate.

    python tools/ppo_kl_probe.py --library .devdata/slim/lib64 --object box_000 --worlds 128 --iterations 6 \
        --device cpu --out /tmp/klprobe > docs/results/logs/ppo_kl_probe_cpu.log
"""

from __future__ import annotations

import argparse
import platform
import shutil
import time
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--library", type=Path, required=True)
    p.add_argument("--object", default="box_000")
    p.add_argument("--worlds", type=int, default=128)
    p.add_argument("--iterations", type=int, default=6)
    p.add_argument("--hidden", type=int, nargs="+", default=None, help="actor/critic MLP (default: the paper's)")
    p.add_argument("--init-std", type=float, default=None)
    p.add_argument("--device", default="cpu")
    p.add_argument("--out", type=Path, required=True, help="scratch teachers folder (emptied first)")
    a = p.parse_args(argv)

    import rsl_rl.modules.distribution as dist
    import warp as wp

    from ugt.teachers.config import TeachConfig
    from ugt.teachers.train import train_teacher

    kls: list[float] = []
    kl_divergence = dist.GaussianDistribution.kl_divergence

    def recorded(self, old, new):  # PPO.update calls this once per mini-batch, before the step
        kl = kl_divergence(self, old, new)
        kls.append(float(kl.mean()))
        return kl

    dist.GaussianDistribution.kl_divergence = recorded
    model = {}
    if a.hidden:
        model["hidden_dims"] = a.hidden
    if a.init_std is not None:  # a bad value reaches TeachConfig, which names it
        model["init_std"] = a.init_std
    cfg = TeachConfig(worlds=a.worlds, iterations=a.iterations, device=a.device, model=model)
    shutil.rmtree(a.out, ignore_errors=True)
    t0 = time.perf_counter()
    train_teacher(a.library, a.object, cfg, a.out)
    ppo = cfg.ppo
    per = ppo.num_learning_epochs * ppo.num_mini_batches
    print(f"# {platform.machine()} ({a.device}), warp {wp.config.version}, {time.strftime('%Y-%m-%d')}; "
          f"{a.object}, {a.worlds} worlds x {cfg.num_steps_per_env} steps, network {cfg.model.hidden_dims}, "
          f"init std {cfg.model.init_std}; PPO lr {ppo.learning_rate}, desired_kl {ppo.desired_kl}, "
          f"{ppo.num_learning_epochs} epochs x {ppo.num_mini_batches} mini-batches; {time.perf_counter() - t0:.0f} s")
    print("# per update: KL before each mini-batch step (the first is 0: the policy is still the rollout's), "
          "and the learning rate rsl-rl's rule gives, first / min / max / after the last step")
    lr = ppo.learning_rate
    for u in range(len(kls) // per):
        block, trace = kls[u * per:(u + 1) * per], []
        first = lr
        for kl in block:
            if kl > 2 * ppo.desired_kl:
                lr = max(1e-5, lr / 1.5)
            elif 0 < kl < ppo.desired_kl / 2:
                lr = min(1e-2, lr * 1.5)
            trace.append(lr)
        print(f"update {u}: lr {first:.1e} / {min(trace):.1e} / {max(trace):.1e} / {lr:.1e}; "
              f"KL max {max(block):.3f}; KL " + " ".join(f"{k:.3f}" for k in block))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

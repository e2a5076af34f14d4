"""Host time of one lockstep iteration's logging for K teachers: the reward terms handed to rsl-rl's loggers as
per-step tensors in their extras (before session 19) against ``EpisodeSums`` summing them on the device and
writing each teacher's window means from its one host read (since). Real rsl-rl loggers and TensorBoard writers;
rsl-rl's ``Logger.log`` runs in both. On a CUDA device the per-step path also waits for the GPU at each term of
each teacher's log; on the CPU only the host work shows.

    python tools/bench_teacher_logging.py --out docs/results/logs/teacher_logging_cpu.log
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path


def loggers(root: Path, k: int, n: int, device: str):
    from rsl_rl.utils.logger import Logger

    out = []
    for i in range(k):
        lg = Logger(log_dir=str(root / str(i)), cfg={"algorithm": {}, "num_steps_per_env": 16}, env_cfg={},
                    num_envs=n, is_distributed=False, gpu_world_size=1, gpu_global_rank=0, device=device)
        lg.git_status_repos = []
        lg.init_logging_writer()
        out.append(lg)
    return out


def one_iteration(lgs, it: int, k: int, n: int, steps: int, terms: int, device: str, per_step: bool, sums=None):
    import torch

    from ugt.teachers.multi import EpisodeSums

    active = list(range(k))
    sums = sums or EpisodeSums(k, n, device, [f"t{i}" for i in range(terms)])
    rew, dones = torch.zeros(k * n, device=device), torch.zeros(k * n, device=device)
    for _ in range(steps):
        term_means = torch.rand(k, terms, device=device)
        if per_step:  # before session 19: a dict of 0-d tensors per teacher and step into rsl-rl's extras
            for j in active:
                lgs[j].ep_extras.append({f"/reward/t{i}": term_means[j, i] for i in range(terms)})
            sums.step(active, rew, dones)
        else:
            sums.step(active, rew, dones, term_means)
    sums.flush(lgs, active, torch.ones(k, device=device), torch.ones(k, device=device), [it] * k)
    for lg in lgs:
        lg.log(it=it, start_it=0, total_it=100, collect_time=1.0, learn_time=0.1, loss_dict={"surrogate": 0.1},
               learning_rate=3e-4, action_std=torch.ones(24, device=device), rnd_weight=None, print_minimal=True)
    return sums


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--teachers", type=int, default=16)
    ap.add_argument("--worlds", type=int, default=64, help="worlds per teacher (the logging does not depend on it)")
    ap.add_argument("--iterations", type=int, default=20)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", type=Path, required=True, help="the text log to write")
    a = ap.parse_args()
    if a.teachers < 1 or a.iterations < 2:
        ap.error("--teachers must be at least 1 and --iterations at least 2")
    import contextlib
    import io

    import torch

    from cpu_log import CpuLog

    log = CpuLog(f"python tools/bench_teacher_logging.py --teachers {a.teachers} --iterations {a.iterations} "
                 f"--device {a.device}; 16 steps an iteration, 6 reward terms")
    for per_step, label in ((True, "per-step extras (before)"), (False, "window sums, one host read (now)")):
        with tempfile.TemporaryDirectory() as tmp:
            lgs = loggers(Path(tmp), a.teachers, a.worlds, a.device)
            sums, times = None, []
            with contextlib.redirect_stdout(io.StringIO()):  # rsl-rl's log prints a block per teacher
                for it in range(a.iterations):
                    if a.device.startswith("cuda"):
                        torch.cuda.synchronize()
                    t0 = time.perf_counter()
                    sums = one_iteration(lgs, it, a.teachers, a.worlds, 16, 6, a.device, per_step, sums)
                    if a.device.startswith("cuda"):
                        torch.cuda.synchronize()
                    times.append(time.perf_counter() - t0)
            for lg in lgs:
                lg.writer.close()
        ms = 1e3 * sorted(times[1:])[len(times[1:]) // 2]  # median, the first (warm-up) left out
        log.add(f"{label}: {ms:.1f} ms an iteration for {a.teachers} teachers (median of {a.iterations - 1})")
    log.write(a.out)


if __name__ == "__main__":
    main()

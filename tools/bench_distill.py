"""Benchmark distillation's two data paths in one run on one device: `ugt distill`'s own ``distill()`` on one
synthetic store, resident (``distill.resident: always``: every stored step's inputs and object feature computed
once and kept on the device, a batch is an index gather) against streamed (``never``: chunks decoded, copied to
the device and featurised batch by batch, as before session 26); and, resident, with CUDA graphs
(``student.compile_mode: reduce-overhead``) against the preset's compile mode.

    python tools/bench_distill.py --device cuda --out docs/results/bench_distill.json
    python tools/bench_distill.py --objects 2 --trajectories 4 --train-steps 20 --batch 64 --no-compile \
        --device cpu --out /tmp/bench_distill.json        # a quick look on the CPU

By default the store has the demo_lease pipeline's size (16 objects x 88 trajectories x 175 steps = 246,400
steps; session 25's store held 246,456) and the student is demo_lease's (K = 12, batch 2,048, bf16 autocast,
torch.compile). The data are random and the S-Encoder untrained: neither changes the speed. Per mode: the
seconds before the first step (reading, the resident table, compile: the first log window), the median
samples/s of the log windows after the first, the median share of a window the host spent waiting for batches
(log.csv's ``data_s``), and the whole call's seconds.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import sys
import tempfile
import time
import typing
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_reader import episode_pool, write_store  # noqa: E402  (tools/ is not a package)
from provenance import cpu_model, git_commit  # noqa: E402
from ugt import stack_versions  # noqa: E402


def log_figures(log: Path) -> dict:
    """log.csv's speed (ugt.student.train.log_speed), its number of windows and its last loss."""
    from ugt.io import csv_rows
    from ugt.student.train import log_speed

    rows = csv_rows(log)
    return {**log_speed(rows), "windows": len(rows), "final_loss": float(rows[-1]["loss"])}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--objects", type=int, default=16)
    ap.add_argument("--trajectories", type=int, default=88)
    ap.add_argument("--steps", type=int, default=175, help="steps per stored trajectory")
    ap.add_argument("--points", type=int, default=1024, help="points of each object's cloud")
    ap.add_argument("--preset", type=Path, default=ROOT / "configs/demo_lease.yaml", help="its student section")
    ap.add_argument("--train-steps", type=int, default=400)
    ap.add_argument("--log-every", type=int, default=50)
    ap.add_argument("--batch", type=int, help="student.batch_size (default: the preset's)")
    ap.add_argument("--no-compile", action="store_true", help="student.compile off")
    ap.add_argument("--modes", default="resident,streamed,resident:reduce-overhead",
                    help="cases DATA[:COMPILE_MODE], DATA resident or streamed, COMPILE_MODE a student.compile_mode "
                         "(default: the preset's): resident:reduce-overhead adds CUDA graphs to the same loop")
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args(argv)

    from ugt.config import load_section
    from ugt.encoders.train import save_untrained
    from ugt.io import atomic_write_text
    from ugt.student.distill import DistillConfig, distill
    from ugt.student.cli import student_config
    from ugt.student.train import CompileMode

    data_modes = {"resident": "always", "streamed": "never"}
    compile_modes = typing.get_args(CompileMode)
    cases_asked = [c.partition(":")[::2] for c in a.modes.split(",")]
    for data, cmode in cases_asked:
        if data not in data_modes or (cmode and cmode not in compile_modes):
            ap.error(f"--modes: {data}{':' + cmode if cmode else ''} is not DATA[:COMPILE_MODE] with DATA one of "
                     f"{', '.join(data_modes)} and COMPILE_MODE one of {', '.join(compile_modes)}")
    # the preset's student with the benchmark's length: --train-steps replaces the preset's epochs too (session
    # 29's lease ran the preset's 50 passes, 6,015 steps a case, where 400 were meant)
    scfg = student_config(str(a.preset), steps=a.train_steps, log_every=a.log_every, checkpoint_every=10 ** 9,
                          device=a.device, batch_size=a.batch, compile=False if a.no_compile else None)
    dcfg = load_section(a.preset, "distill", DistillConfig)
    tmp = tempfile.TemporaryDirectory(prefix="ugt-bench-distill-")
    work = Path(tmp.name)
    t0 = time.perf_counter()
    # random episodes (the feature's quaternions are normalised where they are used), as bench_reader writes
    ids = write_store(work / "store", episode_pool(np.random.default_rng(0), a.steps, size=23), a.objects,
                      a.trajectories, durable=False)
    write_s = time.perf_counter() - t0
    rng = np.random.default_rng(1)
    clouds = {o: rng.uniform(-0.06, 0.06, (a.points, 3)).astype(np.float32) for o in ids}
    enc = save_untrained(work / "encoder.pt", "s", a.points)
    steps = a.objects * a.trajectories * a.steps
    print(f"store: {steps} steps ({a.objects} objects x {a.trajectories} x {a.steps}) written in {write_s:.1f} s",
          flush=True)
    cases = {}
    res = {"benchmark": "tools/bench_distill.py", "card": torch.cuda.get_device_name(0) if a.device.startswith("cuda")
           else f"CPU: {cpu_model()}, {os.cpu_count()} cores", "device": a.device,
           "date": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"), "commit": git_commit(short=True),
           "versions": stack_versions(),
           "config": {"objects": a.objects, "trajectories": a.trajectories, "steps_per_trajectory": a.steps,
                      "store_steps": steps, "points": a.points, "preset": str(a.preset.relative_to(ROOT))
                      if a.preset.is_relative_to(ROOT) else str(a.preset), "student": scfg.model_dump(mode="json"),
                      "distill": dcfg.model_dump(mode="json")},
           "cases": cases}
    a.out.parent.mkdir(parents=True, exist_ok=True)
    if not scfg.compile and any(cmode for _, cmode in cases_asked):  # a compile mode means nothing uncompiled
        print("bench_distill: student.compile is off: the cases that name a compile mode are left out", flush=True)
        cases_asked = [(data, cmode) for data, cmode in cases_asked if not cmode]
    for data, cmode in cases_asked:
        mode = f"{data}:{cmode}" if cmode else data
        run = work / f"student_{mode.replace(':', '_')}"
        t0 = time.perf_counter()
        s = distill([work / "store"], clouds, enc, run, scfg.model_copy(update={"compile_mode": cmode}) if cmode
                    else scfg, dcfg.model_copy(update={"resident": data_modes[data]}), progress=False)
        wall = time.perf_counter() - t0
        cases[mode] = {"wall_s": round(wall, 2), "train_seconds": s.get("seconds"), "resident": s["resident"],
                       "steps": s.get("step"), "compile_mode": (cmode or scfg.compile_mode) if scfg.compile else None,
                       **log_figures(run / "log.csv")}
        print(f"{mode}: {json.dumps(cases[mode])}", flush=True)
        for key, num, den in (("resident_over_streamed", "resident", "streamed"),
                              ("graphs_over_default_resident", "resident:reduce-overhead", "resident")):
            if cases.get(num, {}).get("samples_per_s_median") and cases.get(den, {}).get("samples_per_s_median"):
                res[key] = round(cases[num]["samples_per_s_median"] / cases[den]["samples_per_s_median"], 3)
        # after each mode: a call cut during the second keeps the first's figures
        atomic_write_text(a.out, json.dumps(res, indent=1))
    print(f"{'mode':<25} {'samples/s':>11} {'data wait':>10} {'first window s':>15} {'wall s':>8}")
    for m, c in cases.items():
        print(f"{m:<25} {c.get('samples_per_s_median', 0):>11,.0f} {c.get('data_wait_share_median', 0):>10.3f} "
              f"{c.get('first_window_s', 0):>15.1f} {c['wall_s']:>8.1f}")
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()

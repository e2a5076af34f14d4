"""Benchmark encoder training: samples/s of the full training step (batch draw + rotation, forward,
Chamfer, backward, Adam step) at several batch sizes, on the current device.

    python tools/bench_encoder.py                                 # CUDA if present: batches 100 and 1000
    python tools/bench_encoder.py --device cpu --iters 5 --out /tmp/b.json   # batch 100, ~20 s on 2 cores

The step is ``ugt.encoders.train.train_step`` on batches from ``Batches`` (the code `ugt encoder train`
runs), on synthetic 1024-point clouds (random points on ellipsoids ~5 cm across; the cost does not
depend on the values). Timed: the wall time of --iters steps after --warmup steps, the device
synchronised before and after. Also: the Chamfer distance alone (forward + backward) at each
batch, and on CUDA the peak memory of a step. ``--kind v`` adds the distillation term (z_S given).
Writes JSON (default docs/results/bench_encoder.json): card, date, torch, config, per-batch results and
the hours 800K iterations at batch 100 would take.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import time
from pathlib import Path

import torch

from ugt import stack_versions
from ugt.encoders.chamfer import chamfer_distance
from ugt.encoders.model import make_model
from ugt.encoders.train import Batches, resolve_device, train_step


def synthetic_clouds(n: int, points: int, gen: torch.Generator) -> torch.Tensor:
    """n centred ellipsoid-surface clouds [n, points, 3] with semi-axes 1-4 cm."""
    d = torch.randn(n, points, 3, generator=gen)
    d = d / d.norm(dim=2, keepdim=True)
    axes = 0.01 + 0.03 * torch.rand(n, 1, 3, generator=gen)
    c = d * axes
    return c - c.mean(1, keepdim=True)


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def bench_batch(batch: int, args, device: torch.device, data: Batches) -> dict:
    torch.manual_seed(0)
    model = make_model(args.kind, 128, args.points).to(device).train()
    opt = torch.optim.Adam(model.parameters(), lr=5e-4)
    gen = torch.Generator().manual_seed(0)
    w_d = 0.1 if args.kind == "v" else 0.0
    bf16 = bool(args.bf16 and device.type == "cuda")
    for _ in range(args.warmup):
        x, z_s = data.batch(batch, gen)
        train_step(model, opt, x, z_s, 1.0, w_d, bf16)
    _sync(device)
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    t = time.perf_counter()
    for _ in range(args.iters):
        x, z_s = data.batch(batch, gen)
        out = train_step(model, opt, x, z_s, 1.0, w_d, bf16)
    _sync(device)
    step_s = (time.perf_counter() - t) / args.iters
    peak = torch.cuda.max_memory_allocated(device) / 2**20 if device.type == "cuda" else None
    # Chamfer alone, forward + backward, on the same shapes.
    a = data.batch(batch, gen)[0].float()
    b = (a + 0.001 * torch.randn_like(a)).requires_grad_(True)
    for _ in range(max(1, args.warmup)):
        chamfer_distance(a, b).backward()
    _sync(device)
    t = time.perf_counter()
    for _ in range(args.iters):
        chamfer_distance(a, b).backward()
    _sync(device)
    cd_s = (time.perf_counter() - t) / args.iters
    return {"batch": batch, "ms_per_step": step_s * 1e3, "samples_per_s": batch / step_s,
            "chamfer_fwd_bwd_ms": cd_s * 1e3, "peak_mem_mib": peak, "final_loss": float(out[0])}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="auto", help="auto | cpu | cuda[:N]")
    ap.add_argument("--batches", type=int, nargs="+", default=None,
                    help="batch sizes (default: 100 1000 on CUDA, 100 on CPU, where a step takes seconds)")
    ap.add_argument("--iters", type=int, default=50)
    ap.add_argument("--warmup", type=int, default=None, help="untimed steps first (default: 5 on CUDA, 1 on CPU)")
    ap.add_argument("--points", type=int, default=1024)
    ap.add_argument("--objects", type=int, default=3200, help="synthetic clouds to draw batches from")
    ap.add_argument("--kind", choices=["s", "v"], default="s")
    ap.add_argument("--bf16", action="store_true", help="bf16 autocast of the network (CUDA only)")
    ap.add_argument("--out", type=Path, default=Path("docs/results/bench_encoder.json"))
    args = ap.parse_args()

    device = resolve_device(args.device)
    cuda = device.type == "cuda"
    args.batches = args.batches or ([100, 1000] if cuda else [100])
    args.warmup = (5 if cuda else 1) if args.warmup is None else args.warmup
    gen = torch.Generator().manual_seed(0)
    clouds = synthetic_clouds(args.objects, args.points, gen).to(device)
    z_s = torch.randn(args.objects, 128, generator=gen).to(device) if args.kind == "v" else None
    data = Batches(args.kind, clouds, z_s=z_s)
    if device.type == "cuda":
        card = torch.cuda.get_device_name(device)
    else:
        card = f"cpu ({platform.processor() or platform.machine()}, {torch.get_num_threads()} threads, {os.cpu_count()} cores)"
    results = []
    for b in args.batches:
        r = bench_batch(b, args, device, data)
        results.append(r)
        print(f"batch {b:5d}: {r['ms_per_step']:8.2f} ms/step  {r['samples_per_s']:10.1f} samples/s  "
              f"chamfer fwd+bwd {r['chamfer_fwd_bwd_ms']:.2f} ms"
              + (f"  peak {r['peak_mem_mib']:.0f} MiB" if r["peak_mem_mib"] is not None else ""))
    at100 = next((r for r in results if r["batch"] == 100), None)
    record = {
        "tool": "tools/bench_encoder.py", "card": card, "device": str(device),
        "date": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        "versions": stack_versions(),
        "torch": torch.__version__,
        "config": {"kind": args.kind, "points": args.points, "feature_dim": 128, "iters": args.iters,
                   "warmup": args.warmup, "objects": args.objects, "bf16": bool(args.bf16 and device.type == "cuda"),
                   "optimizer": "Adam lr 5e-4"},
        "results": results,
        "paper_800k_iterations_hours": (800_000 * at100["ms_per_step"] / 3.6e6) if at100 else None,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(record, indent=1))
    print(f"wrote {args.out}" + (f"; 800K iterations at batch 100 ~ {record['paper_800k_iterations_hours']:.1f} h"
                                 if at100 else ""))


if __name__ == "__main__":
    main()

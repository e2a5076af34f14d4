"""Benchmark the trajectory reader: write a synthetic store, time the DataLoader in samples/s.

    python tools/bench_reader.py                      # 50 objects x 20 trajectories x 200 steps
    python tools/bench_reader.py --objects 5 --workers 0   # quick look

Data are random (the worst case for compression) except the time group, which is the real embedding.
Writes docs/results/bench_reader.json.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import tempfile
import time
from pathlib import Path

from provenance import cpu_model  # tools/provenance.py (the script's folder is on sys.path)

import numpy as np

from ugt import stack_versions
from ugt.data import TrajectoryDataset, TrajectoryWriter, make_loader, open_store, store_bytes

STATE_GROUPS = {"proprioception": ((167,), "float32"), "previous_action": ((24,), "float32"),
                "object_state": ((16,), "float32"), "hand_object_distance": ((36,), "float32"),
                "time": ((29,), "float32"), "action": ((24,), "float32"), "object_pose": ((7,), "float32")}


def time_embedding(steps: int) -> np.ndarray:
    t = np.arange(steps, dtype=np.float64)[:, None]
    div = np.exp(np.arange(0, 28, 2) * -np.log(10000.0) / 28)
    emb = np.empty((steps, 28))
    emb[:, 0::2], emb[:, 1::2] = np.sin(t * div), np.cos(t * div)
    return np.concatenate([t, emb], 1).astype(np.float32)


def episode_pool(rng, steps: int, size: int = 41) -> list[dict]:
    """Random episodes of STATE_GROUPS (the time group the real embedding), reused so that a write's timing
    excludes generating them; repeats lie megabytes apart, beyond what the compressor can match."""
    temb = time_embedding(steps)
    return [dict({k: rng.standard_normal((steps, *s), dtype=np.float32) for k, (s, _) in STATE_GROUPS.items()},
                 time=temb) for _ in range(size)]


def write_store(root: Path, pool: list[dict], objects: int, trajectories: int, chunk_steps: int = 8192,
                durable: bool = True) -> list[str]:
    """``objects`` x ``trajectories`` episodes from ``pool`` into a store at ``root``; the object ids."""
    ids = [f"obj{o:04d}" for o in range(objects)]
    with TrajectoryWriter(root, {"bench": True}, STATE_GROUPS, chunk_steps=chunk_steps, durable=durable) as w:
        for o, oid in enumerate(ids):
            for p in range(trajectories):
                w.add_episode(oid, p, pool[(o * trajectories + p) % len(pool)], teacher_hash=f"{o:064x}")
    return ids


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--objects", type=int, default=50)
    ap.add_argument("--trajectories", type=int, default=20)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--batch", type=int, default=32768)
    ap.add_argument("--chunk-steps", type=int, default=8192)
    ap.add_argument("--buffer-chunks", type=int, default=8)
    ap.add_argument("--workers", type=int, nargs="+", default=[0, 2])
    ap.add_argument("--epochs", type=int, default=3)
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "docs/results/bench_reader.json")
    args = ap.parse_args()

    rng = np.random.default_rng(0)
    tmp = tempfile.TemporaryDirectory(prefix="ugt-bench-reader-")
    root = Path(tmp.name) / "store"
    pool = episode_pool(rng, args.steps)
    t0 = time.perf_counter()
    write_store(root, pool, args.objects, args.trajectories, args.chunk_steps)
    write_s = time.perf_counter() - t0
    store = open_store(root)
    t0 = time.perf_counter()
    store.verify()
    verify_s = time.perf_counter() - t0
    nbytes = store_bytes(root)
    raw_per_step = sum(int(np.prod(s)) * np.dtype(d).itemsize for s, d in STATE_GROUPS.values())
    print(f"store: {store.steps} steps, {len(store.chunks)} chunks, {nbytes / store.steps:.0f} B/step on disk "
          f"({raw_per_step} raw), write {store.steps / write_s:,.0f} steps/s, verify {verify_s:.2f} s")

    cases = {}
    for workers in args.workers:
        ds = TrajectoryDataset(store, groups=list(STATE_GROUPS), batch_size=args.batch, buffer_chunks=args.buffer_chunks)
        ds.set_epoch(0)
        # one loader for every epoch, its workers kept, as the student's trainer reads (distill.make_batches):
        # the dataset moves to the next epoch's shuffle on each pass by itself
        loader = make_loader(ds, num_workers=workers, persistent_workers=workers > 0)
        per_epoch = []
        for epoch in range(args.epochs):
            t0, n = time.perf_counter(), 0
            for b in loader:
                n += len(b["action"])
            per_epoch.append(n / (time.perf_counter() - t0))
            assert n == store.steps, (n, store.steps)
        del loader
        # epoch 0 includes worker start-up; report the best of the rest (page cache warm in all epochs)
        best = max(per_epoch[1:] or per_epoch)
        cases[f"workers_{workers}"] = {"samples_per_s": round(best), "per_epoch": [round(x) for x in per_epoch]}
        print(f"workers={workers}: {best:,.0f} samples/s (epochs: {', '.join(f'{x:,.0f}' for x in per_epoch)})")

    result = {
        "machine": {"cpu": cpu_model(), "cores": os.cpu_count(), "python": platform.python_version(),
                    "note": "CPU cores shared with other jobs while measured"},
        "date": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        "versions": stack_versions(),
        "config": {"objects": args.objects, "trajectories": args.trajectories, "steps": args.steps,
                   "groups": {k: list(s) for k, (s, _) in STATE_GROUPS.items()}, "batch": args.batch,
                   "chunk_steps": args.chunk_steps, "buffer_chunks": args.buffer_chunks, "epochs": args.epochs,
                   "loader": "one DataLoader over all epochs, persistent workers (since session 18; new loader "
                             "and workers every epoch before)",
                   "data": "random float32 (time group: real embedding); page cache warm",
                   "writer": "durable=True (fsync), blosc-lz4 + shuffle"},
        "store_steps": store.steps, "chunks": len(store.chunks),
        "store_bytes_per_step": round(nbytes / store.steps, 1), "raw_bytes_per_step": raw_per_step,
        "write_steps_per_s": round(store.steps / write_s), "verify_s": round(verify_s, 3),
        "samples_per_s": {k: v["samples_per_s"] for k, v in cases.items()}, "cases": cases,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {args.out}")
    tmp.cleanup()


if __name__ == "__main__":
    main()

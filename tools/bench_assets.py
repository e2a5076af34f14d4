#!/usr/bin/env python
"""Time the build of the default object library on this machine; write docs/results/bench_assets.json.

    python tools/bench_assets.py                  # default preset, one worker per core, fresh temp folder
    python tools/bench_assets.py --preset tiny --out /tmp/lib --json /tmp/bench.json

The target is the whole default library (276 objects) in 600 s on a 2-core machine.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from collections import defaultdict
from datetime import datetime, timezone
from pathlib import Path

from provenance import cpu_model, git_commit  # tools/provenance.py (the script's folder is on sys.path)
from ugt import stack_versions

ROOT = Path(__file__).resolve().parents[1]
TARGET_S = 600.0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="default")
    ap.add_argument("--out", type=Path, default=None, help="library folder (default: a fresh temp folder, removed)")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--limit", type=int, default=None)
    ap.add_argument("--json", type=Path, default=ROOT / "docs" / "results" / "bench_assets.json")
    args = ap.parse_args(argv)

    from ugt.assets.config import load_library_config
    from ugt.assets.library import build_library
    from ugt.assets.process import COACD_FAST

    cfg = load_library_config(args.preset)
    workers = args.workers or cfg.workers or os.cpu_count() or 1
    tmp = None
    out = args.out
    if out is None:
        tmp = tempfile.TemporaryDirectory(prefix="ugt-bench-assets-")
        out = Path(tmp.name) / "library"
    load_before = os.getloadavg()
    t0 = time.perf_counter()
    result = build_library(cfg, out, preset=args.preset, workers=workers, limit=args.limit)
    total = time.perf_counter() - t0
    load_after = os.getloadavg()

    record = json.loads((out / "library.json").read_text())
    stage_sum: dict[str, float] = defaultdict(float)
    per_family: dict[str, list[float]] = defaultdict(list)
    pieces = []
    for o in record["objects"]:
        if o["id"] not in result.built:
            continue
        t = o.get("timings_s", {})
        for k, v in t.items():
            stage_sum[k] += v
        per_family[o["category"]].append(sum(t.values()))
        pieces.append(o["n_pieces"])
    n = max(len(result.built), 1)
    bench = {
        "benchmark": "ugt assets build (procedural object library)",
        "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "versions": stack_versions(),
        "git_commit": git_commit(short=True),
        "machine": {"cpu_model": cpu_model(), "cores": os.cpu_count(), "python": platform.python_version(),
                    "loadavg_before": [round(x, 2) for x in load_before],
                    "loadavg_after": [round(x, 2) for x in load_after],
                    "note": "cores shared with other jobs when the load average exceeds the core count"},
        "preset": args.preset,
        "config": cfg.model_dump(),
        "coacd_settings": COACD_FAST,
        "workers": workers,
        "limit": args.limit,
        "objects_planned": record["n_jobs"] if not args.limit else min(args.limit, record["n_jobs"]),
        "objects_built": len(result.built),
        "objects_skipped": len(result.skipped),
        "objects_failed": len(result.failed),
        "failures": [{"name": a, "reason": b} for a, b in result.failed],
        "total_seconds": round(total, 2),
        "seconds_per_object_wall": round(total / n, 3),
        # CPU seconds inside each stage, summed over workers: where the time goes.
        "cpu_seconds_by_stage": {k: round(v, 2) for k, v in sorted(stage_sum.items())},
        "cpu_seconds_per_object_by_stage": {k: round(v / n, 4) for k, v in sorted(stage_sum.items())},
        "cpu_seconds_per_object_by_family": {k: round(statistics.mean(v), 3) for k, v in sorted(per_family.items())},
        "decomposed_objects": sum(1 for p in pieces if p > 1),
        "pieces_total": sum(pieces),
        "target_seconds": TARGET_S,
        "pass": bool(total <= TARGET_S and len(result.failed) == 0 and len(result.built) + len(result.skipped) > 0),
    }
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(bench, indent=1) + "\n")
    print(result.summary().splitlines()[0])
    print(f"{total:.1f} s for {len(result.built)} objects on {os.cpu_count()} cores "
          f"({'PASS' if bench['pass'] else 'FAIL'} vs {TARGET_S:.0f} s); wrote {args.json}")
    if tmp is not None:
        tmp.cleanup()
    return 0 if bench["pass"] else 1


if __name__ == "__main__":
    sys.exit(main())

"""Two runs' teacher training curves side by side: each teacher's mean training success (rsl-rl's `/success`,
the fraction of finished episodes at the goal) over a window of iterations, in run A and run B, and how many
teachers are higher in A. One seed per run, so this says whether a change shows on every teacher, not by how much.

    python tools/compare_teacher_curves.py docs/results/teacher_curves.json \\
        docs/results/teacher_curves_h100_session17.json.gz --window 400 500 --window 0 225 \\
        --out docs/results/logs/teacher_curves_s18_vs_s17.log
"""

from __future__ import annotations

import argparse
import gzip
import json
from pathlib import Path

import numpy as np


def window_means(curves: dict, lo: int, hi: int, tag: str = "/success") -> dict[str, float | None]:
    """{teacher: mean of `tag` over iterations lo <= it < hi} (None where the run has no point there)."""
    out: dict[str, float | None] = {}
    for oid, c in curves["teachers"].items():
        it, v = np.asarray(c[tag]["iteration"]), np.asarray(c[tag]["value"], dtype=float)
        m = (it >= lo) & (it < hi)
        out[oid] = float(v[m].mean()) if m.any() else None
    return out


def compare(a: dict, b: dict, lo: int, hi: int, tol: float = 0.0005) -> dict:
    """Per teacher in both runs: A's and B's window means; counts of higher / lower / level (within tol) in A."""
    ma, mb = window_means(a, lo, hi), window_means(b, lo, hi)
    rows = {k: (ma[k], mb[k]) for k in sorted(set(ma) & set(mb)) if ma[k] is not None and mb[k] is not None}
    higher = [k for k, (x, y) in rows.items() if x > y + tol]
    lower = [k for k, (x, y) in rows.items() if x < y - tol]
    return {"window": [lo, hi], "rows": rows, "higher_in_a": higher, "lower_in_a": lower,
            "level": [k for k in rows if k not in higher and k not in lower]}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("a", type=Path, help="teacher_curves.json (or .json.gz) of run A (tools/session_results.py)")
    ap.add_argument("b", type=Path, help="teacher_curves.json of run B")
    ap.add_argument("--window", type=int, nargs=2, action="append", metavar=("FROM", "TO"),
                    help="iterations FROM <= it < TO (repeatable; default 0 to the end)")
    ap.add_argument("--out", type=Path, help="also write the table to this text file")
    args = ap.parse_args(argv)
    from ugt import UgtError

    runs = []
    for p in (args.a, args.b):
        try:
            raw = gzip.decompress(p.read_bytes()) if p.suffix == ".gz" else p.read_bytes()  # .json.gz: kept small
            runs.append(json.loads(raw))
        except (OSError, ValueError, EOFError) as exc:
            raise UgtError(f"cannot read teacher curves {p}: {exc}; pass a teacher_curves.json that "
                           "tools/session_results.py wrote") from None
    a, b = runs
    lines = [f"A: {args.a} ({a.get('card')}, {a.get('date')})", f"B: {args.b} ({b.get('card')}, {b.get('date')})"]
    for lo, hi in args.window or [(0, 10 ** 9)]:
        r = compare(a, b, lo, hi)
        lines.append(f"\ntraining success, mean over iterations {lo} <= it < {hi}")
        lines.append(f"{'teacher':18s} {'A':>7s} {'B':>7s}")
        lines += [f"{k:18s} {x:7.3f} {y:7.3f}" for k, (x, y) in r["rows"].items()]
        lines.append(f"higher in A: {len(r['higher_in_a'])}, lower: {len(r['lower_in_a'])} "
                     f"({' '.join(r['lower_in_a']) or '-'}), level (within 0.0005): {len(r['level'])}")
    text = "\n".join(lines) + "\n"
    print(text, end="")
    if args.out:
        from ugt.io import atomic_write_text

        atomic_write_text(args.out, text)


if __name__ == "__main__":
    main()

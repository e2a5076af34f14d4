"""Draw again the plots of archived results from the JSON committed beside them.

    python tools/replot.py docs/results/demo_h100_session35 docs/results/teacher_curves_h100_session35.json.gz

Archived leases keep their figures as JSON only (since session 38; every call to the GPU machine carries the
tracked tree, so 8 MB of old PNGs were 8 MB less for wheels and teachers). For each path, a folder searched
recursively or a file: `report.json` -> `report.png` (ugt.evaluation.report.plot_report), `diversity.json` ->
`diversity.png` (ugt.evaluation.diversity.plot_diversity), `teacher_curves*.json[.gz]` -> the same name with
`.png` (tools/session_results.py's plot). Each PNG is written beside its JSON, or under --out keeping the path
relative to the current folder. The archived PNGs are git-ignored, so a redraw is never committed by accident.
"""

from __future__ import annotations

import argparse
import gzip
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # session_results' teacher-curve plot


def _read(path: Path) -> dict:
    opener = gzip.open if path.suffix == ".gz" else open
    try:
        with opener(path, "rt") as f:
            return json.load(f)
    except (OSError, json.JSONDecodeError) as e:
        raise SystemExit(f"replot: {path} is not readable JSON ({e}); restore it with `git checkout -- {path}`")


def _png_name(path: Path) -> str:
    name = path.name.removesuffix(".gz").removesuffix(".json")
    return name + ".png"


def plots_under(path: Path) -> list[Path]:
    """The JSON files under path (or path itself) that have a plot."""
    if path.is_file():
        files = [path]
    elif path.is_dir():
        files = sorted(p for p in path.rglob("*") if p.is_file())
    else:
        raise SystemExit(f"replot: {path} does not exist; name a results folder or file, e.g. docs/results/demo")
    return [p for p in files if p.name in ("report.json", "diversity.json")
            or (p.name.startswith("teacher_curves") and p.name.endswith((".json", ".json.gz")))]


def replot(src: Path, out_root: Path | None = None) -> Path:
    """Draw src's plot; returns the PNG's path."""
    from ugt.evaluation.diversity import plot_diversity
    from ugt.evaluation.report import plot_report

    if out_root is None:
        dest_dir = src.parent
    else:
        try:
            dest_dir = out_root / src.parent.resolve().relative_to(Path.cwd().resolve())
        except ValueError:  # outside the current folder: its own folder's name
            dest_dir = out_root / src.parent.name
    dest_dir.mkdir(parents=True, exist_ok=True)
    dest = dest_dir / _png_name(src)
    data = _read(src)
    if src.name == "report.json":
        done = plot_report(data, dest)
    elif src.name == "diversity.json":
        done = plot_diversity(data, dest)
    else:
        from session_results import plot_teacher_curves

        plot_teacher_curves(data, dest)
        done = dest
    if done is None:
        raise SystemExit("replot: matplotlib is missing; install the project (`bash tools/setup.sh`)")
    return dest


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("paths", nargs="+", type=Path, help="result folders (searched recursively) or JSON files")
    ap.add_argument("--out", type=Path, default=None, help="write under this folder instead of beside each JSON")
    a = ap.parse_args(argv)
    todo = [f for p in a.paths for f in plots_under(p)]
    if not todo:
        raise SystemExit(f"replot: no report.json, diversity.json or teacher_curves*.json under {' '.join(map(str, a.paths))}")
    for i, f in enumerate(todo, 1):
        print(f"replot: [{i}/{len(todo)}] {replot(f, a.out)}")


if __name__ == "__main__":
    main()

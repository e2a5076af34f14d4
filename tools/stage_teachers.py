"""Teachers brought home from a lease (folders unpacked from tools/pack_actors.py's teacher_<id>.tar, or any
`ugt teach` folders), as carry parts for the next lease: DEST/c0, c1, ... (default .devteach, git-ignored), each
teacher one teacher_<id>.tar as pack_actors writes it (config.json, done.json, the newest checkpoint's actor),
each part under what one device call carries beside the tracked tree (64 MiB less the tracked tree less 1 MiB,
as tools/device_prep.sh cuts the wheel parts: in session 37 two 48.9 MiB parts no longer fit beside an 18.6 MiB tree).

    python tools/stage_teachers.py .devdata/teachers26

Then, back to back on the warm machine (it goes back after 30 s idle), one call per part:
    run("mkdir -p /tmp/teachers_in && cp .devteach/cK/*.tar /tmp/teachers_in/", carry=[".devteach/cK"])
and the lease's pipeline line with TEACHERS_FROM=/tmp/teachers_in (tools/device_session.sh).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

from pack_actors import actor_tar, finished  # tools/pack_actors.py (the script's folder is on sys.path)

ROOT = Path(__file__).resolve().parents[1]


def fail(msg: str):
    print(f"stage_teachers: {msg}", file=sys.stderr)
    sys.exit(2)


def part_kib_allowed(root: Path = ROOT) -> int:
    """KiB one part may hold: a device call carries 64 MiB, the tracked tree included; 1 MiB is left spare."""
    import subprocess

    names = subprocess.run(["git", "ls-files", "-z"], cwd=root, capture_output=True, check=True).stdout.split(b"\0")
    tracked = sum((root / n.decode()).stat().st_size for n in names if n and (root / n.decode()).is_file())
    return (64 * 2**20 - tracked) // 1024 - 1024


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("teachers", type=Path, help="a folder of teacher folders, each with done.json and a checkpoint")
    ap.add_argument("--dest", type=Path, default=ROOT / ".devteach", help="the parts' folder (emptied first)")
    ap.add_argument("--part-kib", type=int, default=None,
                    help="KiB a part holds at most (default: 64 MiB less the tracked tree less 1 MiB)")
    a = ap.parse_args()
    if not a.teachers.is_dir():
        fail(f"{a.teachers} is not a folder; pass the folder the teacher tars were unpacked into")
    if a.dest == ROOT / ".devteach":  # git-ignored, or the next device call would carry it whole
        exclude = ROOT / ".git" / "info" / "exclude"
        if "/.devteach/" not in (exclude.read_text().split() if exclude.is_file() else []):
            exclude.parent.mkdir(parents=True, exist_ok=True)
            with open(exclude, "a") as f:
                f.write("/.devteach/\n")
    with tempfile.TemporaryDirectory() as tmp:
        tars = []
        for d in sorted(p for p in a.teachers.iterdir() if p.is_dir()):
            if not finished(d):
                print(f"stage_teachers: {d} has no done.json or no checkpoint (unfinished): skipped", file=sys.stderr)
                continue
            tars.append(actor_tar(a.teachers, d.name, Path(tmp) / "scratch", Path(tmp) / "tars"))
        if not tars:
            fail(f"no finished teacher in {a.teachers}")
        part_kib = a.part_kib if a.part_kib is not None else part_kib_allowed()
        limit = part_kib * 1024
        big = max(tars, key=lambda t: t.stat().st_size)
        if big.stat().st_size > limit:  # checked before the old parts go: an error leaves them as they were
            fail(f"{big.name} is {big.stat().st_size / 2**20:.1f} MiB, more than one call's part "
                 f"({max(limit, 0) / 2**20:.1f} MiB beside the tracked tree); shrink the tracked tree or pass --part-kib")
        shutil.rmtree(a.dest, ignore_errors=True)
        part, used = 0, 0
        for t in sorted(tars, key=lambda t: -t.stat().st_size):
            size = t.stat().st_size
            if used and used + size > limit:
                part, used = part + 1, 0
            (a.dest / f"c{part}").mkdir(parents=True, exist_ok=True)
            shutil.move(t, a.dest / f"c{part}" / t.name)
            used += size
    parts = sorted(a.dest.iterdir())
    print(f"stage_teachers: {len(tars)} teachers in {len(parts)} part(s): "
          + "  ".join(f"{c} {len(list(c.iterdir()))} ({sum(f.stat().st_size for f in c.iterdir()) / 2**20:.1f} MiB)"
                      for c in parts))


if __name__ == "__main__":
    main()

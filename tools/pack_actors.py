"""Pack finished teachers for the trip home from a GPU lease, as actor-only teacher folders, one teacher_<id>.tar each.

    python tools/pack_actors.py --teachers RUN/teachers --out $OUT --sent W/actors_sent.txt --which all

Each tar holds <id>/config.json, <id>/done.json and <id>/model_<it>.pt with only the actor's weights (what
`ugt teach eval`, `ugt rollout` and `ugt dagger` load; ~8.5 MB at the paper's network, a quarter of the full
checkpoint), so `tar -xf teacher_<id>.tar -C DIR` at home gives a teachers folder those commands read.

A device call brings back at most 8 files and 64 MiB from $OUT (16 MiB a file): the teachers fill what the
files already there leave, best first by `ugt teach eval`'s success (``--which all``), or only the best and the
worst (``--which ends``, the default of tools/device_session.sh). Those packed are listed in ``--sent``, so the
next call on the same machine packs the next ones: 16 actors take 3-4 calls (``ONLY=pack`` runs no step).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tarfile
from pathlib import Path

MIB = 1 << 20


def finished(folder: Path) -> bool:
    """A teacher folder that can travel: done.json and a checkpoint (ugt.teachers.train's names and order)."""
    from ugt.teachers.train import DONE, newest_checkpoint

    return (folder / DONE).is_file() and newest_checkpoint(folder) is not None


def order(teachers: Path, which: str) -> list[str]:
    """Teacher ids to bring home, best first by eval success (then id); only finished folders."""
    evals = json.loads((teachers / "eval.json").read_text())["objects"]
    ids = sorted(evals, key=lambda k: (-float(evals[k]["success_rate"]), k))
    if which == "ends":
        ids = list(dict.fromkeys(ids[:1] + ids[-1:]))
    return [i for i in ids if finished(teachers / i)]


def actor_tar(teachers: Path, oid: str, scratch: Path, out: Path) -> Path:
    """out/teacher_<oid>.tar with config.json, done.json and an actor-only copy of the newest checkpoint."""
    import torch

    from ugt.teachers.train import CONFIG, DONE, load_checkpoint, newest_checkpoint

    src = teachers / oid
    ck = newest_checkpoint(src)
    state = load_checkpoint(ck)  # a damaged checkpoint is named; an actor-only one (from home) loads as well
    folder = scratch / oid
    folder.mkdir(parents=True, exist_ok=True)
    torch.save({"actor_state_dict": state["actor_state_dict"], "iter": state.get("iter"), "object_id": oid},
               folder / ck.name)
    tmp = scratch / f"teacher_{oid}.tar"  # built beside, moved in whole: the destination never holds a torn tar
    with tarfile.open(tmp, "w") as tar:
        for name in (CONFIG, DONE):
            tar.add(src / name, arcname=f"{oid}/{name}")
        tar.add(folder / ck.name, arcname=f"{oid}/{ck.name}")
    out.mkdir(parents=True, exist_ok=True)
    return Path(shutil.move(tmp, out / tmp.name))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--teachers", type=Path, required=True, help="the teachers folder of `ugt teach`, with eval.json")
    ap.add_argument("--out", type=Path, required=True, help="the folder the device call brings back ($OUT)")
    ap.add_argument("--sent", type=Path, required=True, help="the ids packed by earlier calls, one a line (appended)")
    ap.add_argument("--which", choices=("ends", "all"), default="ends", help="the best and the worst, or all")
    ap.add_argument("--scratch", type=Path, help="where the actor-only checkpoints are written (default: beside --sent)")
    ap.add_argument("--max-files", type=int, default=8, help="files a call brings back")
    ap.add_argument("--max-mib", type=float, default=64.0, help="MiB a call brings back")
    a = ap.parse_args()
    if not (a.teachers / "eval.json").is_file():
        sys.exit(f"pack_actors: {a.teachers}/eval.json is missing; run `ugt teach eval` first")
    sent = set(a.sent.read_text().split()) if a.sent.is_file() else set()
    todo = [i for i in order(a.teachers, a.which) if i not in sent]
    a.out.mkdir(parents=True, exist_ok=True)
    present = [p for p in a.out.iterdir() if p.is_file()]
    files_left, bytes_left = a.max_files - len(present), a.max_mib * MIB - sum(p.stat().st_size for p in present)
    packed = []
    for oid in todo:
        if files_left < 1:
            break
        tar = actor_tar(a.teachers, oid, a.scratch or a.sent.parent / "actors", a.out)
        if tar.stat().st_size > min(bytes_left, 16 * MIB):  # would not come back: the next call takes it
            tar.unlink()
            break
        files_left, bytes_left = files_left - 1, bytes_left - tar.stat().st_size
        packed.append(oid)
        with open(a.sent, "a") as f:
            f.write(oid + "\n")
    rest = len(todo) - len(packed)
    print(f"pack_actors: {len(packed)} teacher(s) packed ({' '.join(packed) or 'none'}); "
          f"{rest} left for the next call{' (ONLY=pack)' if rest else ''}")


if __name__ == "__main__":
    main()

"""The GPU machine's wheelhouse against pyproject.toml's pins.

shared/device/stage.sh downloads shared/device/wheels.txt's list (Newton 1.8 / MuJoCo 3.17, the stack this project
pinned until session 37) plus the specs it is given. tools/device_prep.sh gives it our pins (`--specs`), then prunes
the wheelhouse here: a wheel of a distribution that pyproject pins at another version goes, since two versions of
one distribution make the device's pip refuse the whole install (and MuJoCo 3's `mujoco` beside MuJoCo 4's
mujoco-core would both write the `mujoco` module).

    python tools/device_wheels.py --specs          # our exact pins, one line, for stage.sh
    python tools/device_wheels.py .devwhl/wheels   # prune; names what it removed; an error if a pin has no wheel
"""

from __future__ import annotations

import argparse
import re
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def normalize(name: str) -> str:
    """A distribution name as PEP 503 compares them (case and runs of - _ . do not matter)."""
    return re.sub(r"[-_.]+", "-", name).lower()


def pins(pyproject: Path) -> dict[str, str]:
    """The dependencies pyproject pins exactly (name==version), by normalized name."""
    deps = tomllib.loads(pyproject.read_text())["project"]["dependencies"]
    out = {}
    for d in deps:
        m = re.fullmatch(r"\s*([A-Za-z0-9][A-Za-z0-9._-]*)\s*==\s*([^\s;,]+)\s*", d)
        if m:
            out[normalize(m.group(1))] = m.group(2)
    return out


def wheel_dist(filename: str) -> tuple[str, str]:
    """(normalized distribution name, version) of a wheel file name: {dist}-{version}(-{build})?-{py}-{abi}-{plat}.whl."""
    parts = filename[: -len(".whl")].split("-")
    if not filename.endswith(".whl") or len(parts) < 5:
        raise ValueError(f"{filename} is not a wheel file name")
    return normalize(parts[0]), parts[1]


def prune(wheelhouse: Path, pinned: dict[str, str]) -> list[str]:
    """Remove the wheels of pinned distributions at another version; return their names. Raises ValueError where a
    pin has no wheel left or a distribution still has two versions (nothing is removed then)."""
    wheels = sorted(p for p in wheelhouse.iterdir() if p.name.endswith(".whl"))
    drop, keep = [], {}
    for w in wheels:
        name, version = wheel_dist(w.name)
        if name in pinned and version != pinned[name]:
            drop.append(w)
        else:
            keep.setdefault(name, []).append(w.name)
    missing = sorted(f"{n}=={v}" for n, v in pinned.items() if n not in keep)
    twice = sorted(f"{n}: {', '.join(ws)}" for n, ws in keep.items() if len(ws) > 1)
    if missing:
        raise ValueError(f"no wheel in {wheelhouse} for {', '.join(missing)}: pass them to stage.sh")
    if twice:
        raise ValueError(f"two versions of one distribution in {wheelhouse} ({'; '.join(twice)}): pin one in pyproject.toml")
    for w in drop:
        w.unlink()
    return [w.name for w in drop]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("wheelhouse", type=Path, nargs="?", help="the folder of wheels to prune (.devwhl/wheels)")
    ap.add_argument("--specs", action="store_true", help="print pyproject's exact pins, space-separated, and exit")
    ap.add_argument("--pyproject", type=Path, default=ROOT / "pyproject.toml")
    a = ap.parse_args(argv)
    pinned = pins(a.pyproject)
    if a.specs:
        print(" ".join(f"{n}=={v}" for n, v in sorted(pinned.items())))
        return 0
    if a.wheelhouse is None or not a.wheelhouse.is_dir():
        print(f"device_wheels: {a.wheelhouse} is not a folder; pass the wheelhouse stage.sh filled (.devwhl/wheels)",
              file=sys.stderr)
        return 2
    try:
        dropped = prune(a.wheelhouse, pinned)
    except ValueError as e:
        print(f"device_wheels: {e}", file=sys.stderr)
        return 2
    print(f"device_wheels: {len(dropped)} wheel(s) not at pyproject's pins removed"
          + (f": {', '.join(dropped)}" if dropped else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())

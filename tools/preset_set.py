"""A config (preset or YAML file) with some keys set, written to a new file and validated as a whole: how a GPU
lease runs one variant of the demo without a committed file per variant (`tools/device_session.sh`'s
PRESET_SET). Keys are dotted paths into the YAML, values are YAML scalars or flow collections.

    python tools/preset_set.py configs/demo_lease.yaml teach.env.reward.lift_cap=0.1 --out /tmp/liftcap.yaml

An unknown key or a bad value is the config loader's one-line error, and no file is written.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def apply_sets(data: dict, sets: list[str]) -> dict:
    """``data`` (not changed) with each ``a.b.c=value`` set; mappings on the path are created where missing."""
    import yaml

    from ugt import UgtError

    # a JSON round trip: YAML aliases (smoke's `teach.env: *smoke_env`) become copies, so a set reaches only its key
    out = json.loads(json.dumps(data))
    for item in sets:
        key, sep, raw = item.partition("=")
        parts = key.split(".")
        if not sep or not all(parts):
            raise UgtError(f"'{item}' is not KEY=VALUE with a dotted KEY (e.g. teach.env.reward.lift_cap=0.1)")
        try:
            value = yaml.safe_load(raw)
        except yaml.YAMLError:
            raise UgtError(f"'{item}': the value is not YAML; quote it or fix it") from None
        node = out
        for i, p in enumerate(parts[:-1]):
            nxt = node.setdefault(p, {})
            if not isinstance(nxt, dict):
                raise UgtError(f"'{item}': {'.'.join(parts[:i + 1])} is a value, not a section")
            node = nxt
        node[parts[-1]] = value
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("preset", help="smoke | demo | paper | a YAML file")
    p.add_argument("sets", nargs="+", metavar="KEY=VALUE")
    p.add_argument("--out", type=Path, required=True, help="the YAML file to write")
    a = p.parse_args(argv)
    import yaml

    from ugt import UgtError
    from ugt.config import read_yaml, validate_config
    from ugt.io import atomic_write_text

    tmp = a.out.with_name(f".{a.out.name}.check.yaml")
    try:
        _, data = read_yaml(a.preset)
        text = yaml.safe_dump(apply_sets(data, a.sets), sort_keys=False)
        tmp.parent.mkdir(parents=True, exist_ok=True)
        tmp.write_text(text)
        validate_config(tmp)
        atomic_write_text(a.out, f"# {a.preset} with {' '.join(a.sets)} (tools/preset_set.py)\n" + text)
    except UgtError as e:
        print(f"preset_set: error: {str(e).replace(str(tmp), f'{a.preset} with {a.sets}')}", file=sys.stderr)
        return 2
    finally:
        tmp.unlink(missing_ok=True)
    print(f"preset_set: {a.out}: {a.preset} with {', '.join(a.sets)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

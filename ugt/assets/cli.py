"""``ugt assets``: convert the hand, build or import an object library, summarise one."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("assets", help="convert the Shadow Hand and build/import/inspect object libraries")
    a = p.add_subparsers(dest="assets_command", metavar="ACTION", required=True)

    h = a.add_parser("hand", help="convert the OpenAI Shadow Hand MJCF (gymnasium-robotics) into a USD asset")
    h.add_argument("--out", type=Path, required=True, help="output folder (hand.usda, LICENSE.md, report)")
    h.set_defaults(func=_hand)

    b = a.add_parser("build", help="build a procedural object library (default: the embedded one)")
    b.add_argument("--preset", default="default", help="library preset in configs/libraries (default: default)")
    b.add_argument("--config", default=None, help="a library YAML file instead of a preset")
    b.add_argument("--out", type=Path, required=True, help="library folder; re-running resumes")
    b.add_argument("--workers", type=int, default=None, help="processes (default: one per core)")
    b.add_argument("--limit", type=int, default=None, help="build only the first N objects (quick looks)")
    b.add_argument("--object-timeout", type=int, default=None, metavar="S",
                   help="seconds one object may take before its worker is killed and it is listed as failed "
                        "(default 900; 0 = no limit)")
    b.set_defaults(func=_build)

    i = a.add_parser("import", help="import a folder of meshes or a UniDexGrasp++ / DexGraspNet dataset")
    i.add_argument("path", type=Path, help="dataset folder")
    i.add_argument("--out", type=Path, required=True, help="library folder; re-running resumes")
    i.add_argument("--format", choices=["auto", "meshes", "unidexgrasp", "dexgraspnet"], default="auto",
                   help="dataset layout (default: detect)")
    i.add_argument("--workers", type=int, default=None, help="processes (default: one per core)")
    i.add_argument("--limit", type=int, default=None, help="import only the first N objects")
    i.add_argument("--object-timeout", type=int, default=None, metavar="S",
                   help="seconds one mesh may take before its worker is killed and it is listed as failed "
                        "(default 900; 0 = no limit)")
    i.set_defaults(func=_import)

    n = a.add_parser("info", help="summarise a library: counts per split and category, sizes")
    n.add_argument("library", type=Path, help="library folder (holding library.json)")
    n.add_argument("--json", action="store_true", help="print the summary as JSON")
    n.set_defaults(func=_info)


def _hand(args) -> int:
    from ugt.assets.hand import convert_hand

    report = convert_hand(args.out)
    print(report)
    return 0


def _build(args) -> int:
    from ugt.assets.config import load_library_config
    from ugt.assets.library import DEFAULT_OBJECT_TIMEOUT_S, build_library

    cfg = load_library_config(args.preset, args.config)
    timeout = DEFAULT_OBJECT_TIMEOUT_S if args.object_timeout is None else args.object_timeout
    result = build_library(cfg, args.out, preset=args.preset if not args.config else str(args.config),
                           workers=args.workers, limit=args.limit, timeout_s=timeout)
    return _report(result)


def _import(args) -> int:
    from ugt.assets.library import DEFAULT_OBJECT_TIMEOUT_S, import_library

    timeout = DEFAULT_OBJECT_TIMEOUT_S if args.object_timeout is None else args.object_timeout
    result = import_library(args.path, args.out, fmt=args.format, workers=args.workers, limit=args.limit,
                            timeout_s=timeout)
    return _report(result)


def _report(result) -> int:
    """The build's summary; a library without one usable object is an error (its reasons are listed)."""
    import sys

    from ugt import UgtError

    if result.exit_code() == 0:
        print(result.summary())
        return 0
    print(result.summary(), file=sys.stderr)
    raise UgtError(f"no usable object in {result.library_dir} ({len(result.failed)} failed, reasons above); "
                   "fix or replace those meshes, then re-run the same command: it resumes")


def _info(args) -> int:
    from ugt.assets.library import library_info

    print(library_info(args.library, as_json=args.json))
    return 0

"""The ``ugt`` command line: one sub-command per pipeline stage.

Each stage module exposes ``register(subparsers)`` adding its sub-command with ``--help``; the
handler it sets as ``func`` returns an exit code. A UgtError, or an OSError on a file (a full disk), prints one
line and exits 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from ugt import UgtError, __version__, stack_versions

# Stage modules in data-flow order; each registers its own sub-command(s).
STAGES = [
    "ugt.assets.cli",
    "ugt.sim.cli",
    "ugt.teachers.cli",
    "ugt.data.cli",
    "ugt.encoders.cli",
    "ugt.student.cli",
    "ugt.evaluation.cli",
    "ugt.pipeline",
]


def version_line() -> str:
    """``ugt 0.1.0 (newton 1.9.0, mujoco-warp 4.1.0, ..., python 3.12.3)``: ugt and the stack it runs on."""
    stack = ", ".join(f"{name} {version or 'not installed'}" for name, version in stack_versions().items())
    return f"ugt {__version__} ({stack})"


class _PrintVersion(argparse.Action):
    """``--version`` as one unwrapped line (argparse's own action wraps it at the terminal's width)."""

    def __init__(self, option_strings, dest, **kwargs):
        super().__init__(option_strings, dest, nargs=0, help="print ugt's version and its stack's, then exit")

    def __call__(self, parser, namespace, values, option_string=None):
        print(version_line())
        parser.exit()


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ugt",
        description="UniGraspTransformer on Newton: assets -> sim -> teachers -> trajectories -> encoders -> student -> eval",
    )
    parser.add_argument("--version", action=_PrintVersion)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in STAGES:
        importlib.import_module(name).register(sub)
    return parser


def _quiet_warp() -> None:
    """Warp prints a line per compiled module; the CLI shows progress bars instead."""
    try:
        import warp as wp

        wp.config.quiet = True
        wp.config.log_level = max(wp.config.log_level, wp.LOG_WARNING)  # no line per loaded module
    except ImportError:  # a broken install is reported by whichever stage needs warp
        pass


def error_line(exc: UgtError) -> str:
    """The one line of a UgtError. One raised in a DataLoader worker (the student's trajectory reader meeting a
    damaged chunk) comes back as torch's "Caught UgtError in DataLoader worker process N. Original Traceback
    ..." text, whose last line ends with the original message: that line, not the worker's traceback."""
    text = str(exc)
    if "\nOriginal Traceback" in text:
        _, sep, message = text.rstrip().splitlines()[-1].partition("UgtError: ")
        if sep:
            return message
    return text


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    _quiet_warp()
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    try:
        return int(args.func(args) or 0)
    except UgtError as exc:
        print(f"ugt: error: {error_line(exc)}", file=sys.stderr)
        return 2
    except OSError as exc:  # a full disk, a read-only folder, a file gone: one line naming the file
        if exc.filename is None:
            raise  # not about a file: a bug, keep its traceback
        from ugt.io import os_error_line

        print(f"ugt: error: {os_error_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("ugt: interrupted; re-run the same command to resume", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())

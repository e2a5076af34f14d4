"""The text logs of the CPU measurement tools (``docs/results/logs/*_cpu.log``): a header line naming the machine,
Warp and the command, result lines printed as they come, and the file written atomically at the end."""

from __future__ import annotations

import platform
from pathlib import Path


class CpuLog:
    def __init__(self, header: str):
        import warp as wp

        self.lines = [f"# {platform.node()} {platform.processor() or platform.machine()} (CPU), "
                      f"warp {wp.__version__}; {header}"]

    def add(self, line: str, echo: bool = True) -> None:
        self.lines.append(line)
        if echo:
            print(line, flush=True)

    def write(self, out: Path) -> None:
        from ugt.io import atomic_write_text

        out.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out, "\n".join(self.lines) + "\n")

    @classmethod
    def save(cls, out: Path | None, tool: str, argv, lines: list[str]) -> None:
        """Where ``out`` is given, the log of a tool's run: the header names ``tools/<tool>.py`` and its arguments
        (``argv``, or the command line's where None), then ``lines`` (already printed)."""
        if out is None:
            return
        import sys

        log = cls(" ".join([f"python tools/{tool}.py", *(sys.argv[1:] if argv is None else argv)]))
        for text in lines:
            log.add(text, echo=False)
        log.write(out)

"""Atomic file writes, used by every stage that writes results or checkpoints.

A file is written to a temporary name beside its target and moved into place with one ``os.replace``, so a
reader (or a resumed run) sees the old file or the new one, never a torn one; a failed write (a full disk)
removes the temporary file and re-raises. ``durable`` also fsyncs the file and its folder, for stores
whose manifest must survive a power cut, not only a killed process.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Callable


def fsync_path(path: Path) -> None:
    """fsync a file or folder by path (folders: so a rename inside it is on disk)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write(path: str | Path, write: Callable[[Any], None], mode: str = "wb", durable: bool = False) -> None:
    """Call ``write(file)`` on a temporary file beside ``path``, then move it into place."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, mode) as f:
            write(f)
            if durable:
                f.flush()
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    if durable:
        fsync_path(path.parent)


def atomic_write_text(path: str | Path, text: str, durable: bool = False) -> None:
    atomic_write(path, lambda f: f.write(text), "w", durable)


def atomic_write_json(path: str | Path, data: Any, durable: bool = False, **dumps: Any) -> None:
    atomic_write_text(path, json.dumps(data, **({"indent": 1} | dumps)), durable)


def atomic_save_npy(path: str | Path, array) -> None:
    import numpy as np

    atomic_write(path, lambda f: np.save(f, array))


def atomic_torch_save(path: str | Path, obj: Any) -> None:
    import torch

    atomic_write(path, lambda f: torch.save(obj, f))

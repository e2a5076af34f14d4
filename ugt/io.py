"""Atomic file writes, used by every stage that writes results or checkpoints.

A file is written to a temporary name beside its target and moved into place with one ``os.replace``, so a
reader (or a resumed run) sees the old file or the new one, never a torn one; a failed write (a full disk)
removes the temporary file and raises an OSError that names the target file (the CLI prints it as one line
with the fix, ``os_error_line``).
``durable`` also fsyncs the file and its folder, for stores whose manifest must survive a power cut, not only a
killed process. torch and numpy payloads are serialised in memory first: a short write then fails as the
OSError of one ``write`` (torch's zip writer otherwise reports a full disk as "unexpected pos" and numpy's as
"N requested and M written", neither naming the file).
"""

from __future__ import annotations

import errno
import io
import json
import os
from pathlib import Path
from typing import Any, Callable

_NO_SPACE = (errno.ENOSPC, errno.EDQUOT, errno.EFBIG)  # a full disk, a quota, a file-size limit
_NOT_WRITABLE = (errno.EACCES, errno.EPERM, errno.EROFS)


def os_error_fix(exc: OSError) -> str:
    """What to do about a failed file operation, from its errno."""
    if exc.errno in _NO_SPACE:
        return "free disk space (or raise the limit), then re-run the same command: it resumes"
    if exc.errno in _NOT_WRITABLE:
        return "make it writable or choose another output folder"
    if exc.errno == errno.ENOENT:
        return "check the path"
    return "check the path and the disk"


def os_error_line(exc: OSError, path: str | Path | None = None) -> str:
    """One line for an OSError on a file: the file, what the OS said and what to do (the CLI prints it)."""
    return f"{path or exc.filename}: {exc.strerror or str(exc)}; {os_error_fix(exc)}"


def named_os_error(exc: OSError, path: str | Path) -> OSError:
    """``exc`` as an OSError naming ``path`` (same errno, so the same subclass): a failed ``write`` names no file."""
    return OSError(exc.errno, exc.strerror or str(exc), str(path))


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
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise named_os_error(exc, path) from exc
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

    buf = io.BytesIO()
    np.save(buf, array)
    atomic_write(path, lambda f: f.write(buf.getbuffer()))


def atomic_torch_save(path: str | Path, obj: Any) -> None:
    import torch

    buf = io.BytesIO()
    torch.save(obj, buf)
    atomic_write(path, lambda f: f.write(buf.getbuffer()))

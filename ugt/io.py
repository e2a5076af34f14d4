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

import contextlib
import errno
import io
import json
import os
from pathlib import Path
from typing import Any, Callable, Sequence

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
    if exc.errno == errno.EEXIST:  # mkdir over a file: the usual cause is --out naming a file
        return "a file is there where a folder is expected: pass a folder path (or move the file away)"
    if exc.errno == errno.ENOTDIR:
        return "a part of the path is a file, not a folder: pass a folder path"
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


def atomic_save_npz(path: str | Path, arrays: dict, compressed: bool = False) -> None:
    """``np.savez`` (``compressed``: ``np.savez_compressed``) of ``arrays``, serialised in memory first."""
    import numpy as np

    buf = io.BytesIO()
    (np.savez_compressed if compressed else np.savez)(buf, **arrays)
    atomic_write(path, lambda f: f.write(buf.getbuffer()))


def atomic_save_figure(path: str | Path, fig) -> None:
    """A matplotlib figure as a PNG, rendered in memory and then written atomically (a full disk leaves no torn
    PNG); the figure is closed."""
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    try:
        fig.savefig(buf, format="png")
    finally:
        plt.close(fig)
    atomic_write(path, lambda f: f.write(buf.getbuffer()))


def atomic_torch_save(path: str | Path, obj: Any) -> None:
    import torch

    buf = io.BytesIO()
    torch.save(obj, buf)
    atomic_write(path, lambda f: f.write(buf.getbuffer()))


def out_folder(out: str | Path, fix: str = "pass another --out") -> Path:
    """``--out`` as a Path, or a UgtError where a file is already there (checked before anything is written, so
    every stage words it the same way: the path, what is wrong, ``fix``)."""
    from ugt import UgtError

    out = Path(out)
    if out.exists() and not out.is_dir():
        raise UgtError(f"--out {out} is a file, not a folder; {fix}")
    return out


def make_out_folder(out: str | Path, what: str = "") -> Path:
    """Create ``--out`` (and its parents) once every input is checked, or a UgtError naming it and the reason
    (``what``: e.g. "output folder ", put before the path)."""
    from ugt import UgtError

    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UgtError(f"cannot create {what}{out} ({exc.strerror}); pass a writable --out") from None
    return out


# ---- reading what the stages wrote: a damaged or foreign file is bad input (one line), not a traceback

def error_detail(exc: BaseException, limit: int = 120) -> str:
    """The first line of ``exc``'s message, cut to ``limit`` characters ("" where it has none): the part of a
    library's error that fits in a one-line message."""
    lines = str(exc).strip().splitlines()
    detail = lines[0] if lines else ""
    return detail if len(detail) <= limit else detail[:limit - 3] + "..."


def _unreadable(path: Path, what: str, fix: str, exc: BaseException):
    from ugt import UgtError

    detail = error_detail(exc, 100)
    return UgtError(f"{path}: not a readable {what} ({type(exc).__name__}{': ' + detail if detail else ''}); {fix}")


@contextlib.contextmanager
def saved_state_fits(path: str | Path, does_not_fit: str, fix: str):
    """Loading saved state into a model or optimiser inside the block (``load_state_dict``, rsl-rl's
    ``alg.load``): a failure because the state is another network's becomes one line,
    ``"{path}: {does_not_fit} ({detail}); {fix}"``."""
    from ugt import UgtError

    try:
        yield
    except (RuntimeError, KeyError, ValueError, TypeError, AttributeError, IndexError) as exc:
        raise UgtError(f"{path}: {does_not_fit} ({error_detail(exc) or type(exc).__name__}); {fix}") from None


def read_json(path: str | Path, what: str, fix: str, kind: type | None = dict) -> Any:
    """The content of a JSON file that a stage wrote (``what``: e.g. "teacher config"), or a UgtError naming the
    file and ``fix`` where it is missing, not UTF-8, not JSON, or not of ``kind`` (None: any JSON value)."""
    from ugt import UgtError

    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise UgtError(f"{path}: missing {what}; {fix}") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise _unreadable(path, what, fix, exc) from None
    if kind is not None and not isinstance(data, kind):
        want = {dict: "a JSON object", list: "a JSON list"}.get(kind, kind.__name__)
        raise UgtError(f"{path}: a {what} must be {want}, not {type(data).__name__}; {fix}")
    return data


def require_keys(data: dict, keys, path: str | Path, what: str, fix: str) -> dict:
    """``data`` (read from ``path``) if it has every key in ``keys``, else a UgtError naming the first missing."""
    from ugt import UgtError

    for k in keys:
        if k not in data:
            raise UgtError(f"{path}: this {what} has no {k!r}; {fix}")
    return data


def load_torch(path: str | Path, what: str, fix: str, keys: Sequence[str] | None = None, **kwargs: Any) -> Any:
    """``torch.load(path, **kwargs)`` for a checkpoint a stage wrote, or a UgtError naming the file and ``fix``
    where it is missing, truncated or not a torch file; with ``keys`` (a sequence, even empty), also where it is
    not a dict holding every one of them."""
    import torch

    from ugt import UgtError

    path = Path(path)
    if not path.is_file():
        raise UgtError(f"{path}: missing {what}; {fix}")
    try:
        saved = torch.load(path, **kwargs)
    except OSError as exc:
        if exc.filename is not None:
            raise  # the OS refused the file itself (permissions): the CLI prints it, naming the file
        raise _unreadable(path, what, fix, exc) from None  # torch's zip reader on a truncated file: bare EINVAL
    except Exception as exc:  # noqa: BLE001 - unpickling damaged bytes raises almost any type (even OverflowError)
        raise _unreadable(path, what, fix, exc) from None
    if keys is None:
        return saved
    if not isinstance(saved, dict):
        raise UgtError(f"{path}: a {what} must hold a dict, not {type(saved).__name__}; {fix}")
    return require_keys(saved, keys, path, what, fix)


def load_npy(path: str | Path, what: str, fix: str, **kwargs: Any):
    """``np.load(path, **kwargs)`` for an array file a stage wrote, or a UgtError naming the file and ``fix``
    where it is missing, truncated or not a numpy file. A ``.npz`` is returned loaded (a dict of arrays)."""
    import numpy as np

    from ugt import UgtError

    path = Path(path)
    if not path.is_file():
        raise UgtError(f"{path}: missing {what}; {fix}")
    try:
        out = np.load(path, **kwargs)
        if isinstance(out, np.lib.npyio.NpzFile):
            with out:
                return {k: out[k] for k in out.files}
        return out
    except Exception as exc:  # noqa: BLE001 - a damaged header, zip member (zlib, CRC) or pickle: any type
        raise _unreadable(path, what, fix, exc) from None


def csv_rows(path: Path) -> list[dict]:
    """The rows of a CSV file with a header line (a training log.csv) as dicts of strings; [] where it is missing."""
    import csv

    if not Path(path).is_file():
        return []
    with open(path, newline="") as f:
        return list(csv.DictReader(f))

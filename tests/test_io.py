"""Atomic writes: a failed write leaves the previous file and no temporary file."""

import errno
import json

import pytest

from ugt.io import atomic_write, atomic_write_json


def test_atomic_write_keeps_old_file_on_failure(tmp_path):
    path = tmp_path / "result.json"
    atomic_write_json(path, {"a": 1})

    def full_disk(f):
        f.write("{\"a\": ")
        raise OSError(errno.ENOSPC, "No space left on device")

    with pytest.raises(OSError, match="No space"):
        atomic_write(path, full_disk, mode="w")
    assert json.loads(path.read_text()) == {"a": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["result.json"]
    atomic_write_json(path, {"a": 2}, durable=True)
    assert json.loads(path.read_text()) == {"a": 2}

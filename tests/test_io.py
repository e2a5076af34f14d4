"""Atomic writes: a failed write leaves the previous file and no temporary file, and says so in one line."""

import errno
import json
import os
import resource
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from ugt import UgtError
from ugt.io import atomic_write, atomic_write_json, os_error_line

ROOT = Path(__file__).resolve().parents[1]


def test_atomic_write_keeps_old_file_on_failure(tmp_path):
    path = tmp_path / "result.json"
    atomic_write_json(path, {"a": 1})

    def full_disk(f):
        f.write("{\"a\": ")
        raise OSError(errno.ENOSPC, "No space left on device")

    with pytest.raises(OSError, match="No space left on device") as exc:
        atomic_write(path, full_disk, mode="w")
    assert exc.value.errno == errno.ENOSPC and exc.value.filename == str(path)  # the target, not the temporary
    assert os_error_line(exc.value) == (f"{path}: No space left on device; free disk space (or raise the limit), "
                                        "then re-run the same command: it resumes")
    assert json.loads(path.read_text()) == {"a": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["result.json"]
    atomic_write_json(path, {"a": 2}, durable=True)
    assert json.loads(path.read_text()) == {"a": 2}


def _file_size_limit(limit_bytes: int):
    """preexec_fn: the kernel refuses writes past ``limit_bytes`` per file (EFBIG), as a full disk refuses them
    (ENOSPC); SIGXFSZ ignored so that the write fails instead of killing the process."""
    def apply():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes))
    return apply


def test_a_write_the_os_refuses_keeps_the_old_checkpoint_and_names_the_file(tmp_path):
    # Real short writes (no fault injection): torch's zip writer and numpy's file writer would report them as
    # "unexpected pos" / "N requested and M written", naming no file; ugt.io serialises in memory first.
    (tmp_path / "model.pt").write_bytes(b"old checkpoint")
    (tmp_path / "cloud.npy").write_bytes(b"old cloud")
    code = """
import sys, numpy as np, torch
from ugt.io import atomic_save_npy, atomic_torch_save
d = sys.argv[1]
for save, name, obj in ((atomic_torch_save, "model.pt", {"w": torch.zeros(100_000)}),
                        (atomic_save_npy, "cloud.npy", np.zeros((1024, 3), np.float32))):
    try:
        save(f"{d}/{name}", obj)
        print("wrote", name)
    except OSError as exc:
        print(exc.errno, exc.filename)
"""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True, text=True, env=env,
                         preexec_fn=_file_size_limit(4096), timeout=120)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.strip().splitlines()
    assert lines == [f"{errno.EFBIG} {tmp_path / n}" for n in ("model.pt", "cloud.npy")]
    assert (tmp_path / "model.pt").read_bytes() == b"old checkpoint"  # the previous file is untouched
    assert (tmp_path / "cloud.npy").read_bytes() == b"old cloud"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cloud.npy", "model.pt"]  # no temporary file left


def test_a_library_object_that_cannot_be_written_fails_with_the_reason_and_leaves_no_folder(tmp_path):
    cli = [sys.executable, "-m", "ugt.cli", "assets", "build", "--preset", "default", "--limit", "1",
           "--out", str(tmp_path / "lib")]
    out = subprocess.run(cli, capture_output=True, text=True, env=dict(os.environ, PYTHONPATH=str(ROOT)),
                         preexec_fn=_file_size_limit(4096), timeout=300)
    text = out.stdout + out.stderr
    assert f"failed box_000: writing {tmp_path / 'lib' / 'objects' / 'box_000'}: File too large; free disk" in text, text
    assert list((tmp_path / "lib" / "objects").iterdir()) == []  # neither the object nor its temporary folder


def test_the_cli_reports_a_refused_checkpoint_write_in_one_line(tmp_path):
    lib = tmp_path / "lib"
    build = [sys.executable, "-m", "ugt.cli", "assets", "build", "--preset", "default", "--limit", "2", "--out", str(lib)]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    assert subprocess.run(build, capture_output=True, env=env, timeout=300).returncode == 0
    out_dir = tmp_path / "enc"
    cli = [sys.executable, "-m", "ugt.cli", "encoder", "train", "--kind", "s", "--library", str(lib), "--preset", "smoke",
           "--out", str(out_dir)]
    out = subprocess.run(cli, capture_output=True, text=True, env=env, preexec_fn=_file_size_limit(8192), timeout=600)
    assert out.returncode == 2, out.stderr
    assert out.stderr.strip().splitlines()[-1] == (f"ugt: error: {out_dir / 'checkpoint.pt'}: File too large; free disk "
                                                   "space (or raise the limit), then re-run the same command: it resumes")
    assert "Traceback" not in out.stderr
    assert sorted(p.name for p in out_dir.iterdir()) == ["log.csv"]  # no checkpoint, no temporary file


def test_a_student_log_row_the_os_refuses_names_the_log(tmp_path):
    # the student's log.csv is a stream, not an atomic file: its refused row must still name the file
    code = """
import sys
from ugt.student import StudentConfig, build_model, synthetic_batches, train_student
cfg = StudentConfig(d_model=32, heads=2, blocks=1, ffn=64, head_dims=[32], batch_size=8, steps=400, log_every=1,
                    checkpoint_every=100000, warmup=1, device="cpu")
try:
    train_student(build_model(cfg), synthetic_batches(cfg.groups, cfg.batch_size), cfg, sys.argv[1], progress=False)
except OSError as exc:
    print(exc.errno, exc.filename)
"""
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True, text=True,
                         env=dict(os.environ, PYTHONPATH=str(ROOT)), preexec_fn=_file_size_limit(4096), timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == f"{errno.EFBIG} {tmp_path / 'log.csv'}"
    assert not (tmp_path / "checkpoint.pt").exists()  # the run stopped at the refused row


def test_damaged_files_become_one_line_naming_them(tmp_path):
    import numpy as np
    import torch

    from ugt import UgtError
    from ugt.io import load_npy, load_torch, os_error_fix, read_json, require_keys

    import random

    junk = tmp_path / "junk"
    readers = (lambda p: read_json(p, "teacher config", "re-train it"),
               lambda p: load_torch(p, "teacher config", "re-train it", weights_only=False),
               lambda p: load_npy(p, "teacher config", "re-train it"))
    # Seeded garbage, and a pickle whose length field overflows: unpickling damaged bytes raises almost any
    # exception type (an os.urandom file once made torch.load raise OverflowError), each must be the one line.
    overflow = b"\x80\x04\x8e" + (2 ** 63).to_bytes(8, "little")  # BINBYTES8 of 2**63 bytes
    for junk_bytes in [random.Random(seed).randbytes(2000) for seed in range(32)] + [overflow]:
        junk.write_bytes(junk_bytes)
        for read in readers:
            with pytest.raises(UgtError, match=rf"^{junk}: not a readable teacher config \(\w+.*\); re-train it$"):
                read(junk)
    for read in readers:
        with pytest.raises(UgtError, match=rf"^{tmp_path / 'gone'}: missing teacher config; re-train it$"):
            read(tmp_path / "gone")
    (tmp_path / "list.json").write_text("[1]")
    with pytest.raises(UgtError, match="must be a JSON object, not list; fix"):
        read_json(tmp_path / "list.json", "manifest", "fix")
    assert read_json(tmp_path / "list.json", "manifest", "fix", kind=None) == [1]
    with pytest.raises(UgtError, match=r"m.json: this manifest has no 'chunks'; fix"):
        require_keys({"objects": {}}, ("objects", "chunks"), "m.json", "manifest", "fix")
    torch.save({"a": 1}, tmp_path / "ok.pt")
    np.save(tmp_path / "ok.npy", np.arange(3))
    np.savez(tmp_path / "ok.npz", x=np.ones(2))
    assert load_torch(tmp_path / "ok.pt", "x", "y") == {"a": 1}
    assert load_npy(tmp_path / "ok.npy", "x", "y").tolist() == [0, 1, 2]
    assert load_npy(tmp_path / "ok.npz", "x", "y")["x"].tolist() == [1.0, 1.0]
    assert "pass a folder path" in os_error_fix(OSError(errno.EEXIST, "File exists"))
    assert "not a folder" in os_error_fix(OSError(errno.ENOTDIR, "Not a directory"))


def test_every_stage_refuses_an_out_that_is_a_file_in_the_same_words(tmp_path):
    """``ugt.io.out_folder``: the one check the pipeline, encoder train, dagger and eval make before writing."""
    from ugt import UgtError
    from ugt.io import out_folder

    f = tmp_path / "results.txt"
    f.write_text("keep me")
    with pytest.raises(UgtError, match=r"^--out .*results\.txt is a file, not a folder; pass a folder$"):
        out_folder(f, "pass a folder")
    assert f.read_text() == "keep me"
    assert out_folder(tmp_path / "new") == tmp_path / "new" and not (tmp_path / "new").exists()
    assert out_folder(str(tmp_path)) == tmp_path
    # make_out_folder: the one mkdir of --out once the inputs are checked (eval, dagger, encoder train)
    from ugt.io import make_out_folder

    assert make_out_folder(tmp_path / "a" / "b").is_dir()
    with pytest.raises(UgtError, match=r"^cannot create output folder .*results\.txt/run \(.+\); pass a writable --out$"):
        make_out_folder(f / "run", "output folder ")


class _DamagedAfterOneBatch(torch.utils.data.IterableDataset):
    def __iter__(self):
        yield torch.zeros(2)
        raise UgtError("chunk /s/chunk_000001: array 'action' cannot be read; rebuild the store")


def test_an_error_in_a_loader_worker_is_still_one_line():
    """torch re-raises a worker's UgtError with the worker's traceback in its message; the CLI prints only the
    original line (the student's reader meets a damaged chunk in a worker)."""
    from ugt.cli import error_line

    with pytest.raises(UgtError) as exc:
        for _ in torch.utils.data.DataLoader(_DamagedAfterOneBatch(), batch_size=None, num_workers=1):
            pass
    assert "Original Traceback" in str(exc.value)  # what torch hands back
    assert error_line(exc.value) == "chunk /s/chunk_000001: array 'action' cannot be read; rebuild the store"
    assert error_line(UgtError("plain; fix it")) == "plain; fix it"

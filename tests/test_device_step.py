"""tools/device_step.sh: a GPU lease's step waits for a stopped process to save its work, then kills stragglers.

Session 16's first call showed why: timeout's TERM ended the step's bash at once, the step returned, and the
teachers still checkpointing inside were killed with the call (7 of 16 saved, 9 not).
"""

import shutil
import subprocess
import time
from pathlib import Path

import pytest

STEP = Path(__file__).resolve().parents[1] / "tools" / "device_step.sh"

# Stands in for a teacher: on TERM it takes SAVE seconds to "checkpoint", then writes the file and exits 2.
SAVER = """import signal, sys, time
def stop(*_):
    time.sleep(float(sys.argv[2])); open(sys.argv[1], "w").write("saved"); sys.exit(2)
signal.signal(signal.SIGTERM, stop)
time.sleep(60)
"""


def _run_step(tmp_path, save_s, grace, left):
    if shutil.which("timeout") is None:
        pytest.skip("no coreutils timeout")
    (tmp_path / "saver.py").write_text(SAVER)
    marker = tmp_path / "saved.txt"
    script = f"""
set -u
W={tmp_path}/w; mkdir -p $W/done $W/logs
STOP_GRACE={grace}
source {STEP}
deadline=$(( $(date +%s) + {left} ))
step demo 1 "python3 {tmp_path}/saver.py {marker} {save_s}; true"  # not exec'd: like the `ugt` function
echo "rc=$?"
"""
    t0 = time.monotonic()
    out = subprocess.run(["bash", "-c", script], capture_output=True, text=True, timeout=60)
    return out, marker, time.monotonic() - t0


def test_step_waits_for_a_stopped_process_to_save(tmp_path):
    # left 11 s: TERM at 11 - 5 - 3 = 3 s (the handler is in place by then); saving takes 2 s, within the 3 s grace
    out, marker, took = _run_step(tmp_path, save_s=2, grace=3, left=11)
    assert marker.read_text() == "saved", out.stdout + out.stderr  # present when the step returned
    assert "killed" not in out.stderr
    assert "demo rc=124" in out.stdout and took < 11


def test_step_kills_what_outlives_the_grace(tmp_path):
    out, marker, took = _run_step(tmp_path, save_s=20, grace=2, left=10)  # TERM at 3 s, KILL 2 s later
    assert "still running 2 s after its stop signal: killed" in out.stderr
    assert not marker.exists() and took < 12
    time.sleep(0.5)
    gone = subprocess.run(["pgrep", "-f", str(tmp_path / "saver.py")], capture_output=True)
    assert gone.returncode == 1, "the process group was killed"


def test_warpcache_harvest_lists_and_packs_only_the_modules_compiled_on_the_machine(tmp_path):
    # A cache as the lease's machine leaves it: one module shipped from home, two compiled there
    import tarfile

    cache = tmp_path / "cache" / "1.19.0"
    for mod in ("wp_shipped_aaa", "wp_new_bbb", "wp_new_ccc"):
        (cache / mod).mkdir(parents=True)
        (cache / mod / f"{mod}.sm90.cubin").write_bytes(b"\0")
        (cache / mod / f"{mod}.meta").write_text("{}")
    (tmp_path / "cache" / "shipped.txt").write_text("./1.19.0/wp_shipped_aaa/wp_shipped_aaa.sm90.cubin\n")
    listing, tgz = tmp_path / "warpcache.txt", tmp_path / "out" / "warpcache_new.tgz"
    tgz.parent.mkdir()
    script = f"source {STEP}; warpcache_harvest {tmp_path / 'cache'} {listing} {tgz}"
    subprocess.run(["bash", "-c", script], check=True, timeout=30)
    lines = listing.read_text().splitlines()
    assert lines[0] == "shipped 1, now 3"
    assert lines[1:] == ["./1.19.0/wp_new_bbb/wp_new_bbb.sm90.cubin", "./1.19.0/wp_new_ccc/wp_new_ccc.sm90.cubin"]
    with tarfile.open(tgz) as t:
        names = {n.lstrip("./") for n in t.getnames()}
    assert "1.19.0/wp_new_bbb/wp_new_bbb.meta" in names and "1.19.0/wp_new_ccc/wp_new_ccc.sm90.cubin" in names
    assert not any("shipped_aaa" in n for n in names)
    # nothing compiled there: the listing says so and no tarball is left behind (a stale one is removed)
    (cache / "wp_new_bbb").rename(tmp_path / "gone_b")
    (cache / "wp_new_ccc").rename(tmp_path / "gone_c")
    subprocess.run(["bash", "-c", script], check=True, timeout=30)
    assert listing.read_text().splitlines() == ["shipped 1, now 1"]
    assert not tgz.exists()

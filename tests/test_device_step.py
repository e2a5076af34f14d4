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
open(sys.argv[1] + ".ready", "w").write("ready")  # the handler is in place: a TERM from now on is saved
time.sleep(60)
"""


def _run_step(tmp_path, save_s, grace, left):
    if shutil.which("timeout") is None:
        pytest.skip("no coreutils timeout")
    (tmp_path / "saver.py").write_text(SAVER)
    marker = tmp_path / "saved.txt"
    t0 = time.monotonic()
    # not exec'd: like the `ugt` function
    saver = f"python3 {tmp_path}/saver.py {marker} {save_s}; true"
    out = _call(tmp_path, f"STOP_GRACE={grace}", left, f'step demo 1 "{saver}"')
    return out, marker, time.monotonic() - t0


def _call(tmp_path, setting: str, left: int, line: str):
    """One device call (a fresh bash, as each call is) that sources device_step.sh with `setting`, has `left`
    seconds to its deadline and runs `line`, then prints its exit code."""
    script = f"""
set -u
W={tmp_path}/w; mkdir -p $W/done $W/logs
{setting}
source {STEP}
deadline=$(( $(date +%s) + {left} ))
{line}
echo "rc=$?"
"""
    return subprocess.run(["bash", "-c", script], capture_output=True, text=True, timeout=60)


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


def test_out_within_limit_keeps_session_tar_and_drops_teacher_tars_first(tmp_path):
    # a device call brings back at most 8 files of $OUT; session 21's 11 left session.tar.gz behind
    out = tmp_path / "out"
    out.mkdir()
    sizes = {"session.tar.gz": 900, "teacher_curves.tar.gz": 50, "warpcache_new.tgz": 40, "big.log": 800}
    sizes.update({f"teacher_obj{k}.tar": 100 + k for k in range(6)})
    for name, size in sizes.items():
        (out / name).write_bytes(b"\0" * size)
    r = subprocess.run(["bash", "-c", f"source {STEP}; out_within_limit {out} 8"], capture_output=True, text=True,
                       timeout=30, check=True)
    left = sorted(p.name for p in out.iterdir())
    assert len(left) == 8 and "session.tar.gz" in left and "big.log" in left
    assert "teacher_obj0.tar" not in left and "teacher_obj1.tar" not in left  # the smallest teachers went first
    assert r.stderr.count("dropped teacher_obj") == 2
    # with no teacher tar left to drop, the largest other file goes, never session.tar.gz
    for k in range(4):
        (out / f"extra{k}.txt").write_bytes(b"\0")
    subprocess.run(["bash", "-c", f"source {STEP}; out_within_limit {out} 3"], check=True, timeout=30,
                   capture_output=True)
    assert sorted(p.name for p in out.iterdir())[-1] == "session.tar.gz" and len(list(out.iterdir())) == 3


def _detached(tmp_path, cmd: str, left: int, poll: float = 0.2):
    """One device call's detached_step, `left` seconds to its deadline."""
    if shutil.which("setsid") is None:
        pytest.skip("no util-linux setsid")
    return _call(tmp_path, f"DETACHED_POLL_S={poll}", left, f'detached_step demo 1 "{cmd}"')


def test_detached_step_runs_on_across_calls_and_the_call_that_sees_it_end_records_it(tmp_path):
    marker = tmp_path / "finished.txt"
    first = _detached(tmp_path, f"sleep 4; echo finished > {marker}", left=7)  # waits 2 s of the 4
    assert "still running at this call's deadline" in first.stdout and "rc=75" in first.stdout, first.stdout
    assert not marker.exists() and not (tmp_path / "w/done/demo").exists()
    second = _detached(tmp_path, "false", left=30)  # the next call: the running step, not this command, counts
    assert "still running (detached" in second.stdout, second.stdout
    assert marker.read_text() == "finished\n" and "rc=0" in second.stdout
    assert (tmp_path / "w/done/demo").exists()
    assert (tmp_path / "w/logs/steps.txt").read_text().startswith("demo rc=0 ")
    third = _detached(tmp_path, "false", left=30)
    assert "skip demo (done)" in third.stdout


def test_detached_step_reports_a_failure_and_restarts_a_process_that_vanished(tmp_path):
    failed = _detached(tmp_path, "exit 3", left=30)
    assert "demo rc=3" in failed.stdout and "rc=3" in failed.stdout.splitlines()[-1]
    assert not (tmp_path / "w/done/demo").exists()
    # killed between calls without writing its exit code (the machine's processes ended): the next call starts
    # it again, and the stages' own resume carries on from what was saved
    started = _detached(tmp_path, "sleep 30", left=6)
    assert "rc=75" in started.stdout
    pgid = int((tmp_path / "w/detached/demo.pid").read_text())
    subprocess.run(["kill", "-KILL", "--", f"-{pgid}"], check=True)
    time.sleep(0.5)
    again = _detached(tmp_path, "true", left=30)
    assert "gone without an exit code: starting it again" in again.stdout, again.stdout
    assert "demo rc=0" in again.stdout and (tmp_path / "w/done/demo").exists()


def test_stop_detached_lets_the_step_save_and_the_next_call_start_it_again(tmp_path):
    (tmp_path / "saver.py").write_text(SAVER)
    marker = tmp_path / "saved.txt"
    started = _detached(tmp_path, f"python3 {tmp_path}/saver.py {marker} 1", left=6)
    assert "rc=75" in started.stdout, started.stdout
    # the call may return before python3 has started (a loaded machine: CI beside other work): stop it once its
    # TERM handler is in place, as a lease stops teachers that have long been training
    ready = Path(f"{marker}.ready")
    for _ in range(200):
        if ready.exists():
            break
        time.sleep(0.05)
    assert ready.exists(), "the detached saver never started"
    stopped = _call(tmp_path, "STOP_GRACE=5", 30, "stop_detached demo")
    assert "stopping the detached demo" in stopped.stdout and marker.read_text() == "saved"
    assert "killed" not in stopped.stderr
    again = _detached(tmp_path, "true", left=30)
    assert "starting it again" in again.stdout and "demo rc=0" in again.stdout, again.stdout

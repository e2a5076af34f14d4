"""Trajectory store and reader on the CPU: tiny stores, real kills, exact round trips."""

import errno
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from ugt import UgtError
from ugt.data import store as store_mod
from ugt.data import EpisodeDataset, TrajectoryDataset, TrajectoryWriter, make_loader, open_store

GROUPS = {"proprioception": ((5,), "float32"), "action": ((3,), "float32"),
          "partial_cloud": ((4, 3), "float16"), "partial_count": ((), "int16")}
CONFIG = {"preset": "test", "seed": 3}


def episode(uid0: int, length: int, rng) -> dict:
    """Column 0 of ``action`` is a unique step id, so any batch row can be traced back to its write."""
    a = rng.normal(size=(length, 3)).astype(np.float32)
    a[:, 0] = np.arange(uid0, uid0 + length)
    return {"proprioception": rng.normal(size=(length, 5)).astype(np.float32), "action": a,
            "partial_cloud": rng.normal(size=(length, 4, 3)).astype(np.float16),
            "partial_count": rng.integers(0, 1024, size=length).astype(np.int16)}


def write_store(root, objects=("mug", "can", "box"), per_object=4, chunk_steps=40, seed=0, durable=False):
    """Write episodes object after object (as rollout does); return {uid: (object, pose, arrays row)}."""
    rng = np.random.default_rng(seed)
    rows, uid = {}, 0
    with TrajectoryWriter(root, CONFIG, GROUPS, chunk_steps=chunk_steps, durable=durable) as w:
        for o in objects:
            for p in range(per_object):
                n = int(rng.integers(3, 16))
                ep = episode(uid, n, rng)
                w.add_episode(o, p, ep, teacher_hash=f"sha-{o}")
                for i in range(n):
                    rows[uid + i] = (o, p, {k: v[i] for k, v in ep.items()})
                uid += n
    return rows


def test_manifest_and_episode_round_trip(tmp_path):
    rows = write_store(tmp_path, durable=True)
    s = open_store(tmp_path)
    assert s.objects == ["box", "can", "mug"] and s.config == CONFIG and s.orphans == []
    assert s.teachers == {"box": ["sha-box"], "can": ["sha-can"], "mug": ["sha-mug"]}
    counts = s.counts()
    for o in s.objects:
        assert counts[o]["trajectories"] == 4
        assert counts[o]["steps"] == sum(1 for r in rows.values() if r[0] == o)
    assert s.steps == len(rows) and s.verify() == len(s.chunks) >= 3
    assert all(c["steps"] <= 40 for c in s.chunks)
    assert s.stored() == {o: {0, 1, 2, 3} for o in s.objects}
    m = json.loads((tmp_path / "manifest.json").read_text())
    assert set(m["chunks"][0]["sha256"]) == set(GROUPS) and m["groups"]["partial_cloud"] == {"shape": [4, 3], "dtype": "float16"}
    for ref in s.episodes("can"):
        ep = s.read_episode(ref)
        assert ep["partial_cloud"].dtype == np.float16 and len(ep["action"]) == ref.length
        for i, uid in enumerate(ep["action"][:, 0].astype(int)):
            assert rows[uid][:2] == ("can", ref.pose_index)
            for k, v in rows[uid][2].items():
                np.testing.assert_array_equal(ep[k][i], v)
    assert sum(len(e["action"]) for _, e in s.iter_episodes(objects=["mug"])) == counts["mug"]["steps"]
    ed = EpisodeDataset(s, groups=["action"], objects=["box"])
    assert len(ed) == 4 and ed[0]["object_id"] == "box" and ed[0]["action"].shape[1] == 3
    with pytest.raises(UgtError, match="no trajectories"):
        s.episodes("nope")


def _collect(batches):
    seen = {}
    for b in batches:
        for i, uid in enumerate(b["action"][:, 0].numpy().astype(int)):
            assert uid not in seen, f"step {uid} appeared twice"
            seen[uid] = {k: v[i].numpy() for k, v in b.items()}
    return seen


@pytest.mark.parametrize("workers", [0, 2])
def test_reader_yields_every_step_once_with_written_values(tmp_path, workers):
    rows = write_store(tmp_path, chunk_steps=30)
    ds = TrajectoryDataset(tmp_path, groups=list(GROUPS) + ["object_index", "pose_index"], batch_size=16,
                           buffer_chunks=2, seed=1)
    for epoch in (0, 1):
        ds.set_epoch(epoch)
        batches = list(make_loader(ds, num_workers=workers))
        assert sum(len(b["action"]) < 16 for b in batches) <= max(1, workers)  # one partial batch per shard
        seen = _collect(batches)
        assert set(seen) == set(rows)
        for uid, got in seen.items():
            o, p, want = rows[uid]
            assert ds.objects[int(got["object_index"])] == o and int(got["pose_index"]) == p
            for k, v in want.items():
                np.testing.assert_array_equal(got[k], v)
        assert batches[0]["partial_cloud"].dtype == torch.float16
    # shuffled across objects: the first batch mixes more than one object
    assert len(set(batches[0]["object_index"].tolist())) > 1


def _round_robin(shards):
    """A DataLoader's order over IterableDataset workers: one batch from each worker still yielding, in turn."""
    out, its = [], [iter(s) for s in shards]
    while its:
        alive = []
        for it in its:
            b = next(it, None)
            if b is not None:
                out.append(b)
                alive.append(it)
        its = alive
    return out


def _same_batches(got, want):
    assert len(got) == len(want)
    for g, w in zip(got, want):
        assert g.keys() == w.keys()
        for k in w:
            torch.testing.assert_close(g[k], w[k], rtol=0, atol=0)


def test_persistent_workers_advance_the_epoch_pass_after_pass(tmp_path):
    # Uneven chunks (episodes of 3-15 steps in chunks of <= 20) so the chunk deal changes the shards' lengths.
    rows = write_store(tmp_path, chunk_steps=20)
    kw = dict(groups=list(GROUPS) + ["object_index"], batch_size=8, buffer_chunks=2, seed=1)
    ds = TrajectoryDataset(tmp_path, **kw)
    ds.set_epoch(0)
    loader = make_loader(ds, num_workers=2, persistent_workers=True)
    # Worker w of 2 deals and shuffles exactly as rank w of 2 without workers, so the reference is a fresh
    # set_epoch(e) + num_workers=0 pass of each such rank, interleaved as the loader takes its workers.
    ranks = [TrajectoryDataset(tmp_path, **kw, rank=r, world_size=2, even_shards=False) for r in (0, 1)]
    passes = []
    for e in range(3):
        got = list(loader)  # the same two worker processes every pass
        want = []
        for r in ranks:
            r.set_epoch(e)
            want.append(list(make_loader(r, num_workers=0)))
        _same_batches(got, _round_robin(want))
        assert set(_collect(got)) == set(rows)  # every step once per epoch
        assert [sum(len(b["action"]) == 8 for b in w) for w in want] == ds.batches_per_shard(2, e)
        passes.append(got)
    assert ds.next_epoch == 0  # the main process's copy never iterated: the workers counted the passes
    ids = [[tuple(b["action"][:, 0].tolist()) for b in p] for p in passes]
    assert ids[0] != ids[1] and ids[1] != ids[2] and ids[0] != ids[2]
    # Without workers the dataset counts its own passes: pass k after set_epoch(1) is epoch 1 + k.
    ds.set_epoch(1)
    again = [list(make_loader(ds)) for _ in range(2)]
    assert ds.next_epoch == 3
    for k, e in enumerate((1, 2)):
        fresh = TrajectoryDataset(tmp_path, **kw)
        fresh.set_epoch(e)
        _same_batches(again[k], list(fresh))


def test_reader_shards_for_ranks_and_objects(tmp_path):
    rows = write_store(tmp_path, chunk_steps=20)
    parts = [list(TrajectoryDataset(tmp_path, groups=["action"], batch_size=8, rank=r, world_size=2)) for r in (0, 1)]
    assert len(parts[0]) == len(parts[1]) > 0 and all(len(b["action"]) == 8 for p in parts for b in p)
    a, b = _collect(parts[0]), _collect(parts[1])
    assert not set(a) & set(b) and set(a) | set(b) <= set(rows)
    only = _collect(TrajectoryDataset(tmp_path, groups=["action"], objects=["can"], batch_size=7, shuffle=False))
    assert set(only) == {u for u, r in rows.items() if r[0] == "can"}
    with pytest.raises(UgtError, match="not in the store"):
        TrajectoryDataset(tmp_path, groups=["vision_distance"])


WRITER_SCRIPT = """
import sys, time, numpy as np
from ugt.data.store import TrajectoryWriter  # no torch: the subprocess starts fast
GROUPS, CONFIG = {groups!r}, {config!r}
def episode(uid0, n, rng):
    return {{k: rng.normal(size=(n, *s)).astype(d) for k, (s, d) in GROUPS.items()}}
w = TrajectoryWriter({root!r}, CONFIG, GROUPS, chunk_steps=20)
rng = np.random.default_rng(0)
for p in range(10):
    w.add_episode("mug", p, episode(100 * p, 8, rng), "sha-mug")  # 2 episodes per chunk
# 5 chunks committed; the next episode half-fills the 6th, which the kill loses
w.add_episode("mug", 10, episode(1000, 8, rng), "sha-mug")
print("killme", flush=True)
time.sleep(60)
"""


def test_writer_killed_mid_chunk_leaves_a_readable_store_and_resumes(tmp_path):
    root = tmp_path / "store"
    script = WRITER_SCRIPT.format(groups=GROUPS, config=CONFIG, root=str(root))
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        for line in proc.stdout:
            if line.strip() == "killme":
                break
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
    # A kill during a chunk write leaves a .tmp folder; fake one, since the real write is too quick to hit.
    (root / "chunks" / ".tmp-000005").mkdir()
    (root / "chunks" / ".tmp-000005" / "zarr.json").write_text("{")
    s = open_store(root)
    assert s.verify() == 5 and s.counts() == {"mug": {"trajectories": 10, "steps": 80}}
    assert s.orphans == [".tmp-000005"]
    assert sum(len(b["action"]) for b in TrajectoryDataset(s, groups=["action"], batch_size=32)) == 80
    with TrajectoryWriter(root, CONFIG, GROUPS, chunk_steps=20) as w:
        assert w.recovered["removed_tmp"] == [".tmp-000005"]
        assert w.stored() == {"mug": set(range(10))} and not w.has("mug", 10)
        w.add_episode("mug", 10, episode(1000, 8, np.random.default_rng(1)), "sha-mug")
    s = open_store(root)
    assert [c["name"] for c in s.chunks][-1] == "000005" and s.verify() == 6 and s.orphans == []
    assert s.counts()["mug"]["trajectories"] == 11


def _drop_last_chunk_from_manifest(root):
    m = json.loads((root / "manifest.json").read_text())
    m["chunks"].pop()
    (root / "manifest.json").write_text(json.dumps(m))


def test_chunk_missing_from_manifest_is_adopted_when_intact_else_discarded(tmp_path):
    write_store(tmp_path, chunk_steps=30)
    n = len(open_store(tmp_path).chunks)
    _drop_last_chunk_from_manifest(tmp_path)  # as if killed between the rename and the manifest write
    s = open_store(tmp_path)
    assert len(s.chunks) == n - 1 and s.orphans == [f"{n - 1:06d}"] and s.verify() == n - 1
    w = TrajectoryWriter(tmp_path, CONFIG, GROUPS)
    w.close()
    assert w.recovered["adopted"] == [f"{n - 1:06d}"]
    assert len(open_store(tmp_path).chunks) == n and open_store(tmp_path).verify() == n
    # now a damaged orphan: its data file no longer matches its own record
    _drop_last_chunk_from_manifest(tmp_path)
    _damage(tmp_path / "chunks" / f"{n - 1:06d}")
    w = TrajectoryWriter(tmp_path, CONFIG, GROUPS)
    w.close()
    assert w.recovered["discarded"] == [f"{n - 1:06d}"] and not (tmp_path / "chunks" / f"{n - 1:06d}").exists()
    assert open_store(tmp_path).verify() == n - 1


def _damage(chunk: Path) -> None:
    f = next(p for p in sorted(chunk.rglob("*")) if p.is_file() and "proprioception" in str(p) and p.name != "zarr.json")
    b = bytearray(f.read_bytes())
    b[len(b) // 2] ^= 0xFF
    f.write_bytes(bytes(b))


def test_verify_names_a_corrupted_chunk(tmp_path):
    write_store(tmp_path)
    _damage(tmp_path / "chunks" / "000001")
    with pytest.raises(UgtError, match=r"chunk .*000001"):
        open_store(tmp_path).verify()


def test_disk_full_removes_the_failing_chunk(tmp_path, monkeypatch):
    real, calls = store_mod._write_array, []

    def full(group, name, data, compress):
        calls.append(name)
        if len(calls) == 2:  # the second array of the first chunk hits a full disk
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        real(group, name, data, compress)

    monkeypatch.setattr(store_mod, "_write_array", full)
    rng = np.random.default_rng(0)
    w = TrajectoryWriter(tmp_path, CONFIG, GROUPS, chunk_steps=10)
    w.add_episode("mug", 0, episode(0, 6, rng), "h")
    with pytest.raises(UgtError, match=r"chunks/\.tmp-000000 failed: No space left on device"):
        w.add_episode("mug", 1, episode(6, 6, rng), "h")  # commits mug/0's chunk first, which fails
    assert list((tmp_path / "chunks").iterdir()) == [] and open_store(tmp_path).steps == 0
    w.add_episode("mug", 1, episode(6, 6, rng), "h")  # writes work again; mug/0 is lost as on a kill
    w.flush()
    s = open_store(tmp_path)
    assert s.stored() == {"mug": {1}} and s.verify() == 1
    # the manifest write fails after the chunk folder was renamed: the folder goes too
    monkeypatch.setattr(store_mod, "_write_json_atomic", lambda *a: (_ for _ in ()).throw(OSError(errno.EIO, "I/O error")))
    w.add_episode("mug", 2, episode(12, 6, rng), "h")
    with pytest.raises(UgtError, match="tmp-000001 failed: Input/output error"):
        w.flush()
    assert sorted(p.name for p in (tmp_path / "chunks").iterdir()) == ["000000"] and not w.has("mug", 2)
    monkeypatch.undo()
    w.close()
    assert open_store(tmp_path).verify() == 1


def test_writer_rejects_bad_input_and_mismatched_resume(tmp_path):
    rng = np.random.default_rng(0)
    with TrajectoryWriter(tmp_path, CONFIG, GROUPS, chunk_steps=10) as w:
        with pytest.raises(UgtError, match="another writer"):
            TrajectoryWriter(tmp_path, CONFIG, GROUPS)
        ep = episode(0, 4, rng)
        with pytest.raises(UgtError, match="missing"):
            w.add_episode("mug", 0, {k: v for k, v in ep.items() if k != "action"}, "h")
        bad = dict(ep, proprioception=np.full((4, 5), np.nan, np.float32))
        with pytest.raises(UgtError, match="NaN"):
            w.add_episode("mug", 0, bad, "h")
        with pytest.raises(UgtError, match="shape"):
            w.add_episode("mug", 0, dict(ep, action=ep["action"][:3]), "h")
        with pytest.raises(UgtError, match="chunk_steps"):
            w.add_episode("mug", 0, episode(0, 11, rng), "h")
        w.add_episode("mug", 0, ep, "h")
    with pytest.raises(UgtError, match="different config"):
        TrajectoryWriter(tmp_path, {"preset": "other"}, GROUPS)
    with pytest.raises(UgtError, match="groups"):
        TrajectoryWriter(tmp_path, CONFIG, {"action": ((3,), "float32")})
    with pytest.raises(UgtError, match="no trajectory store"):
        open_store(tmp_path / "nothing")


def test_trajectories_cli_info_and_verify(tmp_path, capsys):
    from ugt.cli import main

    root = tmp_path / "store"
    groups = {"action": ((24,), "float32")}
    with TrajectoryWriter(root, {"run": "cli"}, groups, chunk_steps=16) as w:
        for pose in range(3):
            w.add_episode("box_000", pose, {"action": np.full((5, 24), pose, np.float32)}, "hash")
    assert main(["trajectories", "info", str(root)]) == 0
    out = capsys.readouterr().out
    assert "1 objects, 3 trajectories, 15 steps" in out and "box_000" in out
    assert main(["trajectories", "verify", str(root)]) == 0
    assert "verified" in capsys.readouterr().out
    assert main(["trajectories", "info", str(tmp_path / "none")]) == 2
    assert "manifest.json" in capsys.readouterr().err


def test_trajectories_info_counts_trajectories_whose_object_left_the_goal_early(tmp_path, capsys):
    """With rollout's trim of 60, a kept trajectory of fewer than 61 steps had its object at the goal at no step
    from 60 on (it left the goal); ``info`` counts those per object, beside the lengths."""
    from ugt.cli import main
    from ugt.data.cli import summary

    root = tmp_path / "store"
    with TrajectoryWriter(root, {"kind": "teacher_rollout", "trim_after_success": 60}, {"action": ((2,), "float32")},
                          chunk_steps=256) as w:
        for pose, n in enumerate([70, 61, 60, 12]):  # held, held (first hit 0, trim 60), left at 59, left at 11
            w.add_episode("box_000", pose, {"action": np.zeros((n, 2), np.float32)}, "h")
        w.add_episode("mug_000", 0, {"action": np.zeros((69, 2), np.float32)}, "h")
    per = summary(root)["per_object"]
    assert per["box_000"]["lengths"] == {"min": 12, "median": 60.5, "max": 70, "left_goal_early": 2}
    assert per["mug_000"]["lengths"] == {"min": 69, "median": 69.0, "max": 69, "left_goal_early": 0}
    assert main(["trajectories", "info", str(root)]) == 0
    out = capsys.readouterr().out
    assert "box_000: 4 trajectories, 203 steps; lengths 12 / 60.5 / 70, early 2" in out
    assert "shorter than 61 steps" in out
    assert main(["trajectories", "info", "--json", str(root)]) == 0
    assert json.loads(capsys.readouterr().out)["trim_after_success"] == 60
    # an episode shorter than the trim: a trajectory as long as the episode held its object to the end
    short = tmp_path / "short"
    with TrajectoryWriter(short, {"kind": "teacher_rollout", "trim_after_success": 60, "env": {"episode_length": 32}},
                          {"action": ((2,), "float32")}) as w:
        for pose, n in enumerate([32, 31, 12]):
            w.add_episode("box_000", pose, {"action": np.zeros((n, 2), np.float32)}, "h")
    assert summary(short)["per_object"]["box_000"]["lengths"]["left_goal_early"] == 2
    assert summary(short)["early_below"] == 32
    # a store not written by rollout (no trim in its config): lengths without the count
    other = tmp_path / "other"
    with TrajectoryWriter(other, {"run": "x"}, {"action": ((2,), "float32")}) as w:
        w.add_episode("box_000", 0, {"action": np.zeros((5, 2), np.float32)}, "h")
    assert summary(other)["per_object"]["box_000"]["lengths"]["left_goal_early"] is None


# ------------------------------------------------------------------------- bad input: one line, nothing written

NOT_A_STORE = "not a complete trajectory store"


def _cli_err(argv, capsys) -> str:
    from ugt.cli import main

    capsys.readouterr()
    assert main(argv) == 2, argv
    err = capsys.readouterr().err.strip()
    assert err.startswith("ugt: error:") and "\n" not in err, err
    return err


@pytest.mark.parametrize("damage", ["list", "no_chunks", "chunk_not_object", "chunk_no_sha"])
def test_a_manifest_that_is_not_a_stores_is_one_line(tmp_path, capsys, damage):
    root = tmp_path / "store"
    write_store(root, per_object=1)
    m = json.loads((root / "manifest.json").read_text())
    if damage == "list":
        m = []
    elif damage == "no_chunks":
        del m["chunks"]
    elif damage == "chunk_not_object":
        m["chunks"][0] = "000000"
    else:
        del m["chunks"][0]["sha256"]
    (root / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(UgtError, match=NOT_A_STORE) as e:
        open_store(root)
    assert str(root / "manifest.json") in str(e.value)
    for action in ("info", "verify"):
        err = _cli_err(["trajectories", action, str(root)], capsys)
        assert NOT_A_STORE in err and "manifest.json" in err and "ugt rollout" in err
    # a writer refuses it too, before creating anything beside it
    other = tmp_path / "other"
    other.mkdir()
    (other / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(UgtError, match=NOT_A_STORE):
        TrajectoryWriter(other, CONFIG, GROUPS)
    assert sorted(p.name for p in other.iterdir()) == ["manifest.json"]


def test_writer_refuses_a_folder_that_is_not_a_store(tmp_path):
    lib = tmp_path / "lib"  # e.g. `ugt rollout --store LIBRARY`
    (lib / "objects" / "box_000").mkdir(parents=True)
    (lib / "library.json").write_text("{}")
    with pytest.raises(UgtError, match=r"lib is not a trajectory store \(no manifest.json\) and is not empty") as e:
        TrajectoryWriter(lib, CONFIG, GROUPS)
    assert "library.json" in str(e.value) and "\n" not in str(e.value)
    assert sorted(p.name for p in lib.iterdir()) == ["library.json", "objects"]  # no manifest, chunks/, .lock
    f = tmp_path / "afile"
    f.write_text("x")
    with pytest.raises(UgtError, match="is a file, not a folder"):
        TrajectoryWriter(f, CONFIG, GROUPS)
    # an empty folder, and what a writer killed before its first manifest write leaves, are fine
    (tmp_path / "empty").mkdir()
    TrajectoryWriter(tmp_path / "empty", CONFIG, GROUPS).close()
    killed = tmp_path / "killed"
    (killed / "chunks").mkdir(parents=True)
    (killed / ".lock").touch()
    TrajectoryWriter(killed, CONFIG, GROUPS).close()
    assert open_store(killed).steps == 0


def test_unreadable_chunk_names_the_verify_command(tmp_path):
    write_store(tmp_path)
    data = [p for p in sorted((tmp_path / "chunks" / "000001").rglob("*"))
            if p.is_file() and "proprioception" in str(p) and p.name != "zarr.json"]
    data[0].write_bytes(data[0].read_bytes()[:7])  # truncated: blosc cannot decode it
    with pytest.raises(UgtError) as e:
        open_store(tmp_path).read_chunk("000001")
    msg = str(e.value)
    assert f"run `ugt trajectories verify {tmp_path}`" in msg and "store.verify()" not in msg
    assert "000001" in msg and "cannot be read" in msg and "re-run rollout" in msg


def test_state_store_opened_for_vision_says_so_in_one_short_line(tmp_path):
    state = {"action": ((3,), "float32")}
    vision = dict(state, partial_cloud=((4, 3), "float16"), partial_count=((), "int16"))
    with TrajectoryWriter(tmp_path / "s", CONFIG, state) as w:
        w.add_episode("mug", 0, {"action": np.zeros((2, 3), np.float32)}, "h")
    before = sorted(p.name for p in (tmp_path / "s").rglob("*"))
    with pytest.raises(UgtError) as e:
        TrajectoryWriter(tmp_path / "s", CONFIG, vision)
    msg = str(e.value)
    assert "holds state trajectories" in msg and "writes vision ones" in msg and "drop --vision" in msg
    assert "--store" in msg and "\n" not in msg and len(msg) < 250 and "{" not in msg
    assert sorted(p.name for p in (tmp_path / "s").rglob("*")) == before
    with TrajectoryWriter(tmp_path / "v", CONFIG, vision) as w:
        pass
    with pytest.raises(UgtError, match=r"holds vision trajectories .*add --vision"):
        TrajectoryWriter(tmp_path / "v", CONFIG, state)
    # another mismatch: short too, naming the group
    with pytest.raises(UgtError, match=r"group 'action' is \[3\] float32 in the store, \[4\] float32"):
        TrajectoryWriter(tmp_path / "s", CONFIG, {"action": ((4,), "float32")})

"""Distillation (CPU): the on-the-fly object feature, a few training steps with resume, the stream's
resume point, and one-line errors of `ugt distill`."""

import json

import numpy as np
import pytest
import torch

from ugt import UgtError
from ugt.student.train import StudentConfig

GROUPS = {"proprioception": 167, "previous_action": 24, "object_state": 16, "hand_object_distance": 36,
          "time": 29, "action": 24, "object_pose": 7}
TINY = dict(blocks=1, d_model=16, heads=2, ffn=32, head_dims=[32], batch_size=8, log_every=1, device="cpu")


def random_steps(rng, length, groups=GROUPS):
    """One episode's random float32 steps of ``groups`` (name -> width): actions in (-1, 1), unit object
    quaternions."""
    arr = {k: rng.standard_normal((length, d)).astype(np.float32) for k, d in groups.items()}
    arr["action"] = np.tanh(arr["action"])
    q = rng.standard_normal((length, 4))
    arr["object_pose"][:, 3:] = q / np.linalg.norm(q, axis=1, keepdims=True)
    return arr


def make_store(root, ids, episodes=3, length=10, seed=0, extra=None, chunk_steps=64, config=None, teachers=None):
    """A shape-correct store of random steps (unit quaternions in object_pose); ``config`` joins its manifest's
    config (e.g. the ``env`` that `ugt rollout` records); ``teachers``: object -> its teacher hash (default
    "teacher0")."""
    from ugt.data.store import TrajectoryWriter

    groups = {**GROUPS, **(extra or {})}
    rng = np.random.default_rng(seed)
    with TrajectoryWriter(root, {"test": True, **(config or {})}, {k: ((d,), "float32") for k, d in groups.items()},
                          chunk_steps=chunk_steps, durable=False) as w:
        for oid in ids:
            for e in range(episodes):
                w.add_episode(oid, e, random_steps(rng, length, groups), (teachers or {}).get(oid, "teacher0"))
    return root


def make_encoder(path, points=64, seed=0):
    """An untrained S-Encoder checkpoint in the format `ugt encoder train` writes."""
    from ugt.encoders.train import save_untrained

    return save_untrained(path, "s", points, seed)


def test_feature_matches_direct_encoder_call(tmp_path):
    from scipy.spatial.transform import Rotation

    from ugt.encoders import load_encoder
    from ugt.encoders.model import prepare
    from ugt.student.features import ObjectFeaturizer, POINT_MACS

    assert POINT_MACS == 90304  # the docstring's cost
    model, ckpt = load_encoder(make_encoder(tmp_path / "enc.pt"))
    rng = np.random.default_rng(1)
    clouds = (rng.uniform(-1, 1, (3, 100, 3)) * [1.0, 0.5, 0.2]).astype(np.float32)  # anisotropic: turning shows
    idx = np.array([0, 2, 1, 2, 0])
    pos = rng.uniform(-1, 1, (5, 3))
    quat = Rotation.random(5, random_state=2).as_quat()  # x, y, z, w (scipy's order = ours)
    pose = torch.as_tensor(np.concatenate([pos, quat], 1), dtype=torch.float32)
    f = ObjectFeaturizer(model, ckpt, torch.as_tensor(clouds), chunk=2)  # chunking must not matter
    got = f(torch.as_tensor(idx), pose)
    posed = np.stack([Rotation.from_quat(quat[i]).apply(clouds[idx[i]]) + pos[i] for i in range(5)])
    with torch.no_grad():
        want = model.encode(prepare(torch.as_tensor(posed, dtype=torch.float32)))
    assert got.shape == (5, 128)
    torch.testing.assert_close(got, want, atol=1e-4, rtol=1e-4)
    # the posed cloud is centred: moving the object does not change its feature, turning it does
    moved = pose.clone()
    moved[:, :3] += 0.3
    torch.testing.assert_close(f(torch.as_tensor(idx), moved), got, atol=1e-4, rtol=1e-4)
    turned = pose.clone()
    turned[:, 3:] = torch.tensor([0.0, 0.0, np.sin(0.5), np.cos(0.5)])
    assert (f(torch.as_tensor(idx), turned) - got).abs().max() > 1e-3


def test_distill_trains_checkpoints_and_resumes(tmp_path):
    from ugt.student.distill import distill

    make_store(tmp_path / "st", ["a", "b"])
    enc = make_encoder(tmp_path / "enc.pt")
    clouds = {"a": np.random.rand(64, 3).astype(np.float32), "b": np.random.rand(50, 3).astype(np.float32)}
    out = tmp_path / "run"
    s = distill([tmp_path / "st"], clouds, enc, out, StudentConfig(**TINY, steps=3, checkpoint_every=2),
                progress=False)
    assert s["step"] == 3 and np.isfinite(s["loss"]) and (out / "checkpoint.pt").is_file()
    rec = json.loads((out / "distill.json").read_text())
    assert rec["setting"] == "state" and rec["objects"] == ["a", "b"] and rec["steps"] == 60
    assert rec["groups"]["object_feature"] == 128 and len(rec["encoder"]["sha256"]) == 64
    with pytest.raises(UgtError, match="pass --resume"):
        distill([tmp_path / "st"], clouds, enc, out, StudentConfig(**TINY, steps=5), progress=False)
    s = distill([tmp_path / "st"], clouds, enc, out, StudentConfig(**TINY, steps=5), resume=True, progress=False)
    assert s["step"] == 5 and s["resumed_from"] == 3 and np.isfinite(s["loss"])
    rows = (out / "log.csv").read_text().splitlines()[1:]
    assert [int(r.split(",")[0]) for r in rows] == [1, 2, 3, 4, 5]
    # a call that finds the run finished keeps its figures (it wrote loss NaN and its own 0.2 s before)
    again = distill([tmp_path / "st"], clouds, enc, out, StudentConfig(**TINY, steps=5), resume=True, progress=False)
    assert again["resumed_from"] == 5 and again["loss"] == pytest.approx(s["loss"], rel=1e-5)
    assert again["seconds"] >= s["seconds"] > 0 and again["seconds_this_call"] < again["seconds"]
    assert json.loads((out / "train.json").read_text())["loss"] == again["loss"]
    other = make_encoder(tmp_path / "enc2.pt", seed=1)
    with pytest.raises(UgtError, match="started with encoder"):
        distill([tmp_path / "st"], clouds, other, out, StudentConfig(**TINY, steps=6), resume=True, progress=False)


def test_a_seed_is_another_training_run_and_the_same_seed_repeats_it(tmp_path):
    # `ugt distill --seed`: student.seed (initial weights, dropout) and distill.seed (data order) together
    from ugt.student.distill import DistillConfig, distill

    make_store(tmp_path / "st", ["a", "b"])
    enc = make_encoder(tmp_path / "enc.pt")
    clouds = {"a": np.random.rand(64, 3).astype(np.float32), "b": np.random.rand(50, 3).astype(np.float32)}

    def run(name, seed):
        torch.manual_seed(123)  # whatever drew from the global generator before must not matter
        distill([tmp_path / "st"], clouds, enc, tmp_path / name, StudentConfig(**TINY, steps=2, seed=seed),
                DistillConfig(seed=seed), progress=False)
        ck = torch.load(tmp_path / name / "checkpoint.pt", weights_only=False)
        return ck["model"], [float(r.split(",")[1]) for r in (tmp_path / name / "log.csv").read_text().splitlines()[1:]]

    (w0, l0), (w0b, l0b), (w1, l1) = run("s0", 0), run("s0b", 0), run("s1", 1)
    assert l0 == l0b and all(torch.equal(w0[k], w0b[k]) for k in w0)
    assert l0 != l1 and any(not torch.equal(w0[k], w1[k]) for k in w0)
    assert json.loads((tmp_path / "s1" / "distill.json").read_text())["distill"]["seed"] == 1


def test_distill_cli_seed_sets_both_seeds(tmp_path, monkeypatch):
    from ugt.cli import main
    import ugt.student.distill as d

    seen = {}

    def fake(stores, library, s_encoder, out, scfg, dcfg, **kw):  # only the parsed configs matter here
        seen.update(student=scfg.seed, distill=dcfg.seed)
        return {"setting": "state", "step": 0, "resumed_from": 0, "device": "cpu", "objects": 0, "epochs": 0,
                "store_steps": 0, "loss": float("nan")}

    monkeypatch.setattr(d, "distill", fake)
    args = ["distill", "--store", str(tmp_path), "--library", str(tmp_path), "--out", str(tmp_path / "r"),
            "--preset", "smoke"]
    assert main(args + ["--seed", "3"]) == 0 and seen == {"student": 3, "distill": 3}
    assert main(args) == 0 and seen == {"student": 0, "distill": 0}


def test_batch_larger_than_every_loader_shard_is_named(tmp_path):
    # Batches are cut within a loader shard's chunks: 60 steps over 4 workers cannot fill a batch of 40
    # even though the store holds more than 40 steps (the H100 lease's 17,159 steps vs 8,192 over 4 workers).
    from ugt.student.distill import DistillConfig, distill

    make_store(tmp_path / "st", ["a", "b"], chunk_steps=20)  # 3 chunks of 20 steps
    enc = make_encoder(tmp_path / "enc.pt")
    clouds = {"a": np.random.rand(64, 3).astype(np.float32), "b": np.random.rand(50, 3).astype(np.float32)}
    with pytest.raises(UgtError, match=r"no loader shard gets a full batch: the stores hold 60 steps in \d+ chunks, "
                                       r"dealt over 4 shards .*lower student.batch_size"):
        distill([tmp_path / "st"], clouds, enc, tmp_path / "run", StudentConfig(**dict(TINY, batch_size=40), steps=1),
                DistillConfig(num_workers=4, resident="never"), progress=False)


def test_resident_steps_serve_every_step_once_an_epoch_and_resume_where_they_stopped(tmp_path):
    # ResidentSteps (distill.resident): prepare runs once per stored row; an epoch is a permutation of all rows,
    # cut into full batches; ranks take disjoint rows; batches(start) continues the stream from global step start
    from ugt.data.reader import ResidentSteps, TrajectoryDataset

    make_store(tmp_path / "st", ["a", "b", "c"], chunk_steps=20)  # 90 steps in chunks of 20, 20, 20, 20, 10
    ds = TrajectoryDataset([tmp_path / "st"], groups=["action", "object_index"], batch_size=8, drop_last=True)
    seen_rows = []

    def prepare(rows):  # as distill's convert: the stored rows in, the consumer's tensors out
        seen_rows.append(len(rows["action"]))
        return {"action": rows["action"] * 2.0, "object_index": rows["object_index"]}

    data = ResidentSteps(ds, prepare, batch_size=8, seed=3, chunk=25)
    assert sum(seen_rows) == 90 and max(seen_rows) < 25 + 20  # chunk by chunk, under chunk + one store chunk
    assert data.steps == 90 and data.batches_per_epoch == 11 and data.nbytes() == 90 * (24 * 4 + 8)
    stored = torch.cat([b["action"] for b in _all_rows(tmp_path / "st")]) * 2.0
    full = [b for _, b in zip(range(30), data.batches(0))]  # crosses into epoch 2
    assert all(len(b["action"]) == 8 for b in full)
    epoch0 = torch.cat([b["action"] for b in full[:11]])
    # every row of epoch 0 is a stored row, and none comes twice
    match = (epoch0[:, None, :] == stored[None, :, :]).all(-1)
    assert (match.sum(1) >= 1).all() and len(set(match.float().argmax(1).tolist())) == 88
    assert not torch.equal(full[0]["action"], full[11]["action"])  # epoch 1 is shuffled anew
    for start in (3, 11, 12, 25):
        again = [b for _, b in zip(range(30 - start), data.batches(start))]
        for x, y in zip(full[start:], again):
            torch.testing.assert_close(x["action"], y["action"])
    # two ranks: disjoint rows, the same number of batches each
    r0 = ResidentSteps(ds, prepare, batch_size=8, seed=3, rank=0, world_size=2)
    r1 = ResidentSteps(ds, prepare, batch_size=8, seed=3, rank=1, world_size=2)
    assert r0.batches_per_epoch == r1.batches_per_epoch == 5
    a0 = torch.cat([b["action"] for _, b in zip(range(5), r0.batches())])
    a1 = torch.cat([b["action"] for _, b in zip(range(5), r1.batches())])
    assert not (a0[:, None, :] == a1[None, :, :]).all(-1).any()
    with pytest.raises(UgtError, match="no full batch of 100"):
        next(ResidentSteps(ds, prepare, batch_size=100).batches())


def _all_rows(store):
    from ugt.data.reader import TrajectoryDataset

    ds = TrajectoryDataset([store], groups=["action"], batch_size=1000, shuffle=False)
    ds.set_epoch(0)
    return list(ds)


def test_resident_and_streamed_distillation_feed_the_same_inputs(tmp_path, monkeypatch):
    # The resident table holds, for each stored step, what the streamed path converts per batch: the groups,
    # the action and the object feature of the step's posed cloud. Both runs record which they used.
    from ugt.student import distill as d

    make_store(tmp_path / "st", ["a", "b"])
    enc = make_encoder(tmp_path / "enc.pt")
    clouds = {"a": np.random.rand(64, 3).astype(np.float32), "b": np.random.rand(50, 3).astype(np.float32)}
    got = {}

    def capture(name):
        def fake_train(model, batches, cfg, out, resume=False, progress=True):
            rows = [b for _, b in zip(range(7), batches(0))]  # one epoch: 60 steps -> 7 batches of 8
            got[name] = {k: torch.cat([b[k] for b in rows]) for k in rows[0]}
            return {"step": 0, "resumed_from": 0, "loss": float("nan")}
        return fake_train

    for mode in ("always", "never"):
        monkeypatch.setattr("ugt.student.train.train_student", capture(mode))
        s = d.distill([tmp_path / "st"], clouds, enc, tmp_path / mode, StudentConfig(**TINY, steps=1),
                      d.DistillConfig(resident=mode), progress=False)
        assert s["resident"] is (mode == "always")
        assert json.loads((tmp_path / mode / "distill.json").read_text())["resident"] is (mode == "always")
    a, b = got["always"], got["never"]
    assert sorted(a) == sorted(b) and a["object_feature"].shape == b["object_feature"].shape == (56, 128)
    # the same steps in other orders (each epoch drops 4 of the 60, not the same 4): pair the rows by their
    # random proprioception, then every input and the feature must agree
    same = (a["proprioception"][:, None, :] == b["proprioception"][None, :, :]).all(-1)
    ia, ib = same.nonzero(as_tuple=True)
    assert len(ia) >= 52 and len(set(ia.tolist())) == len(ia)
    for k in a:
        torch.testing.assert_close(a[k][ia], b[k][ib], atol=1e-5, rtol=1e-5)


def test_resident_auto_streams_stores_over_the_limit_and_always_refuses(tmp_path):
    from ugt.student.distill import DistillConfig, _use_resident, resident_bytes

    groups = {"proprioception": 167, "previous_action": 24, "object_state": 16, "hand_object_distance": 36,
              "time": 29}
    assert resident_bytes(1000, {**groups, "object_feature": 128}) == 1000 * 4 * (400 + 24)
    steps = int(0.5 * 2 ** 30 / (4 * 424)) + 1  # just over 0.5 GiB
    assert _use_resident(DistillConfig(resident_max_gib=0.5), steps - 2, groups, 128)
    assert not _use_resident(DistillConfig(resident_max_gib=0.5), steps, groups, 128)
    assert not _use_resident(DistillConfig(resident="never"), 10, groups, 128)
    with pytest.raises(UgtError, match="resident is always.*resident_max_gib 0.5"):
        _use_resident(DistillConfig(resident="always", resident_max_gib=0.5), steps, groups, 128)


def test_stream_resumes_where_it_stopped(tmp_path):
    from ugt.data.reader import TrajectoryDataset
    from ugt.student.distill import make_batches

    make_store(tmp_path / "st", ["a", "b"])
    ds = TrajectoryDataset([tmp_path / "st"], groups=["action", "object_index"], batch_size=8, drop_last=True,
                           buffer_chunks=1, rank=0, world_size=1)
    stream = make_batches(ds, lambda b: b, 0, False)
    full = [b for _, b in zip(range(12), stream(0))]  # 7 batches per epoch: crosses into the next epoch
    for start in (3, 7, 9):
        again = [b for _, b in zip(range(12 - start), stream(start))]
        for x, y in zip(full[start:], again):
            torch.testing.assert_close(x["action"], y["action"])


def test_stream_with_persistent_workers_resumes_inside_an_epoch(tmp_path):
    # workers=2: one loader whose two worker processes serve every epoch; a resume inside epoch 1 must pick
    # up the uninterrupted stream's batch at that step, also where epochs differ in length.
    from ugt.data.reader import TrajectoryDataset
    from ugt.student.distill import _per_epoch, make_batches

    make_store(tmp_path / "st", ["a", "b", "c"], chunk_steps=20)  # 90 steps: chunks of 20, 20, 20, 20, 10
    ds = TrajectoryDataset([tmp_path / "st"], groups=["action", "object_index"], batch_size=8, drop_last=True,
                           buffer_chunks=1, rank=0, world_size=1)
    n = [_per_epoch(ds, 0, 1, 2, e) for e in range(3)]
    assert len(set(n)) > 1, n  # the 10-step chunk changes worker: epochs of different length
    stream = make_batches(ds, lambda b: b, 2, False)
    total = sum(n)
    full = [b for _, b in zip(range(total), stream(0))]
    assert [len(b["action"]) for b in full] == [8] * total
    starts = (n[0], n[0] + 1, n[0] + n[1] - 1, n[0] + n[1])  # epoch 1's first, second and last; epoch 2's first
    for start in starts:
        again = [b for _, b in zip(range(total - start), stream(start))]
        assert len(again) == total - start
        for x, y in zip(full[start:], again):
            torch.testing.assert_close(x["action"], y["action"], rtol=0, atol=0)
    ids = [tuple(b["action"][:, 0].tolist()) for b in full]
    assert ids[:n[0]] != ids[n[0]:n[0] + n[1]]


def test_distill_cli_errors(tmp_path, capsys):
    from ugt.cli import main

    st = make_store(tmp_path / "st", ["a"])
    enc = make_encoder(tmp_path / "enc.pt")
    lib = tmp_path / "lib"
    base = ["distill", "--library", str(lib), "--out", str(tmp_path / "run"), "--preset", "smoke"]

    def err(args):
        assert main(base + args) == 2
        e = capsys.readouterr().err.strip()
        assert e.count("\n") == 0, e  # one line
        return e

    assert "no trajectory store at" in err(["--store", str(tmp_path / "nope"), "--s-encoder", str(enc)])
    assert "no encoder checkpoint" in err(["--store", str(st), "--s-encoder", str(tmp_path / "missing.pt")])
    assert "needs --s-encoder" in err(["--store", str(st)])
    e = err(["--store", str(st), "--s-encoder", str(enc), "--setting", "vision", "--v-encoder", str(enc)])
    assert "vision groups" in e and "partial_cloud" in e
    vis = make_store(tmp_path / "vis", ["a"], extra={"partial_cloud": 3, "partial_count": 1,
                                                     "vision_object_state": 12, "vision_distance": 36})
    assert "needs --v-encoder" in err(["--store", str(vis), "--setting", "vision"])
    assert "--resume: no checkpoint.pt" in err(["--store", str(st), "--s-encoder", str(enc), "--resume"])
    bad = tmp_path / "bad.yaml"
    bad.write_text("student:\n  blokcs: 1\n")
    base[-1] = str(bad)
    assert "unknown key 'blokcs'" in err(["--store", str(st), "--s-encoder", str(enc)])


def _damage_chunk(store, name="000000"):
    """Overwrite every array block of one chunk with bytes no codec decodes (the metadata stays)."""
    blocks = [p for p in (store / "chunks" / name).rglob("*") if p.is_file() and p.name != "zarr.json"]
    assert blocks
    for p in blocks:
        p.write_bytes(b"\x00garbage" * 40)


def test_a_damaged_store_fails_before_the_run_folder_is_written(tmp_path):
    import shutil

    from ugt.student.distill import distill

    enc = make_encoder(tmp_path / "enc.pt")
    clouds = {"a": np.random.rand(64, 3).astype(np.float32), "b": np.random.rand(50, 3).astype(np.float32)}
    st = make_store(tmp_path / "st", ["a", "b"])
    _damage_chunk(st)
    out = tmp_path / "run"
    with pytest.raises(UgtError, match=str(st / "chunks" / "000000")) as e:
        distill([st], clouds, enc, out, StudentConfig(**TINY, steps=2), progress=False)
    assert "\n" not in str(e.value)
    assert not out.exists()  # no distill.json, no log.csv
    gone = make_store(tmp_path / "gone", ["a", "b"], chunk_steps=20)
    shutil.rmtree(gone / "chunks" / "000001")
    with pytest.raises(UgtError, match=rf"chunk {gone / 'chunks' / '000001'} is listed in .* but missing"):
        distill([gone], clouds, enc, out, StudentConfig(**TINY, steps=2), progress=False)
    assert not out.exists()


def test_resume_on_a_damaged_checkpoint_names_it_and_the_out_flag(tmp_path):
    from ugt.student.distill import distill

    st = make_store(tmp_path / "st", ["a"])
    enc = make_encoder(tmp_path / "enc.pt")
    clouds = {"a": np.random.rand(64, 3).astype(np.float32)}
    out = tmp_path / "run"
    distill([st], clouds, enc, out, StudentConfig(**TINY, steps=1), progress=False)
    ck = out / "checkpoint.pt"
    ck.write_bytes(b"\x09garbage" * 300)
    log = (out / "log.csv").read_text()
    with pytest.raises(UgtError) as e:
        distill([st], clouds, enc, out, StudentConfig(**TINY, steps=2), resume=True, progress=False)
    msg = str(e.value)
    assert msg.startswith(f"{ck}: not a readable student checkpoint") and "pass another --out" in msg
    assert "out_dir" not in msg and "\n" not in msg
    assert (out / "log.csv").read_text() == log  # the run's log is untouched
    (out / "distill.json").write_bytes(b"\x00\xc7garbage")
    with pytest.raises(UgtError, match=rf"{out / 'distill.json'}: not a readable distill record"):
        distill([st], clouds, enc, out, StudentConfig(**TINY, steps=2), resume=True, progress=False)


def test_student_epochs_set_the_steps_from_the_store(tmp_path, monkeypatch):
    # student.epochs (the paper preset: 100) becomes steps = ceil(epochs x stored steps / batch) for the store read;
    # with student.steps as well it is refused; `ugt distill --steps` wins over a preset's epochs
    from ugt.cli import main
    from ugt.config import validate
    from ugt.student.distill import distill

    make_store(tmp_path / "st", ["a", "b"])  # 60 steps
    enc = make_encoder(tmp_path / "enc.pt")
    clouds = {"a": np.random.rand(64, 3).astype(np.float32), "b": np.random.rand(50, 3).astype(np.float32)}
    s = distill([tmp_path / "st"], clouds, enc, tmp_path / "run", StudentConfig(**TINY, epochs=1.5), progress=False)
    assert s["step"] == 12 and s["epochs"] == pytest.approx(1.6)  # ceil(1.5 x 60 / 8) = 12 batches of 8
    rec = json.loads((tmp_path / "run" / "distill.json").read_text())
    assert rec["student_steps"] == 12 and rec["student_epochs"] == 1.5
    with pytest.raises(UgtError, match="student.steps or student.epochs, not both"):
        validate(StudentConfig, {"steps": 10, "epochs": 2}, "cfg.yaml [student]")
    import ugt.student.distill as d

    seen = {}

    def fake(stores, library, s_encoder, out, scfg, dcfg, **kw):  # the parsed student config is what matters
        seen.update(steps=scfg.steps, epochs=scfg.epochs)
        return {"setting": "state", "step": 0, "resumed_from": 0, "device": "cpu", "objects": 0, "epochs": 0,
                "store_steps": 0, "loss": float("nan")}

    monkeypatch.setattr(d, "distill", fake)
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text("student: {blocks: 1, d_model: 16, heads: 2, ffn: 32, head_dims: [32], batch_size: 8, epochs: 3}\n")
    args = ["distill", "--store", str(tmp_path / "st"), "--library", str(tmp_path), "--out", str(tmp_path / "cli"),
            "--preset", str(cfg)]
    assert main(args) == 0 and seen == {"steps": 100_000, "epochs": 3.0}  # steps: the default, replaced in distill
    assert main(args + ["--steps", "2"]) == 0 and seen == {"steps": 2, "epochs": None}


def test_a_resident_table_that_runs_out_of_device_memory_streams_instead(tmp_path, monkeypatch, capsys):
    # auto: the table is estimated to fit, but building it runs out of GPU memory -> stream, and say so;
    # always: a one-line error instead
    import ugt.data.reader as reader
    from ugt.student.distill import DistillConfig, distill

    def oom(*a, **kw):
        raise torch.cuda.OutOfMemoryError("CUDA out of memory (simulated)")

    monkeypatch.setattr(reader, "ResidentSteps", oom)
    make_store(tmp_path / "st", ["a", "b"])
    enc = make_encoder(tmp_path / "enc.pt")
    clouds = {"a": np.random.rand(64, 3).astype(np.float32), "b": np.random.rand(50, 3).astype(np.float32)}
    s = distill([tmp_path / "st"], clouds, enc, tmp_path / "auto", StudentConfig(**TINY, steps=2), progress=False)
    assert s["resident"] is False and s["step"] == 2 and "streaming them instead" in capsys.readouterr().out
    with pytest.raises(UgtError, match="resident is always, but the stores' 60 steps do not fit"):
        distill([tmp_path / "st"], clouds, enc, tmp_path / "always", StudentConfig(**TINY, steps=2),
                DistillConfig(resident="always"), progress=False)
    assert not (tmp_path / "always").exists()

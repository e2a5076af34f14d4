"""Point-cloud encoders: Chamfer vs numpy, model shapes, S/V training, resume, eval/features, errors.

Everything runs on the CPU with small clouds (128 points) and batches so that the file takes seconds.
"""

import json

import numpy as np
import pytest
import torch

from ugt import UgtError, stack_versions
from ugt.encoders import EncoderConfig, SEncoder, VEncoder, chamfer_distance, read_log, train
from ugt.encoders.train import load_checkpoint, random_rotations

TINY = dict(points=128, batch_size=8, lr=1e-3, iterations=30, checkpoint_every=10, log_every=5,
            device="cpu", eval_rotations=2)


def _numpy_chamfer(a, b):
    """Brute force: full squared-distance matrix, mean of the row minima plus mean of the column minima."""
    d = ((a[:, :, None, :] - b[:, None, :, :]) ** 2).sum(-1)
    return d.min(2).mean(1) + d.min(1).mean(1)


def _numpy_chamfer_grad(a, b):
    """d CD / d a of the batch mean: from a's own nearest points, and from every b point whose nearest is in a."""
    B, N, _ = a.shape
    M = b.shape[1]
    d = ((a[:, :, None, :] - b[:, None, :, :]) ** 2).sum(-1)
    g = np.zeros_like(a)
    for k in range(B):
        j = d[k].argmin(1)
        g[k] += 2 * (a[k] - b[k, j]) / N
        i = d[k].argmin(0)
        for m in range(M):
            g[k, i[m]] += 2 * (a[k, i[m]] - b[k, m]) / M
    return g / B


def test_chamfer_matches_numpy_values_and_gradients():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(3, 17, 3))
    b = rng.normal(size=(3, 23, 3))
    ref = _numpy_chamfer(a, b)
    ta = torch.tensor(a, requires_grad=True)
    tb = torch.tensor(b)
    per = chamfer_distance(ta, tb, reduction="none")
    np.testing.assert_allclose(per.detach().numpy(), ref, rtol=1e-12)
    # A tiny chunk budget (many row/batch chunks) gives the same answer.
    np.testing.assert_allclose(chamfer_distance(ta, tb, reduction="none", budget=7).detach().numpy(), ref, rtol=1e-12)
    mean = chamfer_distance(ta, tb)
    assert mean.shape == () and abs(mean.item() - ref.mean()) < 1e-12
    mean.backward()
    np.testing.assert_allclose(ta.grad.numpy(), _numpy_chamfer_grad(a, b), atol=1e-12)
    # float32 agrees too (the dtype used in training).
    f32 = chamfer_distance(torch.tensor(a, dtype=torch.float32), tb.float(), reduction="none")
    np.testing.assert_allclose(f32.numpy(), ref, rtol=1e-5)
    assert chamfer_distance(ta, ta).item() == 0.0


def test_chamfer_gradcheck():
    g = torch.Generator().manual_seed(3)
    a = torch.randn(2, 5, 3, dtype=torch.float64, generator=g, requires_grad=True)
    b = torch.randn(2, 4, 3, dtype=torch.float64, generator=g, requires_grad=True)
    assert torch.autograd.gradcheck(lambda x, y: chamfer_distance(x, y, reduction="none"), (a, b))


def test_model_shapes_and_feature():
    torch.manual_seed(0)
    m = SEncoder(feature_dim=128, points=64).eval()
    x = torch.randn(3, 50, 3)
    z, recon = m(x)
    assert z.shape == (3, 128) and recon.shape == (3, 64, 3)
    assert torch.equal(m.encode(x), z)
    # Max-pooled: the feature ignores point order.
    torch.testing.assert_close(m.encode(x[:, torch.randperm(50)]), z)
    v = VEncoder(feature_dim=128, points=64)
    assert [p.shape for p in v.parameters()] == [p.shape for p in m.parameters()]
    with pytest.raises(ValueError):
        m.encode(torch.randn(3, 50))


def test_random_rotations_are_rotations():
    r = random_rotations(50, torch.Generator().manual_seed(0)).double()
    torch.testing.assert_close(r @ r.transpose(1, 2), torch.eye(3, dtype=torch.float64).expand(50, 3, 3), atol=1e-6, rtol=0)
    torch.testing.assert_close(torch.linalg.det(r), torch.ones(50, dtype=torch.float64), atol=1e-6, rtol=0)


def test_config_presets_and_bad_key(tmp_path):
    from ugt.config import load_section

    paper = load_section("paper", "encoder", EncoderConfig)
    assert (paper.batch_size, paper.lr, paper.iterations, paper.feature_dim, paper.points, paper.distill_weight) \
        == (100, 5e-4, 800_000, 128, 1024, 0.1)
    assert load_section("smoke", "encoder", EncoderConfig).iterations <= 100
    assert load_section("demo", "encoder", EncoderConfig).iterations >= 10_000
    bad = tmp_path / "bad.yaml"
    bad.write_text("encoder:\n  lerning_rate: 0.1\n")
    with pytest.raises(UgtError, match="unknown key 'lerning_rate'"):
        load_section(bad, "encoder", EncoderConfig)
    with pytest.raises(UgtError, match="device"):
        load_section("smoke", "encoder", EncoderConfig, {"device": "tpu"})


# ------------------------------------------------------------------------------------- with a library


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    from ugt.cli import main

    out = tmp_path_factory.mktemp("enclib") / "lib"
    assert main(["assets", "build", "--preset", "tiny", "--out", str(out), "--limit", "3", "--workers", "1"]) == 0
    return out


@pytest.fixture(scope="module")
def s_run(library, tmp_path_factory):
    out = tmp_path_factory.mktemp("s_run")
    summary = train("s", out, EncoderConfig(**TINY), library=library, progress=False)
    return out, summary


def _yaml(tmp_path, **kw):
    body = dict(TINY, **kw)
    p = tmp_path / "enc.yaml"
    p.write_text("encoder:\n" + "".join(f"  {k}: {v}\n" for k, v in body.items()))
    return p


def test_s_training_reduces_loss(s_run):
    out, summary = s_run
    rows = read_log(out)
    assert [r["iteration"] for r in rows] == [5, 10, 15, 20, 25, 30]
    assert rows[-1]["loss"] < 0.2 * rows[0]["loss"], rows
    assert all(r["distill"] == 0.0 and r["feat_dist"] is None for r in rows)
    ck = load_checkpoint(out)
    assert ck["iteration"] == 30 and ck["kind"] == "s" and ck["config"]["points"] == 128
    assert summary["iterations"] == 30 and json.loads((out / "train.json").read_text())["final_loss"] == rows[-1]["loss"]
    assert summary["versions"] == stack_versions()


def test_kill_and_resume_continue_the_curve(library, tmp_path):
    cfg = EncoderConfig(**dict(TINY, iterations=8, checkpoint_every=3, log_every=1))
    train("s", tmp_path / "ref", cfg, library=library, progress=False)
    ref = read_log(tmp_path / "ref")
    run = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):  # killed after iteration 5: the last checkpoint is iteration 3
        train("s", run, cfg, library=library, progress=False, stop_at=5)
    assert load_checkpoint(run)["iteration"] == 3 and len(read_log(run)) == 5
    s = train("s", run, cfg, library=library, progress=False, resume=True)
    got = read_log(run)
    assert s["resumed_from"] == 3 and load_checkpoint(run)["iteration"] == 8
    assert [r["iteration"] for r in got] == list(range(1, 9))  # rows 4-5 of the killed run were replaced
    np.testing.assert_allclose([r["loss"] for r in got], [r["loss"] for r in ref], rtol=1e-5)
    # A finished run re-run is a no-op that keeps the training run's summary (its samples/s: the H100 lease
    # of session 4 lost the encoder's speed to a pipeline re-run); asking for more iterations continues it.
    again = train("s", run, cfg, library=library, progress=False)
    assert again == json.loads((run / "train.json").read_text()) == s and s["samples_per_s"] > 0
    more = train("s", run, cfg.model_copy(update={"iterations": 10}), library=library, progress=False)
    assert more["iterations"] == 10 and [r["iteration"] for r in read_log(run)][-2:] == [9, 10]


def test_sigkill_mid_run_then_resume(library, tmp_path):
    """A real kill (SIGKILL, no cleanup) of `ugt encoder train`: the checkpoint on disk is whole, the resumed
    run starts from it, and its log continues without gaps or repeats, matching an uninterrupted run."""
    import os
    import signal
    import subprocess
    import sys
    import time

    cfg_path = _yaml(tmp_path, iterations=100_000, checkpoint_every=2, log_every=1, batch_size=4)
    run = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-c", "import sys; from ugt.cli import main; sys.exit(main(sys.argv[1:]))",
                             "encoder", "train", "--kind", "s", "--library", str(library), "--config", str(cfg_path),
                             "--out", str(run)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        while len(read_log(run)) < 5 and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.05)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    assert len(read_log(run)) >= 5
    at = load_checkpoint(run)["iteration"]
    assert at >= 2 and at % 2 == 0
    cfg = EncoderConfig(**dict(TINY, iterations=at + 3, checkpoint_every=2, log_every=1, batch_size=4))
    s = train("s", run, cfg, library=library, progress=False)
    assert s["resumed_from"] == at
    got = read_log(run)
    assert [r["iteration"] for r in got] == list(range(1, at + 4))
    train("s", tmp_path / "ref", cfg, library=library, progress=False)
    np.testing.assert_allclose([r["loss"] for r in got], [r["loss"] for r in read_log(tmp_path / "ref")], rtol=1e-5)


def _pairs(library, path, per_object=6, seed=0):
    """TEST ONLY partial clouds (the real ones come from the cameras): pose the complete cloud with a random
    rotation, pick a random view direction d, keep the points whose centred position p satisfies p.d > 0
    (the hemisphere facing the camera), and resample them with replacement to 128 points."""
    from ugt.assets.library import load_library

    rng = np.random.default_rng(seed)
    gen = torch.Generator().manual_seed(seed)
    partial, complete, ids = [], [], []
    for o in load_library(library):
        c = o.cloud().astype(np.float64)
        for r in random_rotations(per_object, gen).double().numpy():
            posed = c @ r.T + rng.normal(scale=0.1, size=3)
            d = rng.normal(size=3)
            keep = posed[(posed - posed.mean(0)) @ d > 0]
            partial.append(keep[rng.choice(len(keep), 128)])
            complete.append(posed[rng.choice(len(posed), 128, replace=False)])
            ids.append(o.id)
    np.savez(path, partial=np.array(partial, np.float32), complete=np.array(complete, np.float32),
             object_id=np.array(ids))
    return path


def test_v_training_with_and_without_distillation(library, s_run, tmp_path, capsys):
    from ugt.cli import main

    pairs = _pairs(library, tmp_path / "pairs.npz")
    cfg = _yaml(tmp_path, iterations=6, log_every=2, checkpoint_every=3)
    s_ckpt = s_run[0] / "checkpoint.pt"
    assert main(["encoder", "train", "--kind", "v", "--pairs", str(pairs), "--s-checkpoint", str(s_ckpt),
                 "--config", str(cfg), "--out", str(tmp_path / "v")]) == 0
    rows = read_log(tmp_path / "v")
    assert len(rows) == 3
    for r in rows:
        assert r["feat_dist"] > 0 and r["distill"] == pytest.approx(0.1 * r["feat_dist"], rel=1e-6)
        assert r["loss"] == pytest.approx(r["cd"] + r["distill"], rel=1e-6)
    # The ablation: distill term exactly 0; with an S-Encoder given, the raw feature distance is still logged.
    assert main(["encoder", "train", "--kind", "v", "--pairs", str(pairs), "--no-distill",
                 "--config", str(cfg), "--out", str(tmp_path / "v0")]) == 0
    rows0 = read_log(tmp_path / "v0")
    assert all(r["distill"] == 0.0 and r["feat_dist"] is None and r["loss"] == r["cd"] for r in rows0)
    assert main(["encoder", "train", "--kind", "v", "--pairs", str(pairs), "--no-distill", "--s-checkpoint",
                 str(s_ckpt), "--config", str(cfg), "--out", str(tmp_path / "v0s")]) == 0
    rows0s = read_log(tmp_path / "v0s")
    assert all(r["distill"] == 0.0 and r["feat_dist"] > 0 for r in rows0s)
    assert load_checkpoint(tmp_path / "v0")["config"]["distill_weight"] == 0.0


def test_eval_and_features(library, s_run, tmp_path, capsys):
    from ugt.cli import main
    from ugt.encoders import load_encoder
    from ugt.encoders.train import library_clouds

    out = s_run[0]
    assert main(["encoder", "eval", "--checkpoint", str(out), "--library", str(library),
                 "--out", str(tmp_path / "eval.json")]) == 0
    ev = json.loads((tmp_path / "eval.json").read_text())
    assert set(ev["splits"]) == {"train", "test_seen_category", "test_unseen_category"}
    assert ev["splits"]["train"]["objects"] == 3 and ev["splits"]["train"]["mean"] > 0 and ev["rotations"] == 2
    # Fixed seed: the same numbers again.
    assert main(["encoder", "eval", "--checkpoint", str(out), "--library", str(library),
                 "--out", str(tmp_path / "eval2.json")]) == 0
    assert json.loads((tmp_path / "eval2.json").read_text())["splits"] == ev["splits"]

    assert main(["encoder", "features", "--checkpoint", str(out), "--library", str(library),
                 "--out", str(tmp_path / "f.npz")]) == 0
    f = np.load(tmp_path / "f.npz")
    assert f["features"].shape == (3, 128) and f["features"].dtype == np.float32
    model, _ = load_encoder(out)
    ids, _, clouds = library_clouds(library, None, 128, 0)
    assert list(f["object_id"]) == ids
    np.testing.assert_allclose(f["features"], model.encode(torch.from_numpy(clouds)).detach().numpy(), rtol=1e-5, atol=1e-6)
    assert main(["encoder", "features", "--checkpoint", str(out), "--library", str(library),
                 "--out", str(tmp_path / "f.npy")]) == 0
    np.testing.assert_array_equal(np.load(tmp_path / "f.npy"), f["features"])
    assert json.loads((tmp_path / "f.npy.json").read_text())["object_id"] == ids
    # The downstream API: raw clouds anywhere in space get the same features (prepare centres them).
    from ugt.encoders import encode_clouds

    got = encode_clouds(model, load_checkpoint(out), clouds + np.float32([0.3, -0.2, 0.7]))
    np.testing.assert_allclose(got.numpy(), f["features"], rtol=1e-4, atol=1e-5)


def test_unit_normalisation(library, tmp_path):
    from ugt.encoders import prepare
    from ugt.encoders.train import library_clouds

    x = torch.randn(4, 50, 3) * torch.tensor([0.01, 0.02, 0.05]) + 3.0
    u = prepare(x, "unit")
    torch.testing.assert_close(u.mean(1), torch.zeros(4, 3), atol=1e-5, rtol=0)  # float32 at offset 3
    torch.testing.assert_close(u.norm(dim=-1).amax(1), torch.ones(4))
    _, _, c = library_clouds(library, "train", 128, 0, "unit")
    np.testing.assert_allclose(np.linalg.norm(c, axis=-1).max(1), 1.0, rtol=1e-5)
    s = train("s", tmp_path / "u", EncoderConfig(**dict(TINY, iterations=4, normalize="unit")), library=library,
              progress=False)
    assert s["iterations"] == 4 and load_checkpoint(tmp_path / "u")["config"]["normalize"] == "unit"


def test_bad_inputs_are_one_line_errors(library, s_run, tmp_path, capsys):
    from ugt.cli import main

    cfg = _yaml(tmp_path, iterations=2)
    bad_cfg = tmp_path / "bad.yaml"
    bad_cfg.write_text("encoder:\n  lerning_rate: 0.1\n")
    bad_pairs = tmp_path / "bad.npz"
    np.savez(bad_pairs, partial=np.zeros((2, 8, 3), np.float32), object_id=np.array(["a", "b"]))
    cases = [
        (["encoder", "eval", "--checkpoint", str(tmp_path / "nope.pt"), "--library", str(library)], "no encoder checkpoint"),
        (["encoder", "features", "--checkpoint", str(s_run[0]), "--library", str(tmp_path / "nolib"),
          "--out", str(tmp_path / "f.npz")], "no library.json"),
        (["encoder", "train", "--kind", "s", "--library", str(tmp_path / "nolib"), "--config", str(cfg),
          "--out", str(tmp_path / "a")], "no library.json"),
        (["encoder", "train", "--kind", "s", "--library", str(library), "--config", str(bad_cfg),
          "--out", str(tmp_path / "b")], "unknown key 'lerning_rate'"),
        (["encoder", "train", "--kind", "s", "--library", str(library), "--config", str(cfg), "--resume",
          "--out", str(tmp_path / "c")], "no checkpoint"),
        (["encoder", "train", "--kind", "v", "--pairs", str(bad_pairs), "--no-distill", "--config", str(cfg),
          "--out", str(tmp_path / "d")], "missing array 'complete'"),
        (["encoder", "train", "--kind", "v", "--pairs", str(bad_pairs), "--config", str(cfg),
          "--out", str(tmp_path / "e")], "--s-checkpoint"),
        (["encoder", "train", "--kind", "v", "--pairs", str(tmp_path / "none.npz"), "--no-distill",
          "--config", str(cfg), "--out", str(tmp_path / "g")], "pairs file not found"),
        (["encoder", "features", "--checkpoint", str(s_run[0]), "--library", str(library),
          "--out", str(tmp_path / "f.txt")], ".npz"),
    ]
    for argv, expect in cases:
        capsys.readouterr()
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert err.startswith("ugt: error:") and expect in err and "\n" not in err, (argv, err)
    # A run folder of the other kind, or with another model size, is refused instead of overwritten.
    with pytest.raises(UgtError, match="kind s run"):
        train("v", s_run[0], EncoderConfig(**dict(TINY, distill_weight=0.0)), pairs=_pairs(library, tmp_path / "p.npz", 1))
    with pytest.raises(UgtError, match="trained with"):
        train("s", s_run[0], EncoderConfig(**dict(TINY, points=64)), library=library, progress=False)


def _one_line_error(argv, capsys) -> str:
    from ugt.cli import main

    capsys.readouterr()
    assert main(argv) == 2, argv
    err = capsys.readouterr().err.strip()
    assert err.startswith("ugt: error:") and "\n" not in err, (argv, err)
    return err


def test_bad_train_input_leaves_no_out_folder(library, s_run, tmp_path, capsys):
    cfg = _yaml(tmp_path, iterations=2)
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(np.random.default_rng(0).bytes(4096))
    bad_ckpt = tmp_path / "garbage.pt"
    bad_ckpt.write_bytes(np.random.default_rng(1).bytes(512))
    pairs = _pairs(library, tmp_path / "pairs.npz", per_object=1)
    base = ["encoder", "train", "--config", str(cfg)]
    cases = [
        (["--kind", "s", "--library", str(tmp_path / "nope")], "no library.json"),
        (["--kind", "s", "--library", str(library), "--resume"], "--resume: no checkpoint"),
        (["--kind", "v", "--pairs", str(garbage), "--s-checkpoint", str(s_run[0])], str(garbage)),
        (["--kind", "v", "--pairs", str(garbage), "--no-distill"], "not a readable pairs .npz"),
        (["--kind", "v", "--pairs", str(pairs), "--s-checkpoint", str(bad_ckpt)], str(bad_ckpt)),
    ]
    for i, (args, expect) in enumerate(cases):
        out = tmp_path / f"run{i}"
        err = _one_line_error(base + args + ["--out", str(out)], capsys)
        assert expect in err, (args, err)
        assert not out.exists(), (args, "left", out)
    f = tmp_path / "afile"
    f.write_text("x")
    assert "is a file" in _one_line_error(base + ["--kind", "s", "--library", str(library), "--out", str(f)], capsys)


def test_eval_rejects_non_positive_rotations(library, s_run, tmp_path, capsys):
    for r in ("0", "-3"):
        out = tmp_path / f"eval{r}.json"
        err = _one_line_error(["encoder", "eval", "--checkpoint", str(s_run[0]), "--library", str(library),
                               "--rotations", r, "--out", str(out)], capsys)
        assert f"--rotations {r}" in err and "positive" in err
        assert not out.exists()

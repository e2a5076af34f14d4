"""Teacher-free V-Encoder pairs (``ugt encoder pairs --split``), eval on pairs, and tools/encoder_report.py.

CPU, tiny: the tiny library's first 5 objects (box_000, cylinder_000, sphere_000, mug_000 train; t_shape_000
test_unseen_category), poses settled for box, cylinder and t_shape only (2 rollout + 2 eval each), 48-pixel
cameras and 128-point clouds.
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

from ugt import UgtError

ROOT = Path(__file__).resolve().parents[1]
POSED = ["box_000", "cylinder_000", "t_shape_000"]
POSES_YAML = "poses:\n  train: 1\n  rollout: 2\n  eval: 2\n  worlds: 24\n  settle_seconds: 0.8\n  device: cpu\n"
SMALL = ["--resolution", "48", "--points", "128", "--worlds", "4"]


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    from ugt.cli import main

    root = tmp_path_factory.mktemp("pairlib")
    lib = root / "lib"
    assert main(["assets", "build", "--preset", "tiny", "--out", str(lib), "--limit", "5", "--workers", "1"]) == 0
    (root / "poses.yaml").write_text(POSES_YAML)
    assert main(["poses", "--library", str(lib), "--preset", str(root / "poses.yaml"), "--objects", *POSED]) == 0
    return lib


@pytest.fixture(scope="module")
def s_run(library, tmp_path_factory):
    from ugt.encoders import EncoderConfig, train

    out = tmp_path_factory.mktemp("pair_s")
    train("s", out, EncoderConfig(points=128, batch_size=4, iterations=4, log_every=2, checkpoint_every=4,
                                  device="cpu"), library=library, progress=False)
    return out


def _posed_mesh_distance(lib, oid, pose, points):
    """Distance of world-frame points to the object's mesh surface at pose (x, y, z, qx, qy, qz, qw)."""
    import trimesh

    from ugt.assets.library import load_library
    from ugt.encoders.pairs import pose_cloud

    mesh = load_library(lib)[oid].mesh()
    posed = trimesh.Trimesh(pose_cloud(np.asarray(mesh.vertices), pose), np.asarray(mesh.faces), process=False)
    _, dist, _ = trimesh.proximity.closest_point(posed, points)
    return dist


def test_pairs_from_env_cli_train_split(library, s_run, tmp_path, capsys):
    from ugt.assets.library import load_library
    from ugt.cli import main
    from ugt.encoders.pairs import pose_cloud, read_pairs_meta
    from ugt.encoders.train import load_pairs, read_log

    out = tmp_path / "p.npz"
    assert main(["encoder", "pairs", "--library", str(library), "--split", "train", "--objects", "box_000",
                 "cylinder_000", "--poses-per-object", "2", "--random-steps", "2", "--descend", "0.5", *SMALL,
                 "--out", str(out)]) == 0
    assert "4 pairs of 2 train objects (rollout poses, 2 random steps" in capsys.readouterr().out
    with np.load(out) as d:
        arrs = {k: d[k] for k in d.files}
    assert arrs["partial"].shape == (4, 128, 3) and arrs["complete"].shape == (4, 128, 3)
    assert sorted(arrs["object_id"].tolist()) == ["box_000", "box_000", "cylinder_000", "cylinder_000"]
    assert (arrs["partial_count"] > 0).all() and sorted(arrs["pose_index"].tolist()) == [0, 0, 1, 1]
    meta = read_pairs_meta(out)
    assert meta["source"] == "env" and meta["pose_use"] == "rollout" and meta["pairs"] == 4
    assert meta["dropped"] == {"empty": 0, "guard_reset": 0} and meta["cameras"]["resolution"] == 48
    lib = load_library(library)
    for i, oid in enumerate(arrs["object_id"]):
        pose = arrs["object_pose"][i]
        # the complete cloud is the canonical cloud (resampled to 128) at the object's pose when rendered
        canon = pose_cloud(lib[oid].cloud(), pose)
        d = np.linalg.norm(arrs["complete"][i][:, None] - canon[None], axis=-1).min(1)
        assert d.max() < 1e-5
        # the partial points are ray hits on the object's (convex) surface in that same pose
        assert _posed_mesh_distance(library, oid, pose, arrs["partial"][i]).max() < 1e-3
        assert np.linalg.norm(arrs["partial"][i].mean(0) - pose[:3]) < lib[oid].max_dim
    # `encoder train --kind v --pairs` reads the file unchanged; eval on pairs gives the documented metrics
    cfg = tmp_path / "enc.yaml"
    cfg.write_text("encoder:\n  points: 128\n  batch_size: 4\n  iterations: 3\n  log_every: 1\n  device: cpu\n")
    assert main(["encoder", "train", "--kind", "v", "--pairs", str(out), "--s-checkpoint", str(s_run),
                 "--config", str(cfg), "--out", str(tmp_path / "v")]) == 0
    assert len(read_log(tmp_path / "v")) == 3 and load_pairs(out)["partial"].shape == (4, 128, 3)
    assert main(["encoder", "eval", "--checkpoint", str(tmp_path / "v"), "--pairs", str(out), "--s-checkpoint",
                 str(s_run), "--out", str(tmp_path / "ev.json")]) == 0
    ev = json.loads((tmp_path / "ev.json").read_text())
    assert ev["input"] == "partial" and ev["pairs_count"] == 4 and ev["objects"] == 2 and ev["split"] == "train"
    m = ev["metrics"]
    assert set(m) == {"chamfer_partial", "chamfer_complete", "partial_vs_complete", "feature_distance", "s_feature_norm"}
    assert set(m["chamfer_partial"]["per_object"]) == {"box_000", "cylinder_000"}
    assert all(np.isfinite(v["mean"]) and v["mean"] > 0 for v in m.values())
    # an S-Encoder on the complete clouds (its default input): no feature distance without --s-checkpoint
    assert main(["encoder", "eval", "--checkpoint", str(s_run), "--pairs", str(out), "--out", str(tmp_path / "s.json")]) == 0
    es = json.loads((tmp_path / "s.json").read_text())
    assert es["input"] == "complete" and "feature_distance" not in es["metrics"]


def test_held_out_split_uses_eval_poses(library):
    from ugt.encoders.pairs import pairs_from_env
    from ugt.sim.cameras import CameraConfig
    from ugt.sim.poses import load_poses

    p = pairs_from_env(library, "test_unseen_category", 2, cameras=CameraConfig(resolution=48, num_points=64),
                       complete_points=64, worlds=8, progress=False)
    assert p["meta"]["pose_use"] == "eval" and p["meta"]["objects"] == 1 and len(p["object_id"]) == 2
    stored = load_poses(library, "t_shape_000", "eval")
    # no random steps: the object is rendered exactly at the stored pose it was reset to
    np.testing.assert_allclose(p["object_pose"], stored[p["pose_index"]], atol=1e-5)
    # seeded: the same call gives the same pairs
    q = pairs_from_env(library, "test_unseen_category", 2, cameras=CameraConfig(resolution=48, num_points=64),
                       complete_points=64, worlds=8, progress=False)
    np.testing.assert_array_equal(p["partial"], q["partial"])
    # cameras that keep nothing (crop box above the scene): every pose is an empty view, which is an error
    with pytest.raises(UgtError, match="non-empty partial cloud"):
        pairs_from_env(library, "test_unseen_category", 1, worlds=8, progress=False,
                       cameras=CameraConfig(resolution=16, num_points=16, crop_lo=(-1, -1, 1.9), crop_hi=(1, 1, 2.0)))


def test_pairs_and_eval_errors_are_one_line(library, s_run, tmp_path, capsys):
    from ugt.cli import main

    nolib = tmp_path / "noposes"
    nolib.mkdir()
    shutil.copy(library / "library.json", nolib / "library.json")  # the same objects, no poses.json
    base = ["encoder", "pairs", "--library", str(library), "--out", str(tmp_path / "x.npz")]
    cases = [
        (base, "exactly one source"),
        (base + ["--store", str(tmp_path), "--split", "train"], "not both"),
        (base + ["--split", "training", "--poses-per-object", "1"], "unknown split 'training'"),
        (base + ["--split", "train"], "needs --poses-per-object"),
        (base + ["--split", "train", "--poses-per-object", "1"], "'sphere_000' has no settled poses"),
        (base + ["--split", "train", "--objects", "box_000", "--poses-per-object", "3"], "fewer than --poses-per-object 3"),
        (base + ["--split", "train", "--objects", "t_shape_000", "--poses-per-object", "1"],
         "in split test_unseen_category, not train"),
        (base + ["--split", "train", "--objects", "nope_000", "--poses-per-object", "1"], "no object 'nope_000'"),
        (base + ["--split", "train", "--poses-per-object", "1", "--max-pairs", "5"], "--max-pairs goes with --store"),
        (base + ["--store", str(tmp_path), "--poses-per-object", "1"], "--poses-per-object goes with --split"),
        (["encoder", "pairs", "--library", str(nolib), "--out", str(tmp_path / "x.npz"), "--split",
          "test_unseen_category", "--poses-per-object", "1"], "no poses.json"),
        (base + ["--split", "train", "--objects", "box_000", "--poses-per-object", "1", "--out", str(tmp_path / "x.txt")],
         ".npz"),
        (["encoder", "eval", "--checkpoint", str(s_run)], "exactly one of --library"),
        (["encoder", "eval", "--checkpoint", str(s_run), "--library", str(library), "--s-checkpoint", str(s_run)],
         "go with --pairs"),
    ]
    for argv, expect in cases:
        capsys.readouterr()
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert err.startswith("ugt: error:") and expect in err and "\n" not in err, (argv, err)


def test_report_paired_comparison():
    sys.path.insert(0, str(ROOT / "tools"))
    try:
        import encoder_report
    finally:
        sys.path.pop(0)
    r = encoder_report.paired({"a": 1.0, "b": 2.0, "c": 5.0}, {"a": 2.0, "b": 2.5, "c": 4.0, "d": 9.0})
    assert r["objects"] == 3 and r["a_lower_on"] == 2
    assert r["mean_diff"] == pytest.approx((-1.0 - 0.5 + 1.0) / 3)
    assert r["sem_diff"] == pytest.approx(np.std([-1.0, -0.5, 1.0], ddof=1) / np.sqrt(3))
    assert r["relative"] == pytest.approx((8 / 3 - 8.5 / 3) / (8.5 / 3))
    assert encoder_report.paired({"a": 1.0}, {"b": 1.0}) is None


def test_encoder_report_end_to_end_tiny(library, tmp_path):
    """The whole report at toy sizes on the fixture library (poses already settled: nothing to re-settle)."""
    import subprocess

    out, js = tmp_path / "rep", tmp_path / "enc.json"
    cmd = [sys.executable, str(ROOT / "tools" / "encoder_report.py"), "--out", str(out), "--json", str(js),
           "--library", str(library), "--train-poses", "2",
           "--eval-poses", "2", "--iterations", "4", "--batch", "4", "--points", "64", "--resolution", "32",
           "--worlds", "8", "--random-steps", "1", "--rotations", "1"]
    # the report settles every object without poses: give it a copy that lists only the posed ones
    lib = tmp_path / "lib"
    shutil.copytree(library, lib)
    rec = json.loads((lib / "library.json").read_text())
    rec["objects"] = [o for o in rec["objects"] if o["id"] in POSED]
    (lib / "library.json").write_text(json.dumps(rec))
    cmd[cmd.index("--library") + 1] = str(lib)
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    rep = json.loads(js.read_text())
    assert rep["library"]["with_poses"] == {"train": 2, "test_seen_category": 0, "test_unseen_category": 1}
    assert set(rep["chamfer"]["v_encoder_distill"]) == {"train", "test_unseen_category"}
    assert rep["ablation"]["train"]["chamfer_partial"]["paired"]["objects"] == 2
    assert rep["train"]["v_encoder_no_distill"]["iterations"] == 4 and rep["card"].startswith("cpu: ")
    assert "CPU scale" in rep["scale"] and "| V-Encoder (distill 0.1) |" in rep["table"]
    for k in ("library", "poses", "s_encoder", "pairs_train_fit", "v_encoder_distill", "eval", "total"):
        assert k in rep["seconds"]


@pytest.mark.parametrize("flag, value, key", [("--resolution", "-5", "resolution"), ("--points", "0", "num_points")])
def test_bad_camera_flags_are_one_line_naming_the_flag(library, tmp_path, capsys, flag, value, key):
    from ugt.cli import main

    out = tmp_path / "ep1.npz"
    capsys.readouterr()
    assert main(["encoder", "pairs", "--library", str(library), "--split", "train", "--objects", "box_000",
                 "--poses-per-object", "1", "--device", "cpu", "--out", str(out), flag, value]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("ugt: error:") and "\n" not in err, err
    assert f"{flag} {value}" in err and f"'{key}'" in err and "ValidationError" not in err
    assert not out.exists() and list(tmp_path.iterdir()) == []

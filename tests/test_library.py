"""Object library: per-object processing, the USD round trip into Newton, robustness, resume, CLI."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import trimesh

from ugt import UgtError
from ugt.assets.config import LibraryConfig
from ugt.assets.library import build_library, import_library, library_info, load_library
from ugt.assets.process import ProcessParams, check_mesh, sample_cloud

CLOUD = 256


def small_config(**kw) -> LibraryConfig:
    # box/cylinder are convex (one hull); t_shape is not (CoACD), and decomposes in well under a second.
    base = dict(seed=0, seen_families=["box", "cylinder"], unseen_families=["t_shape"], train_per_family=1,
                test_seen_per_family=1, test_unseen_per_family=1, min_size=0.05, max_size=0.10,
                cloud_points=CLOUD, coacd_max_hulls=8, coacd_threshold=0.1)
    base.update(kw)
    return LibraryConfig(**base)


@pytest.fixture(scope="module")
def lib_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("lib")
    result = build_library(small_config(), out, preset="test", workers=2)
    assert not result.failed, result.summary()
    assert len(result.built) == 5
    return out


def no_tmp_left(root: Path) -> bool:
    return not list((root / "objects").glob(".tmp-*"))


# ------------------------------------------------------------------------------------------ object files


def test_layout_and_meta(lib_dir):
    lib = load_library(lib_dir)
    assert sorted(lib.ids()) == ["box_000", "box_001", "cylinder_000", "cylinder_001", "t_shape_000"]
    assert lib.ids(split="train") == ["box_000", "cylinder_000"]
    assert lib.ids(split="test_seen_category") == ["box_001", "cylinder_001"]
    assert lib.ids(split="test_unseen_category") == ["t_shape_000"]
    assert lib.categories() == ["box", "cylinder", "t_shape"]
    rec = json.loads((lib_dir / "library.json").read_text())
    assert rec["counts"]["splits"] == {"train": 2, "test_seen_category": 2, "test_unseen_category": 1}
    assert rec["complete"] and rec["failures"] == [] and rec["seed"] == 0 and rec["preset"] == "test"
    for o in lib:
        mesh = o.mesh()
        assert mesh.is_watertight
        # Object frame: origin at the centre of mass of the uniform solid.
        assert np.allclose(mesh.center_mass, 0.0, atol=1e-6)
        assert o.mass == pytest.approx(mesh.volume * 500.0, rel=1e-4)
        assert np.allclose(o.inertia, mesh.moment_inertia * 500.0, rtol=1e-3, atol=1e-12)
        assert 0.05 - 1e-6 <= o.max_dim <= 0.10 + 1e-6
        assert o.meta["n_pieces"] == len(o.piece_paths) >= 1
        assert len(o.meta["translation"]) == 3
        for p in o.pieces():
            assert p.volume == pytest.approx(p.convex_hull.volume, rel=1e-6)  # each piece is convex
        cloud = o.cloud()
        assert cloud.dtype == np.float32 and cloud.shape == (CLOUD, 3)
    assert lib["box_000"].convex and lib["box_000"].meta["n_pieces"] == 1
    assert not lib["t_shape_000"].convex and lib["t_shape_000"].meta["n_pieces"] >= 2


def test_cloud_on_surface(lib_dir):
    for o in load_library(lib_dir):
        _, dist, _ = trimesh.proximity.closest_point(o.mesh(), o.cloud().astype(np.float64))
        assert dist.max() < 1e-4, o.id


def test_fps_covers_better_than_random():
    from scipy.spatial import cKDTree

    mesh = check_mesh(trimesh.creation.annulus(0.02, 0.05, 0.03), 1.0, ProcessParams())
    dense, _ = trimesh.sample.sample_surface(mesh, 40000, seed=123)
    fps = sample_cloud(mesh, CLOUD, seed=7)
    rnd, _ = trimesh.sample.sample_surface(mesh, CLOUD, seed=7)
    gap_fps = cKDTree(fps).query(dense)[0].max()
    gap_rnd = cKDTree(rnd).query(dense)[0].max()
    assert gap_fps < 0.8 * gap_rnd, (gap_fps, gap_rnd)


def test_usd_reloads_in_newton(lib_dir):
    from ugt.assets.object_usd import newton_readback

    lib = load_library(lib_dir)
    for oid in ("box_000", "t_shape_000"):
        o = lib[oid]
        r = newton_readback(o.usd_path)
        assert r["bodies"] == 1
        assert r["mass"] == pytest.approx(o.mass, rel=1e-5)
        assert r["collision_shapes"] == o.meta["n_pieces"]
        # USD stores float32: compare to the tensor's scale, not element-wise (near-zero off-diagonals).
        assert np.abs(r["inertia"] - o.inertia).max() <= 1e-5 * np.abs(o.inertia).max()
        assert np.allclose(r["com"], 0.0, atol=1e-7)
        assert all(mu == pytest.approx(1.0) for mu in r["friction"])


# -------------------------------------------------------------------------------------------- resume


def test_second_run_builds_nothing(lib_dir):
    result = build_library(small_config(), lib_dir, preset="test", workers=2)
    assert result.built == [] and len(result.skipped) == 5 and result.exit_code() == 0


def test_killed_build_resumes(tmp_path, lib_dir):
    out = tmp_path / "lib"
    shutil.copytree(lib_dir, out)
    shutil.rmtree(out / "objects" / "box_001")  # killed before this object was moved into place
    (out / "objects" / "cylinder_000" / "cloud.npy").unlink()  # a broken object
    stale = out / "objects" / ".tmp-box_001-999999999"  # a half-written object of a dead process
    (stale / "pieces").mkdir(parents=True)
    (stale / "mesh.obj").write_text("v 0 0 0\n")
    (out / "library.json").unlink()  # killed before the final library.json
    result = build_library(small_config(), out, preset="test", workers=2)
    assert sorted(result.built) == ["box_001", "cylinder_000"]
    assert len(result.skipped) == 3
    assert no_tmp_left(out)
    assert len(load_library(out)) == 5


def test_config_change_rebuilds(tmp_path, lib_dir):
    out = tmp_path / "lib"
    shutil.copytree(lib_dir, out)
    result = build_library(small_config(cloud_points=128), out, preset="test", workers=1, limit=1)
    assert result.built == ["box_000"]
    assert load_library(out)["box_000"].cloud().shape == (128, 3)


def test_limit_builds_first_objects(tmp_path):
    result = build_library(small_config(), tmp_path, preset="test", workers=1, limit=2)
    assert result.built == ["box_000", "cylinder_000"]  # index-major: one of each family first
    rec = json.loads((tmp_path / "library.json").read_text())
    assert not rec["complete"] and rec["n_jobs"] == 5


# -------------------------------------------------------------------------------------------- bad input


def _obj(path: Path, mesh: trimesh.Trimesh) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    mesh.export(path)
    return path


def _write_obj_text(path: Path, vertices, faces) -> Path:
    lines = [f"v {x} {y} {z}" for x, y, z in vertices] + [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    path.write_text("\n".join(lines) + "\n")
    return path


def _edge_joined_cubes() -> trimesh.Trimesh:
    """Two 4 cm cubes sharing one edge, vertices merged: that edge has four faces."""
    cube = trimesh.creation.box((0.04, 0.04, 0.04))
    other = cube.copy()
    other.apply_translation([0.04, 0.0, 0.04])
    pair = trimesh.util.concatenate([cube, other])
    pair.merge_vertices()
    return pair


@pytest.fixture(scope="module")
def bad_folder(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("bad")
    box = trimesh.creation.box((0.06, 0.04, 0.03))
    _obj(root / "good_box.obj", box)
    _obj(root / "good_sphere.stl", trimesh.creation.icosphere(2, radius=0.03))
    v = np.array(box.vertices)
    v[0] = [np.nan, 0, 0]
    _write_obj_text(root / "nan_box.obj", v, box.faces)
    v = np.array(box.vertices)
    v[3] = [0, np.inf, 0]
    _write_obj_text(root / "inf_box.obj", v, box.faces)
    (root / "empty_file.obj").write_bytes(b"")
    (root / "garbage_file.stl").write_bytes(b"solid \x00\x01\x02 this is not a mesh \xff\xfe" * 20)
    _write_obj_text(root / "flat_plane.obj", [[0, 0, 0], [0.05, 0, 0], [0.05, 0.05, 0], [0, 0.05, 0]],
                    [[0, 1, 2], [0, 2, 3]])
    _obj(root / "open_tube.obj", trimesh.creation.cylinder(0.02, 0.06, sections=24))
    tube = trimesh.load(root / "open_tube.obj", force="mesh")
    caps = np.abs(tube.face_normals[:, 2]) > 0.9  # drop both caps: two 24-edge holes
    _write_obj_text(root / "open_tube.obj", tube.vertices, tube.faces[~caps])  # MeshFix closes it: it builds
    # two cubes that share one edge only (an edge of four faces): split into the cubes and fused again, it builds
    pair = _edge_joined_cubes()
    _write_obj_text(root / "edge_joined_cubes.obj", pair.vertices, pair.faces)
    _obj(root / "huge_box.obj", trimesh.creation.box((10.0, 6.0, 4.0)))
    _obj(root / "tiny_box.obj", trimesh.creation.box((0.001, 0.0008, 0.0005)))
    # a 1 mm sheet (mean thickness 2 V / A = 0.96 mm) is refused; a 5 mm plate (4.2 mm) builds
    _obj(root / "thin_sheet.obj", trimesh.creation.box((0.05, 0.05, 0.001)))
    _obj(root / "plate.obj", trimesh.creation.box((0.05, 0.05, 0.005)))
    (root / "splits.json").write_text(json.dumps({"train": ["good_box.obj"],
                                                  "test_seen_category": ["missing/ghost.obj"]}))
    return root


def test_bad_inputs_reported_rest_builds(bad_folder, tmp_path):
    out = tmp_path / "lib"
    result = import_library(bad_folder, out, fmt="meshes", workers=2)
    reasons = {name.split(" ")[0]: reason for name, reason in result.failed}
    expect = {
        "nan_box": "not finite (NaN)",
        "inf_box": "not finite (inf)",
        "empty_file": "empty file",
        "garbage_file": "",
        "flat_plane": "zero volume",
        "huge_box": "outside [0.01, 0.5] m",
        "tiny_box": "outside [0.01, 0.5] m",
        "thin_sheet": "mean wall thickness 0.96 mm (2 x volume / area) is below 2 mm",
        "missing-ghost": "split entry without a mesh",
    }
    assert set(reasons) == set(expect), result.summary()
    for name, text in expect.items():
        assert text in reasons[name], (name, reasons[name])
    assert sorted(result.built) == ["edge_joined_cubes", "good_box", "good_sphere", "open_tube", "plate"]
    assert result.exit_code() == 0
    assert no_tmp_left(out)
    assert sorted(p.name for p in (out / "objects").iterdir()) == ["edge_joined_cubes", "good_box", "good_sphere",
                                                                   "open_tube", "plate"]
    cubes = json.loads((out / "objects" / "edge_joined_cubes" / "meta.json").read_text())
    assert cubes["volume"] == pytest.approx(2 * 0.04**3, rel=1e-6)  # both cubes, nothing dropped
    tube = json.loads((out / "objects" / "open_tube" / "meta.json").read_text())
    assert "MeshFix" in tube["note"] and tube["extents"][2] == pytest.approx(0.06, abs=1e-3)
    rec = json.loads((out / "library.json").read_text())
    assert {f["id"] for f in rec["failures"]} == set(expect)
    summary = result.summary()
    assert "failed huge_box" in summary and "split entry without a mesh" in summary
    info = library_info(out)
    assert "failures: 9" in info and "train: 5" in info


def test_nothing_usable_exits_nonzero(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    (src / "empty.obj").write_bytes(b"")
    _obj(src / "huge.obj", trimesh.creation.box((10.0, 6.0, 4.0)))
    result = import_library(src, tmp_path / "lib", workers=1)
    assert result.exit_code() != 0 and len(result.failed) == 2 and result.usable == 0

    from ugt.cli import main

    assert main(["assets", "import", str(src), "--out", str(tmp_path / "lib2"), "--workers", "1"]) == 2
    record = json.loads((tmp_path / "lib2" / "library.json").read_text())  # the failures, kept for the re-run
    assert record["complete"] is False and record["objects"] == [] and len(record["failures"]) == 2


def test_worker_exception_becomes_failure(tmp_path, monkeypatch):
    from ugt.assets import library as L

    def boom(*a, **k):
        raise RuntimeError("synthetic bug")

    monkeypatch.setattr("ugt.assets.process.process_object", boom)
    res = L._build_one(L.procedural_jobs(small_config())[0], str(tmp_path), ProcessParams())
    assert res["status"] == "failed" and "RuntimeError: synthetic bug" in res["reason"]


def test_worker_crash_becomes_failure(tmp_path, monkeypatch):
    # The worker building cylinder_000 dies with os._exit (as on a native fault); spawned workers see the env.
    monkeypatch.setenv("UGT_FAULT_CRASH_OBJECT", "cylinder_000")
    result = build_library(small_config(), tmp_path, preset="test", workers=2, limit=3)
    assert sorted(result.built) == ["box_000", "t_shape_000"]
    assert [n for n, _ in result.failed] == ["cylinder_000"] and "worker process died" in result.failed[0][1]
    assert no_tmp_left(tmp_path)


def test_hung_object_times_out_and_the_rest_build(tmp_path, monkeypatch):
    # The worker building cylinder_000 never returns (as a stalled decomposition would): its SIGALRM kills
    # it after the per-object limit, the others build, and the failure names the timeout and the fix.
    monkeypatch.setenv("UGT_FAULT_HANG_OBJECT", "cylinder_000")
    result = build_library(small_config(), tmp_path, preset="test", workers=2, limit=3, timeout_s=4)
    assert sorted(result.built) == ["box_000", "t_shape_000"]
    assert [n for n, _ in result.failed] == ["cylinder_000"]
    assert "timed out after" in result.failed[0][1] and "--object-timeout 4" in result.failed[0][1]
    assert no_tmp_left(tmp_path)
    with pytest.raises(UgtError, match="--object-timeout -1"):
        build_library(small_config(), tmp_path, preset="test", workers=1, limit=1, timeout_s=-1)


# ------------------------------------------------------------------------------------------------ CLI


def test_cli_build_and_info(tmp_path, capsys):
    from ugt.cli import main

    out = tmp_path / "tiny"
    assert main(["assets", "build", "--preset", "tiny", "--out", str(out), "--limit", "3", "--workers", "2"]) == 0
    text = capsys.readouterr().out
    assert "3 built" in text
    assert main(["assets", "info", str(out)]) == 0
    text = capsys.readouterr().out
    assert "preset tiny" in text and "3 objects" in text and "incomplete" in text
    assert main(["assets", "info", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["counts"]["total"] == 3 and info["convex"] == 3 and info["max_dim_m"]["max"] <= 0.10 + 1e-9
    assert main(["assets", "build", "--preset", "tiny", "--out", str(out), "--limit", "3"]) == 0
    assert "0 built, 3 skipped" in capsys.readouterr().out
    # A folder without a library is a one-line error, exit 2.
    assert main(["assets", "info", str(tmp_path / "nowhere")]) == 2
    assert "no library.json" in capsys.readouterr().err


def test_meshfix_refused_where_it_drops_parts():
    """MeshFix mends two cubes joined by one edge by deleting one cube; the repair refuses that (half the
    length lost) and says so."""
    from ugt.assets.process import MeshError, _meshfix

    pair = _edge_joined_cubes()
    assert not pair.is_watertight
    with pytest.raises(MeshError, match="MeshFix closed the mesh only by dropping parts"):
        _meshfix(pair)


def test_a_damaged_library_index_or_object_file_is_one_line_naming_it(tmp_path, lib_dir, capsys):
    from ugt.cli import main

    lib = tmp_path / "lib"
    shutil.copytree(lib_dir, lib)
    good = (lib / "library.json").read_text()
    record = json.loads(good)
    no_mass = {k: v for k, v in record["objects"][0].items() if k != "mass"}
    for bad, why in (("[1, 2]", "must be a JSON object"), ("\udcff", "not a readable library index"),
                     (json.dumps({"format": 1, "objects": [{"id": "x"}]}), "object entry 'x'.* has no 'category'"),
                     (json.dumps({**record, "objects": [no_mass]}), "object 'box_000''s entry has no 'mass'")):
        (lib / "library.json").write_bytes(bad.encode("utf-8", "surrogateescape"))
        assert main(["assets", "info", str(lib)]) == 2
        err = capsys.readouterr().err
        assert str(lib / "library.json") in err and "ugt assets build --out" in err and "Traceback" not in err
        with pytest.raises(UgtError, match=why):
            list(o.mass for o in load_library(lib))  # an entry's fields are checked where they are read
    (lib / "library.json").write_text(good)
    obj = load_library(lib)["box_000"]
    obj.cloud_path.write_bytes(b"not numpy")
    with pytest.raises(UgtError, match=r"cloud\.npy: not a readable point cloud of box_000.*delete .*box_000"):
        obj.cloud()
    np.save(obj.cloud_path, np.zeros((4, 2), np.float32))
    with pytest.raises(UgtError, match=r"has shape \(4, 2\), not \[N, 3\]"):
        obj.cloud()


def test_a_mesh_file_that_is_not_utf8_imports(tmp_path):
    # an OBJ with a latin-1 comment: trimesh decodes it through charset-normalizer (a dependency for this)
    src = tmp_path / "src"
    src.mkdir()
    text = trimesh.exchange.obj.export_obj(trimesh.creation.box((0.06, 0.05, 0.04)))
    (src / "cafe.obj").write_bytes(b"# caf\xe9 box\n" + text.encode())
    result = import_library(src, tmp_path / "lib", workers=1)
    assert result.usable == 1 and not result.failed, result.summary()


def test_zero_workers_is_refused(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    _obj(src / "box.obj", trimesh.creation.box((0.06, 0.05, 0.04)))
    with pytest.raises(UgtError, match="--workers 0: give at least 1"):
        import_library(src, tmp_path / "lib", workers=0)

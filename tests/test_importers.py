"""Importers on small synthetic folders in each layout: meshes, UniDexGrasp++, DexGraspNet."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from ugt import UgtError
from ugt.assets.importers import detect_format, parse_split_file, scan
from ugt.assets.library import import_library, load_library


def _export(mesh: trimesh.Trimesh, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    mesh.export(path)
    return path


def _decomposed(scale: float) -> trimesh.Scene:
    """Two overlapping boxes (an L), like a CoACD decomposition saved as one OBJ with one part per hull."""
    a = trimesh.creation.box((1.0, 0.4, 0.4))
    b = trimesh.creation.box((0.4, 0.4, 0.6))
    b.apply_translation([0.3, 0.0, 0.45])
    for m in (a, b):
        m.apply_scale(scale)
    return trimesh.Scene({"convex_0": a, "convex_1": b})


def _write_scene_obj(scene: trimesh.Scene, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(trimesh.exchange.obj.export_obj(scene, include_normals=False, include_texture=False))
    return path


# ---------------------------------------------------------------------------------------------- parsing


def test_parse_odd_split_lines(tmp_path):
    f = tmp_path / "train_set_results.yaml"
    f.write_text("    'sem/Mug-10f6e0':[0.06],[0.964],\n"
                 "    'core/bottle-1a7b':[0.06, 0.1],\n"
                 "junk line without an entry\n"
                 "    \"sem/Cat-f0b4\": [0.12],[0.5]\n")
    assert parse_split_file(f) == [("sem/Mug-10f6e0", [0.06]), ("core/bottle-1a7b", [0.06, 0.1]),
                                   ("sem/Cat-f0b4", [0.12])]


def test_detect_and_unknown(tmp_path):
    with pytest.raises(UgtError, match="no meshes found"):
        detect_format(tmp_path)
    with pytest.raises(UgtError, match="does not exist"):
        scan(tmp_path / "nope")


# ----------------------------------------------------------------------------------------------- meshes


def test_meshes_folder(tmp_path):
    src = tmp_path / "src"
    _export(trimesh.creation.box((0.05, 0.04, 0.03)), src / "mugs" / "a.obj")
    _export(trimesh.creation.cylinder(0.02, 0.07), src / "mugs" / "b.stl")
    _export(trimesh.creation.icosphere(2, radius=0.03), src / "bottle_1.ply")
    _export(trimesh.creation.capsule(0.05, 0.02), src / "toy-7.glb")
    _export(trimesh.creation.box((1.0, 0.5, 0.5)), src / "unit" / "big.obj")  # unit-normalised -> 0.10 m
    _export(trimesh.creation.box((30.0, 20.0, 10.0)), src / "mm" / "part.stl")  # millimetres: scale given
    (src / "splits.json").write_text(json.dumps({
        "train": ["mugs/a.obj", {"path": "mm/part.stl", "scale": 0.001}],
        "test_seen_category": ["mugs/b"],
        "test_unseen_category": [{"path": "toy-7.glb", "category": "Gadget"}],
    }))
    assert detect_format(src) == "meshes"
    out = tmp_path / "lib"
    result = import_library(src, out, workers=2)
    assert not result.failed, result.summary()
    lib = load_library(out)
    assert sorted(lib.ids()) == ["bottle_1", "mm-part", "mugs-a", "mugs-b", "toy-7", "unit-big"]
    assert lib["mugs-a"].category == "mugs" and lib["mugs-a"].split == "train"
    assert lib["mugs-b"].split == "test_seen_category"
    assert lib["toy-7"].category == "gadget" and lib["toy-7"].split == "test_unseen_category"
    assert lib["bottle_1"].category == "bottle" and lib["bottle_1"].split == "train"  # unlisted -> train
    assert lib["unit-big"].max_dim == pytest.approx(0.10) and lib["unit-big"].meta["scale"] == pytest.approx(0.1)
    assert lib["mm-part"].max_dim == pytest.approx(0.03) and lib["mm-part"].meta["scale"] == 0.001
    assert lib["mugs-a"].max_dim == pytest.approx(0.05) and lib["mugs-a"].meta["scale"] == 1.0
    assert any("not named in splits.json" in n for n in result.notes)
    rec = json.loads((out / "library.json").read_text())
    assert rec["kind"] == "import" and rec["source_format"] == "meshes"


# ------------------------------------------------------------------------------------------ unidexgrasp


def test_unidexgrasp_layout(tmp_path):
    root = tmp_path / "udg"
    ms = root / "meshdatav3_scaled"
    for key, scales in {"sem/Mug-abc123": (0.06, 0.10), "core/bottle-def456": (0.06,), "sem/Cat-zzz9": (0.08,)}.items():
        for s in scales:
            sss = f"{int(round(s * 100)):03d}"
            _write_scene_obj(_decomposed(s), ms / key / "coacd" / f"decomposed_{sss}.obj")
    # The dataset's point cloud of one pair: on the surface, with an extra column (their files have more).
    mesh = trimesh.boolean.union(list(_decomposed(0.06).dump()), engine="manifold")
    pts, _ = trimesh.sample.sample_surface(mesh, 1024, seed=0)
    pc = np.hstack([pts, np.ones((1024, 1))]).astype(np.float32)
    pc_path = root / "meshdatav3_pc_fps" / "sem" / "Mug-abc123" / "coacd" / "pc_fps1024_006.npy"
    pc_path.parent.mkdir(parents=True)
    np.save(pc_path, pc)
    cfg = root / "cfg"
    cfg.mkdir()
    (cfg / "train_set.yaml").write_text("    'sem/Mug-abc123':[0.06, 0.1],[0.9, 0.8],\n"
                                        "    'core/bottle-def456':[0.06],\n"
                                        "    'core/bottle-def456':[0.06],\n")  # repeated pair: once
    (cfg / "test_set_seen_cat.yaml").write_text("    'core/bottle-def456':[0.1],[0.5],\n")  # no such mesh
    (cfg / "test_set_unseen_cat.yaml").write_text("    'sem/Cat-zzz9':[0.08],[0.7],\n")
    assert detect_format(root) == "unidexgrasp"
    out = tmp_path / "lib"
    result = import_library(root, out, workers=2)
    assert [n.split(" ")[0] for n, _ in result.failed] == ["core-bottle-def456_010"]
    assert "split entry without a mesh" in result.failed[0][1]
    lib = load_library(out)
    assert lib.ids() == ["sem-Mug-abc123_006", "sem-Mug-abc123_010", "core-bottle-def456_006", "sem-Cat-zzz9_008"]
    assert lib.ids(split="train") == ["sem-Mug-abc123_006", "sem-Mug-abc123_010", "core-bottle-def456_006"]
    assert lib.ids(split="test_unseen_category") == ["sem-Cat-zzz9_008"]
    assert lib.categories() == ["bottle", "cat", "mug"]
    m6, m10 = lib["sem-Mug-abc123_006"], lib["sem-Mug-abc123_010"]
    assert m6.meta["n_pieces"] == 2 and not m6.convex  # the dataset's two hulls, not re-decomposed
    assert m6.max_dim == pytest.approx(0.06, rel=1e-6) and m10.max_dim == pytest.approx(0.10, rel=1e-6)
    assert m6.mass == pytest.approx(mesh.volume * 500.0, rel=1e-4)  # fused solid, overlap counted once
    assert m6.meta["cloud_source"] == "dataset" and m10.meta["cloud_source"] == "sampled"
    assert m6.meta["source"]["dataset_scale"] == 0.06
    _, dist, _ = trimesh.proximity.closest_point(m6.mesh(), m6.cloud().astype(np.float64))
    assert dist.max() < 1e-4


def test_unidexgrasp_without_split_files(tmp_path):
    root = tmp_path / "udg"
    _write_scene_obj(_decomposed(0.08), root / "meshdatav3_scaled" / "sem" / "Hat-1" / "coacd" / "decomposed_008.obj")
    fmt, jobs, notes = scan(root)
    assert fmt == "unidexgrasp" and [(j.id, j.split, j.category) for j in jobs] == [("sem-Hat-1_008", "train", "hat")]
    assert notes


# ------------------------------------------------------------------------------------------ dexgraspnet


def test_dexgraspnet_layout(tmp_path):
    root = tmp_path / "dgn"
    _write_scene_obj(_decomposed(1.0), root / "meshdata" / "core-bottle-aaa111" / "coacd" / "decomposed.obj")
    sphere = trimesh.creation.icosphere(2, radius=1.0)
    _export(sphere, root / "meshdata" / "sem-Mug-bbb222" / "coacd" / "decomposed.obj")
    assert detect_format(root) == "dexgraspnet"
    _, jobs, _ = scan(root)  # no split files: the paper's five scales, all train
    assert len(jobs) == 10 and {j.split for j in jobs} == {"train"}
    (root / "train_set.yaml").write_text("'core-bottle-aaa111':[0.06, 0.1],\n")
    (root / "test_set_unseen_cat.yaml").write_text("'sem/sem-Mug-bbb222':[0.08],\n'sem-Gone-ccc':[0.06],\n")
    out = tmp_path / "lib"
    result = import_library(root, out, fmt="dexgraspnet", workers=2)
    assert [n.split(" ")[0] for n, _ in result.failed] == ["sem-Gone-ccc_006"]
    lib = load_library(out)
    assert lib.ids() == ["core-bottle-aaa111_006", "core-bottle-aaa111_010", "sem-Mug-bbb222_008"]
    b = lib["core-bottle-aaa111_006"]
    assert b.category == "bottle" and b.meta["scale"] == 0.06 and b.max_dim == pytest.approx(0.06, rel=1e-6)
    assert b.meta["n_pieces"] == 2
    mug = lib["sem-Mug-bbb222_008"]
    assert mug.category == "mug" and mug.split == "test_unseen_category" and mug.convex
    assert mug.max_dim == pytest.approx(0.16, rel=0.01)


def test_touching_pieces_fuse_into_one_solid():
    # A CoACD file's pieces meet on shared cut faces; merged, they are non-manifold, so the parts are fused.
    from ugt.assets.process import ProcessParams, check_mesh

    a = trimesh.creation.box((0.04, 0.04, 0.04))
    b = a.copy()
    b.apply_translation([0.04, 0.0, 0.0])
    m = check_mesh(trimesh.util.concatenate([a, b]), 1.0, ProcessParams())
    assert m.is_watertight and m.volume == pytest.approx(2 * 0.04**3, rel=1e-6)
    assert m.extents == pytest.approx([0.08, 0.04, 0.04])


# ------------------------------------------------------------------------------------------- real meshes

REAL = Path(__file__).parent / "data" / "real_meshes"


def test_real_meshes_import(tmp_path):
    """Real files (tests/data/real_meshes): robosuite's bottle, cereal box and milk carton are not watertight
    (non-manifold edges, open edges) and are closed by MeshFix without losing more than 10% of any extent;
    pybullet's random objects take their scale from the URDF next to them and their category from the folder
    above their own."""
    out = tmp_path / "lib"
    result = import_library(REAL, out, workers=1)
    assert not result.failed, result.summary()
    lib = load_library(out)
    assert sorted(lib.ids()) == ["random_urdfs-000", "random_urdfs-007", "random_urdfs-025", "robosuite-bottle",
                                 "robosuite-cereal", "robosuite-milk"]
    for oid in ("robosuite-bottle", "robosuite-cereal", "robosuite-milk"):
        raw = trimesh.load(REAL / "robosuite" / f"{oid.split('-')[1]}.obj", force="mesh")
        assert not raw.is_watertight  # what the repair is for
        obj = lib[oid]
        assert "MeshFix" in obj.meta["note"] and obj.category == "robosuite" and obj.meta["scale"] == 1.0
        kept = np.asarray(obj.meta["extents"]) / raw.extents  # the object is only moved (its centre of mass)
        assert 0.9 <= kept.min() and kept.max() <= 1.001, (oid, kept)
        assert trimesh.load(out / obj.meta["paths"]["mesh"], force="mesh").is_watertight
    for oid in ("random_urdfs-000", "random_urdfs-007", "random_urdfs-025"):
        obj = lib[oid]
        raw = trimesh.load(REAL / "random_urdfs" / oid[-3:] / f"{oid[-3:]}.obj", force="mesh")
        assert obj.category == "random_urdfs" and obj.meta["scale"] == 0.015
        assert obj.max_dim == pytest.approx(0.015 * raw.extents.max(), rel=0.02)
    assert any("take their scale from the URDF" in n for n in result.notes)


def test_urdf_scales_non_uniform_and_unreadable(tmp_path):
    from ugt.assets.importers import urdf_mesh_scales

    _export(trimesh.creation.box((5.0, 4.0, 3.0)), tmp_path / "a" / "a.obj")
    _export(trimesh.creation.box((5.0, 4.0, 3.0)), tmp_path / "b" / "b.obj")
    (tmp_path / "a" / "a.urdf").write_text('<robot name="a"><link name="l"><visual><geometry><mesh filename="a.obj" '
                                           'scale="0.02 0.02 0.02"/></geometry></visual><collision><geometry>'
                                           '<mesh filename="package://a.obj" scale="0.01 0.01 0.01"/></geometry>'
                                           '</collision></link></robot>')
    (tmp_path / "b" / "b.urdf").write_text('<robot name="b"><link name="l"><collision><geometry><mesh filename="b.obj" '
                                           'scale="0.01 0.02 0.01"/></geometry></collision></link></robot>')
    (tmp_path / "c.urdf").write_text("<robot")
    scales, notes = urdf_mesh_scales(tmp_path)
    assert scales == {(tmp_path / "a" / "a.obj").resolve(): 0.01}  # the collision mesh's scale wins
    assert any("b.urdf" in n and "not one positive number" in n for n in notes)
    assert any("c.urdf" in n and "unreadable URDF" in n for n in notes)


def test_own_folder_category_at_the_top(tmp_path):
    """Importing pybullet's random_urdfs folder itself: 000/000.obj is in its own folder, so its category is the
    imported folder's name, not "000"."""
    src = tmp_path / "random_urdfs"
    _export(trimesh.creation.box((0.05, 0.04, 0.03)), src / "000" / "000.obj")
    _export(trimesh.creation.box((0.05, 0.04, 0.03)), src / "shelf" / "a.obj")
    _, jobs, _ = scan(src, "meshes")
    assert {j.id: j.category for j in jobs} == {"000": "random_urdfs", "shelf-a": "shelf"}


def test_overlapping_shells_fuse_without_reopening():
    """pybullet's random object 025: seven overlapping closed shells. Their union is watertight as manifold
    returns it; merging its near-duplicate vertices (the clean-up every other mesh gets) opens it, so the union is
    kept as it is, and nothing is dropped."""
    from ugt.assets import process as P

    raw = P.load_mesh(REAL / "random_urdfs" / "025" / "025.obj")
    raw.apply_scale(0.015)
    shells = P._clean(raw).split(only_watertight=False)
    assert len(shells) == 7 and all(s.is_watertight for s in shells)
    union = trimesh.boolean.union([P._repair(s) for s in shells], engine="manifold")
    assert union.is_watertight and not P._clean(union).is_watertight  # the cause
    solid = P.check_mesh(P.load_mesh(REAL / "random_urdfs" / "025" / "025.obj"), 0.015, P.ProcessParams())
    assert solid.is_watertight and "repair" not in solid.metadata
    assert np.allclose(solid.extents, union.extents) and solid.volume == pytest.approx(union.volume)

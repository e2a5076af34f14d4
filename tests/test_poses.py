"""Settled tabletop poses: real drops in Newton on the CPU, tiny batches."""

import numpy as np
import pytest
import trimesh

from ugt import UgtError
from ugt.sim.poses import PoseObject, PosesConfig, TABLE_TOP_Z, random_quaternions, rotate, settle


def _pieces(mesh):
    return [(np.asarray(mesh.vertices), np.asarray(mesh.faces))]


def test_rotate_matches_matrix():
    rng = np.random.default_rng(1)
    q = random_quaternions(rng, 5)
    v = rng.normal(size=(5, 3))
    x, y, z, w = q.T
    R = np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], 1)
    np.testing.assert_allclose(rotate(q, v), np.einsum("nij,nj->ni", R, v), atol=1e-12)


def test_config_rejects_bad_values():
    with pytest.raises(Exception):
        PosesConfig(train=0)
    with pytest.raises(Exception):
        PosesConfig(device="tpu")
    cfg = PosesConfig(train=3, rollout=2, eval=1)
    assert cfg.count == 6 and cfg.split_ranges() == {"train": [0, 3], "rollout": [3, 5], "eval": [5, 6]}


def test_settled_poses_rest_on_the_table():
    box = trimesh.creation.box((0.08, 0.05, 0.03))
    cyl = trimesh.creation.cylinder(radius=0.03, height=0.09, sections=24)
    objects = [PoseObject("box", _pieces(box)), PoseObject("cyl", _pieces(cyl))]
    cfg = PosesConfig(train=4, rollout=1, eval=1, worlds=12, settle_seconds=1.0, max_rounds=4, device="cpu")
    poses, failed = settle(objects, cfg, "cpu")
    assert not failed, failed
    for obj, mesh in zip(objects, (box, cyl)):
        p = poses[obj.id]
        assert p.shape == (cfg.count, 7) and p.dtype == np.float32
        np.testing.assert_allclose(np.linalg.norm(p[:, 3:], axis=1), 1.0, atol=1e-4)
        assert np.all(p[:, :2] == 0.0)
        # The lowest point of the posed mesh touches the table: within 3 mm (contact softness).
        lowest = np.array([(p[i, 2] + rotate(p[i, 3:][None].astype(np.float64), mesh.vertices)[:, 2]).min()
                           for i in range(len(p))])
        assert np.all(np.abs(lowest - TABLE_TOP_Z) < 3e-3), lowest
    # A flat box rests on one of its faces: its shortest axis ends up (nearly) vertical in most drops.
    q = poses["box"][:, 3:].astype(np.float64)
    axes = np.abs(rotate(q, np.tile([0.0, 0.0, 1.0], (len(q), 1)))[:, 2])
    assert np.mean(axes > 0.95) >= 0.5


def test_cli_poses_resume_and_errors(tmp_path, capsys):
    from ugt.cli import main
    from ugt.sim.poses import load_poses

    lib = tmp_path / "lib"
    assert main(["assets", "build", "--preset", "tiny", "--out", str(lib), "--limit", "2", "--workers", "1"]) == 0
    cfg = tmp_path / "poses.yaml"
    cfg.write_text("poses:\n  train: 3\n  rollout: 1\n  eval: 1\n  worlds: 8\n  settle_seconds: 0.8\n  device: cpu\n")
    assert main(["poses", "--library", str(lib), "--preset", str(cfg)]) == 0
    manifest = __import__("json").loads((lib / "poses.json").read_text())
    assert len(manifest["objects"]) == 2 and manifest["splits"]["eval"] == [4, 5]
    oid = next(iter(manifest["objects"]))
    assert load_poses(lib, oid, "train").shape == (3, 7) and load_poses(lib, oid, "eval").shape == (1, 7)
    before = (lib / "objects" / oid / "poses.npy").stat().st_mtime_ns
    assert main(["poses", "--library", str(lib), "--preset", str(cfg)]) == 0  # resumes: nothing to do
    assert (lib / "objects" / oid / "poses.npy").stat().st_mtime_ns == before
    # ... under other worlds (as a lease runs over poses settled at home): the record keeps the run that made them
    assert main(["poses", "--library", str(lib), "--preset", str(cfg), "--worlds", "16"]) == 0
    assert __import__("json").loads((lib / "poses.json").read_text())["config"]["worlds"] == 8
    capsys.readouterr()
    # A wrong key and a missing library are one-line errors naming the input.
    cfg.write_text("poses:\n  trian: 3\n")
    assert main(["poses", "--library", str(lib), "--preset", str(cfg)]) == 2
    assert "unknown key 'trian'" in capsys.readouterr().err
    assert main(["poses", "--library", str(tmp_path / "nope"), "--preset", "smoke"]) == 2
    assert "no library.json" in capsys.readouterr().err
    # A command-line value is blamed on the command line, not on the preset file.
    cfg.write_text("poses:\n  train: 3\n  rollout: 1\n  eval: 1\n  worlds: 8\n  settle_seconds: 0.8\n  device: cpu\n")
    assert main(["poses", "--library", str(lib), "--preset", str(cfg), "--device", "nonsense"]) == 2
    err = capsys.readouterr().err
    assert "command line's device='nonsense'" in err and "device must be auto, cpu or cuda" in err
    assert main(["poses", "--library", str(lib), "--preset", str(cfg), "--worlds", "0"]) == 2
    assert "command line's worlds=0: bad value for 'worlds'" in capsys.readouterr().err
    # Damaged files a stage wrote are one-line errors naming the file and what to do, never a traceback.
    npy = lib / "objects" / oid / "poses.npy"
    good_npy = npy.read_bytes()
    npy.write_bytes(b"\x93NUMPY garbage")
    with pytest.raises(UgtError, match=r"poses\.npy: not a readable poses of .*ugt poses --library"):
        load_poses(lib, oid, "train")
    npy.write_bytes(good_npy)
    manifest_text = (lib / "poses.json").read_text()
    for bad, why in ((b"\xff\xfe garbage", "not a readable poses manifest"), (b"[]", "must be a JSON object")):
        (lib / "poses.json").write_bytes(bad)
        with pytest.raises(UgtError, match=why):
            load_poses(lib, oid, "train")
        assert main(["poses", "--library", str(lib), "--preset", str(cfg)]) == 2
        assert why in capsys.readouterr().err
    (lib / "poses.json").write_text(manifest_text)
    piece = sorted((lib / "objects" / oid / "pieces").iterdir())[0]
    piece.write_bytes(b"\x00garbage\xff" * 50)
    assert main(["poses", "--library", str(lib), "--preset", str(cfg), "--objects", oid]) == 2
    err = capsys.readouterr().err
    assert f"the collision piece of {oid} is missing or unreadable" in err and "Traceback" not in err
    piece.unlink()
    assert main(["poses", "--library", str(lib), "--preset", str(cfg), "--objects", oid]) == 2
    assert "missing or unreadable" in capsys.readouterr().err


def test_drop_scene_worlds_hold_their_own_object_and_table():
    """The drop scene copies one template world per object (replicate): world w holds the table and
    exactly the pieces of object world_object[w], for interleaved runs of objects too."""
    from ugt.sim.poses import _DropScene

    one = PoseObject("box", _pieces(trimesh.creation.box((0.05, 0.05, 0.05))))
    two = PoseObject("two", _pieces(trimesh.creation.box((0.04, 0.04, 0.02))) * 2)
    world_object = np.array([0, 0, 1, 1, 1, 0])
    scene = _DropScene([one, two], world_object, PosesConfig(device="cpu"), "cpu")
    m = scene.model
    assert m.world_count == len(world_object) and m.body_count == len(world_object)
    shape_world = m.shape_world.numpy()
    shape_body = m.shape_body.numpy()
    body_world = m.body_world.numpy()
    for w, k in enumerate(world_object):
        mine = shape_world == w
        assert (shape_body[mine] == -1).sum() == 1  # its own table
        body = np.flatnonzero(body_world == w)
        assert len(body) == 1 and (shape_body[mine] == body[0]).sum() == len([one, two][k].pieces)

"""Evaluation (CPU): heterogeneous worlds with a tiny student, per-split scores, diversity, the report,
`ugt distill` + `ugt eval` end to end on a tiny library, and one-line errors."""

import json

import numpy as np
import pytest

from test_distill import TINY, make_encoder, make_store
from ugt.student.train import StudentConfig

SPLITS = ["train", "test_seen_category", "test_unseen_category"]


def _cloud(asset, n=64):
    import trimesh

    m = trimesh.util.concatenate([trimesh.Trimesh(v, f) for v, f in asset.pieces])
    return trimesh.sample.sample_surface(m, n, seed=0)[0].astype(np.float32)


def test_diversity_range_and_short_objects(tmp_path):
    from ugt.evaluation.diversity import diversity, plot_diversity

    t = np.linspace(0, 1, 6)
    curves = {"a": [t * 0.2, t * 0.4], "b": [t * 0.9], "c": []}
    d = diversity(curves, {"a": "train", "b": "train", "c": "test_seen_category"}, k=2)
    np.testing.assert_allclose(d["range"], t * 0.6)  # mean(a) = 0.3 t, b = 0.9 t
    assert abs(d["range_mean"] - 0.3) < 1e-9 and d["fewer_than_k"] == ["b"] and d["no_success"] == ["c"]
    assert d["per_split"]["test_seen_category"]["range_mean"] is None and len(d["notes"]) == 2
    pytest.importorskip("matplotlib")
    assert plot_diversity(d, tmp_path / "d.png").stat().st_size > 1000


def test_evaluate_heterogeneous_worlds(tmp_path):
    from ugt.evaluation.diversity import diversity, plot_diversity
    from ugt.evaluation.evaluate import EvalConfig, evaluate
    from ugt.evaluation.policies import StudentPolicy
    from ugt.evaluation.report import SMOKE_WARNING, write_report
    from ugt.sim.env import EnvConfig, EnvObject
    from ugt.sim.scene import ObjectAsset, resting_pose
    from ugt.student.distill import distill

    objs = []
    for a, split in ((ObjectAsset.box(0.06, id="box"), "train"), (ObjectAsset.cylinder(0.03, 0.08, id="cyl"),
                                                                   "test_seen_category")):
        p = resting_pose(a)
        turned = np.concatenate([p[:3], [0.0, 0.0, np.sin(0.3), np.cos(0.3)]])
        objs.append(EnvObject(a, _cloud(a), np.stack([p, turned]).astype(np.float32), a.id, split))
    make_store(tmp_path / "st", ["box", "cyl"])
    enc = make_encoder(tmp_path / "enc.pt")
    distill([tmp_path / "st"], {o.asset.id: o.cloud for o in objs}, enc, tmp_path / "run",
            StudentConfig(**TINY, steps=2), progress=False)
    policy = StudentPolicy(tmp_path / "run", None, "cpu")  # the encoder comes from distill.json
    cfg = EvalConfig(episodes_per_object=2, worlds=4, episode_length=5, diversity_trajectories=2, device="cpu")
    # success radius 1 m: every episode succeeds, so the diversity curves are recorded
    env_cfg = EnvConfig(episode_length=5, device="cpu", reward={"success_threshold": 1.0})
    r = evaluate(policy, objs, {"train": ["box"], "test_seen_category": ["cyl"], "test_unseen_category": []},
                 cfg, env_cfg, progress=False)
    assert list(r["splits"]) == SPLITS
    assert r["splits"]["train"] == {"success": 1.0, "success_before_guard": 1.0, "objects": 1, "episodes": 2,
                                    "successes": 2, "broken": 0}
    assert r["splits"]["test_unseen_category"]["success"] is None
    assert r["splits"]["test_unseen_category"]["note"] == "no objects in this split"
    assert r["objects"]["cyl"]["distinct_poses"] == 2  # episode i on pose i
    assert r["sizes"]["worlds_max"] == 4 and r["sizes"]["envs"] == 1 and r["timing"]["env_steps"] == 20
    c = r.pop("curves")
    assert [len(v) for v in c.values()] == [2, 2] and c["box"][0].shape == (5,)
    assert ((c["box"][0] >= 0) & (c["box"][0] <= 1)).all()
    d = diversity(c, {"box": "train", "cyl": "test_seen_category"}, 2)
    assert len(d["range"]) == 5
    r["diversity"], r["config"]["preset"] = d, "smoke"
    rep = write_report(r, tmp_path)
    assert rep["warnings"][0] == SMOKE_WARNING and rep["ours"]["test_unseen_category"] is None
    md = (tmp_path / "report.md").read_text()
    assert "91.2" in md and "UniDexGrasp++" in md and SMOKE_WARNING in md
    pytest.importorskip("matplotlib")
    assert plot_diversity(d, tmp_path / "div.png").is_file() and (tmp_path / "report.png").is_file()


def test_distill_and_eval_cli_on_tiny_library(tmp_path, capsys):
    from ugt.cli import main

    lib = tmp_path / "lib"
    assert main(["assets", "build", "--preset", "tiny", "--out", str(lib), "--limit", "2", "--workers", "1"]) == 0
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text("poses:\n  train: 1\n  rollout: 1\n  eval: 2\n  worlds: 8\n  settle_seconds: 0.5\n  device: cpu\n"
                   "student:\n  blocks: 1\n  d_model: 16\n  heads: 2\n  ffn: 32\n  head_dims: [32]\n"
                   "  batch_size: 8\n  steps: 2\n  device: cpu\n"
                   "distill:\n  buffer_chunks: 1\n"
                   "eval:\n  episodes_per_object: 2\n  worlds: 4\n  episode_length: 5\n  device: cpu\n")
    assert main(["poses", "--library", str(lib), "--preset", str(cfg)]) == 0
    ids = sorted(json.loads((lib / "poses.json").read_text())["objects"])
    st = make_store(tmp_path / "st", ids)
    enc = make_encoder(tmp_path / "enc.pt")
    run = tmp_path / "run"
    assert main(["distill", "--store", str(st), "--library", str(lib), "--s-encoder", str(enc), "--out", str(run),
                 "--preset", str(cfg), "--no-progress"]) == 0
    out = tmp_path / "eval"
    assert main(["eval", "--library", str(lib), "--policy", f"student:{run / 'checkpoint.pt'}", "--s-encoder",
                 str(enc), "--out", str(out), "--preset", str(cfg), "--no-progress"]) == 0
    r = json.loads((out / "eval.json").read_text())
    assert list(r["splits"]) == SPLITS and r["sizes"]["objects"] == 2 and r["sizes"]["episodes"] == 4
    assert r["splits"]["test_unseen_category"]["note"] == "no objects in this split"  # --limit 2: train only
    assert 0.0 <= r["splits"]["train"]["success"] <= 1.0 and r["device"]["type"] == "cpu"
    for f in ("report.md", "report.json", "diversity.json"):
        assert (out / f).is_file()
    if __import__("importlib").util.find_spec("matplotlib"):
        assert (out / "diversity.png").is_file() and (out / "report.png").is_file()
    capsys.readouterr()

    base = ["eval", "--library", str(lib), "--out", str(out), "--preset", str(cfg)]

    def err(args):
        assert main(base + args) == 2
        e = capsys.readouterr().err.strip()
        assert e.count("\n") == 0, e
        return e

    assert "no student checkpoint" in err(["--policy", f"student:{tmp_path / 'none.pt'}"])
    assert "write KIND:PATH" in err(["--policy", "mlp"])
    assert "unknown split" in err(["--policy", f"student:{run}", "--splits", "train,val"])
    other = make_encoder(tmp_path / "enc2.pt", seed=3)
    assert "not the encoder" in err(["--policy", f"student:{run}", "--s-encoder", str(other)])
    cfg.write_text("eval:\n  episodes: 2\n")
    assert "unknown key 'episodes'" in err(["--policy", f"student:{run}"])

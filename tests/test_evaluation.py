"""Evaluation (CPU): heterogeneous worlds with a tiny student, per-split scores, diversity, the report,
`ugt distill` + `ugt eval` end to end on a tiny library, and one-line errors."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from test_distill import TINY, make_encoder, make_store
from ugt import stack_versions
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
    assert d["notes"][0].startswith("1 object (b) had fewer than 2") and d["notes"][1].startswith("1 object (c) had no")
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
    assert r["splits"]["train"] == {"success": 1.0, "success_before_guard": 1.0, "held": 1.0, "objects": 1, "episodes": 2,
                                    "successes": 2, "broken": 0, "left_goal": 0, "mean_steps_at_goal": 5.0,
                                    "guard_reasons": {"non_finite": 0, "too_fast": 0, "left_workspace": 0}}
    assert r["objects"]["box"]["guard_reasons"] == {"non_finite": 0, "too_fast": 0, "left_workspace": 0}
    # at the goal (1 m wide) after every one of the 5 steps, so none left it
    assert {k: r["objects"]["box"][k] for k in ("mean_steps_at_goal", "left_goal", "left_goal_last_step_median")} == \
        {"mean_steps_at_goal": 5.0, "left_goal": 0, "left_goal_last_step_median": None}
    assert r["splits"]["test_unseen_category"]["success"] is None
    assert r["splits"]["test_unseen_category"]["note"] == "no objects in this split"
    assert r["objects"]["cyl"]["distinct_poses"] == 2  # episode i on pose i
    assert r["sizes"]["worlds_max"] == 4 and r["sizes"]["envs"] == 1 and r["timing"]["env_steps"] == 20
    tm = r["timing"]  # the rollout's time split: env.step and the policy's forward, parts of it, each measured
    assert tm["env_step_s"] > 0 and tm["policy_s"] > 0 and tm["env_step_s"] + tm["policy_s"] <= tm["rollout_s"] + 1e-3
    c = r.pop("curves")
    assert [len(v) for v in c.values()] == [2, 2] and c["box"][0].shape == (5,)
    assert ((c["box"][0] >= 0) & (c["box"][0] <= 1)).all()
    d = diversity(c, {"box": "train", "cyl": "test_seen_category"}, 2)
    assert len(d["range"]) == 5
    r["diversity"], r["config"]["preset"] = d, "smoke"
    rep = write_report(r, tmp_path)
    assert rep["warnings"][0] == SMOKE_WARNING and rep["ours"]["test_unseen_category"] is None
    assert rep["ours_held"]["train"] == 100.0 and rep["ours_held"]["test_unseen_category"] is None
    md = (tmp_path / "report.md").read_text()
    assert "91.2" in md and "UniDexGrasp++" in md and SMOKE_WARNING in md and "| ours, still at the goal at the end | 100.0 |" in md
    assert "| mean_steps_at_goal | 5.0 | 5.0 | None |" in md  # the unseen split has no objects
    pytest.importorskip("matplotlib")
    assert plot_diversity(d, tmp_path / "div.png").is_file() and (tmp_path / "report.png").is_file()


def _build_tiny_run(root: Path, store_config: dict | None = None) -> dict:
    """A 2-object library with poses, a store of its ids (``store_config`` joins its manifest's config), an
    S-Encoder and a student distilled by the CLI."""
    from ugt.cli import main

    lib = root / "lib"
    assert main(["assets", "build", "--preset", "tiny", "--out", str(lib), "--limit", "2", "--workers", "1"]) == 0
    cfg = root / "cfg.yaml"
    cfg.write_text("poses:\n  train: 1\n  rollout: 1\n  eval: 2\n  worlds: 8\n  settle_seconds: 0.5\n  device: cpu\n"
                   "student:\n  blocks: 1\n  d_model: 16\n  heads: 2\n  ffn: 32\n  head_dims: [32]\n"
                   "  batch_size: 8\n  steps: 2\n  device: cpu\n"
                   "distill:\n  buffer_chunks: 1\n"
                   "eval:\n  episodes_per_object: 2\n  worlds: 4\n  episode_length: 5\n  device: cpu\n")
    assert main(["poses", "--library", str(lib), "--preset", str(cfg)]) == 0
    ids = sorted(json.loads((lib / "poses.json").read_text())["objects"])
    st = make_store(root / "st", ids, config=store_config)
    enc = make_encoder(root / "enc.pt")
    run = root / "run"
    assert main(["distill", "--store", str(st), "--library", str(lib), "--s-encoder", str(enc), "--out", str(run),
                 "--preset", str(cfg), "--no-progress"]) == 0
    return {"lib": lib, "cfg": cfg, "ids": ids, "st": st, "enc": enc, "run": run, "root": root}


def test_distill_and_eval_cli_on_tiny_library(tmp_path, capsys):
    from ugt.cli import main

    from ugt.sim.env import EnvConfig

    # the trajectories were recorded with multiccd off (as session 23's teachers were); eval runs the default
    recorded = EnvConfig(scene={"multiccd": False}).model_dump(mode="json")
    r = _build_tiny_run(tmp_path, {"env": recorded})
    lib, cfg, ids, st, enc, run = (r[k] for k in ("lib", "cfg", "ids", "st", "enc", "run"))
    assert json.loads((run / "distill.json").read_text())["store_env"] == recorded
    out = tmp_path / "eval"
    # the teachers' own evaluation (as `ugt teach eval` writes it): the first object's teacher is the one its
    # trajectories came from (make_store's "teacher0"), the second's another checkpoint
    teachers = tmp_path / "teachers"
    teachers.mkdir()
    t_rec = {ids[0]: {"success_rate": 1.0, "held_rate": 0.5, "mean_steps_at_goal": 100.0, "teacher_hash": "teacher0"},
             ids[1]: {"success_rate": 0.5, "held_rate": 0.0, "mean_steps_at_goal": 20.0, "teacher_hash": "other"}}
    (teachers / "eval.json").write_text(json.dumps({"mean_success_rate": 0.75, "objects": t_rec}))
    capsys.readouterr()
    assert main(["eval", "--library", str(lib), "--policy", f"student:{run / 'checkpoint.pt'}", "--s-encoder",
                 str(enc), "--out", str(out), "--preset", str(cfg), "--no-progress", "--teachers", str(teachers)]) == 0
    printed = capsys.readouterr()
    note = [x for x in printed.err.splitlines() if x.startswith("eval: note:")]
    assert "eval: beside the teachers on 2 train objects, the student's share of their success" in printed.out
    # eval.episode_length 5 (cfg) and multiccd on: both named, in one line
    assert len(note) == 1 and "episode_length: 200 -> 5" in note[0] and "scene.multiccd: False -> True" in note[0]
    r = json.loads((out / "eval.json").read_text())
    assert r["env_vs_trajectories"] == ["episode_length: 200 -> 5", "scene.multiccd: False -> True"]
    assert "recorded in: episode_length: 200 -> 5; scene.multiccd: False -> True" in (out / "report.md").read_text()
    assert list(r["splits"]) == SPLITS and r["sizes"]["objects"] == 2 and r["sizes"]["episodes"] == 4
    assert r["splits"]["test_unseen_category"]["note"] == "no objects in this split"  # --limit 2: train only
    assert 0.0 <= r["splits"]["train"]["success"] <= 1.0 and r["device"]["type"] == "cpu"
    assert r["versions"] == stack_versions()
    vs = r["against_teachers"]
    assert vs["objects"] == 2 and vs["other_checkpoint"] == [ids[1]] and vs["without_teacher_eval"] == []
    assert vs["means"]["success"]["teacher"] == 0.75 and vs["means"]["held"]["teacher"] == 0.25
    for o in ids:  # the student's side is its own eval.json's per-object figures
        assert vs["per_object"][o]["student_held"] == r["objects"][o]["held"]
        assert vs["per_object"][o]["teacher_mean_steps_at_goal"] == t_rec[o]["mean_steps_at_goal"]
    md = (out / "report.md").read_text()
    assert "## Against the teachers (seen objects)" in md and f"other checkpoints than the student's trajectories came from, for {ids[1]}" in md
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
    e = err(["--policy", f"student:{run}", "--teachers", str(tmp_path)])  # no eval.json there: before any work
    assert f"{tmp_path / 'eval.json'}: missing teacher evaluation" in e and "ugt teach eval" in e
    cfg.write_text("eval:\n  episodes: 2\n")
    assert "unknown key 'episodes'" in err(["--policy", f"student:{run}"])


# ---- bad input: one line naming the input, nothing half-written at --out

ROOT = Path(__file__).resolve().parents[1]


def _file_size_limit(limit_bytes: int):
    """preexec_fn: the kernel refuses writes past ``limit_bytes`` per file (EFBIG), as a full disk refuses them
    (tests/test_io.py's way); SIGXFSZ ignored so that the write fails instead of killing the process."""
    import resource
    import signal

    def apply():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes))
    return apply


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """A 2-object library with poses, a store of its ids, an S-Encoder and a distilled student (the CLI test's)."""
    return _build_tiny_run(tmp_path_factory.mktemp("tiny_run"))


def _one_line(main, args, capsys) -> str:
    assert main(args) == 2
    e = capsys.readouterr().err.strip()
    assert e.count("\n") == 0 and "Traceback" not in e, e
    return e


def test_eval_inputs_are_checked_before_out_is_made(tiny_run, tmp_path, capsys):
    import shutil

    from ugt.cli import main

    lib = tmp_path / "lib"
    shutil.copytree(tiny_run["lib"], lib)
    poses = json.loads((lib / "poses.json").read_text())
    oid = tiny_run["ids"][0]
    del poses["objects"][oid]  # an object without settled poses
    (lib / "poses.json").write_text(json.dumps(poses))
    out = tmp_path / "ev"
    base = ["eval", "--library", str(lib), "--out", str(out), "--preset", str(tiny_run["cfg"]), "--no-progress"]
    e = _one_line(main, base + ["--policy", f"student:{tiny_run['run']}", "--objects", oid], capsys)
    assert f"object '{oid}' has no settled poses" in e and "ugt poses" in e
    assert not out.exists()
    oid2 = tiny_run["ids"][1]  # two without poses: one line names both (not one run per missing object)
    kept = poses["objects"].pop(oid2)
    (lib / "poses.json").write_text(json.dumps(poses))
    e = _one_line(main, base + ["--policy", f"student:{tiny_run['run']}", "--objects", oid, oid2], capsys)
    assert f"object '{oid}' has no settled poses, nor have 1 more of the 2 asked for ({oid2})" in e
    assert not out.exists()
    poses["objects"][oid2] = kept
    (lib / "poses.json").write_text(json.dumps(poses))
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"\x09garbage" * 300)
    e = _one_line(main, base + ["--policy", f"student:{garbage}"], capsys)
    assert f"{garbage}: not a readable student checkpoint" in e and "--policy student:CKPT" in e
    assert "out_dir" not in e and not out.exists()
    # a damaged teacher is found when the env is bound, after the objects loaded: still no --out
    teachers = tmp_path / "teachers"
    other = tiny_run["ids"][1]
    (teachers / other).mkdir(parents=True)
    (teachers / other / "config.json").write_bytes(b"\x00\xc7garbage")
    e = _one_line(main, base + ["--policy", f"teachers:{teachers}", "--splits", "train", "--objects", other], capsys)
    assert f"{teachers / other / 'config.json'}: not a readable teacher config" in e
    assert not out.exists()
    (tmp_path / "afile").write_text("x")
    e = _one_line(main, base[:4] + [str(tmp_path / "afile"), *base[5:], "--policy", f"student:{tiny_run['run']}"],
                  capsys)
    assert "is a file, not a folder" in e


def test_a_damaged_store_fails_distill_in_one_line_and_leaves_no_out(tiny_run, tmp_path, capsys):
    from test_distill import _damage_chunk

    from ugt.cli import main

    st = make_store(tmp_path / "st", tiny_run["ids"])
    _damage_chunk(st)
    out = tmp_path / "run"
    e = _one_line(main, ["distill", "--store", str(st), "--library", str(tiny_run["lib"]), "--s-encoder",
                         str(tiny_run["enc"]), "--out", str(out), "--preset", str(tiny_run["cfg"]), "--no-progress"],
                  capsys)
    assert str(st / "chunks" / "000000") in e
    assert not out.exists()  # no distill.json, no log.csv


def test_a_full_disk_during_eval_is_one_line_and_leaves_no_torn_file(tiny_run, tmp_path, capsys):
    pytest.importorskip("matplotlib")
    from ugt.cli import main

    args = ["eval", "--library", str(tiny_run["lib"]), "--policy", f"student:{tiny_run['run']}", "--preset",
            str(tiny_run["cfg"]), "--no-progress"]
    ok = tmp_path / "ok"
    assert main(args + ["--out", str(ok)]) == 0  # also warms the kernel and font caches the limit would refuse
    capsys.readouterr()
    limit = 16384
    assert (ok / "diversity.png").stat().st_size > limit
    out = tmp_path / "full"
    r = subprocess.run([sys.executable, "-m", "ugt.cli", *args, "--out", str(out)], capture_output=True, text=True,
                       env=dict(os.environ, PYTHONPATH=str(ROOT)), preexec_fn=_file_size_limit(limit), timeout=600)
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr, r.stderr
    assert r.stderr.strip().splitlines()[-1] == (f"ugt: error: {out / 'diversity.png'}: File too large; free disk "
                                                 "space (or raise the limit), then re-run the same command: it resumes")
    names = sorted(p.name for p in out.iterdir())
    assert "diversity.png" not in names and not [n for n in names if n.startswith(".")], names  # no torn PNG, no tmp
    assert set(np.load(out / "curves.npz").files) == set(np.load(ok / "curves.npz").files)  # whole files only
    json.loads((out / "diversity.json").read_text())


def test_eval_writers_fail_whole_on_a_full_disk(tmp_path):
    """curves.npz, diversity.png and report.png: a refused write raises an OSError naming the target and leaves
    the previous file (or none), never an empty or torn one."""
    (tmp_path / "curves.npz").write_bytes(b"old curves")
    code = """
import sys, numpy as np
from pathlib import Path
from ugt.evaluation.evaluate import save_curves
from ugt.evaluation.diversity import diversity, plot_diversity
from ugt.evaluation.report import plot_report, report_dict
d = Path(sys.argv[1])
rng = np.random.default_rng(0)
curves = {f"o{i}": [rng.random(200).astype(np.float32) for _ in range(4)] for i in range(8)}  # ~26 KB, incompressible
div = diversity(curves, None, 4)
rep = report_dict({"splits": {s: {"success": 0.5} for s in ("train", "test_seen_category", "test_unseen_category")},
                   "sizes": {"objects": 8, "episodes": 32}, "device": {"type": "cpu"}, "timing": {}})
for name, write in (("curves.npz", lambda p: save_curves(p, curves)), ("diversity.png", lambda p: plot_diversity(div, p)),
                    ("report.png", lambda p: plot_report(rep, p))):
    try:
        write(d / name)
        print("wrote", name)
    except OSError as exc:
        print(exc.errno, exc.filename)
"""
    r = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True, text=True,
                       env=dict(os.environ, PYTHONPATH=str(ROOT)), preexec_fn=_file_size_limit(4096), timeout=300)
    assert r.returncode == 0, r.stderr
    import errno

    assert r.stdout.strip().splitlines() == [f"{errno.EFBIG} {tmp_path / n}"
                                             for n in ("curves.npz", "diversity.png", "report.png")]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["curves.npz"]  # no torn PNG, no temporary file
    assert (tmp_path / "curves.npz").read_bytes() == b"old curves"


def test_combined_report_names_a_damaged_eval_json(tmp_path):
    from ugt import UgtError
    from ugt.evaluation.report import write_combined_report

    bad = tmp_path / "state" / "eval.json"
    bad.parent.mkdir()
    bad.write_bytes(b"\x00\xc7garbage")
    with pytest.raises(UgtError, match=rf"{bad}: not a readable eval result .*re-run `ugt eval`"):
        write_combined_report({"state": bad}, tmp_path / "out")
    bad.write_text('{"splits": {}}')
    with pytest.raises(UgtError, match=rf"{bad}: this eval result has no 'sizes'"):
        write_combined_report({"state": bad}, tmp_path / "out")
    assert not (tmp_path / "out").exists()


def tiny_teachers(lib, ids, out, episode_length: int):
    """One PPO iteration of a 16-16 teacher per object of ``lib`` (what a DAgger rollout needs to label), in ``out``."""
    from ugt.teachers.config import ModelConfig, PPOConfig, TeachConfig
    from ugt.teachers.train import train_teacher

    tcfg = TeachConfig(worlds=2, iterations=1, num_steps_per_env=2, model=ModelConfig(hidden_dims=[16, 16]),
                       ppo=PPOConfig(num_learning_epochs=1, num_mini_batches=1), device="cpu",
                       env={"episode_length": episode_length})
    for oid in ids:
        train_teacher(lib, oid, tcfg, out)
    return out


def test_dagger_round_rolls_out_the_student_with_teacher_labels_and_trains_on_from_it(tiny_run, tmp_path, capsys):
    # ugt rollout --policy student:RUN: the distilled student acts, the library objects' teachers label; then
    # ugt distill --init RUN trains on both stores from the student's weights (a tiny lr: they barely move)
    import torch

    from ugt.cli import main
    from ugt.data.store import open_store

    lib, cfg, ids, st, enc, run = (tiny_run[k] for k in ("lib", "cfg", "ids", "st", "enc", "run"))
    teachers = tiny_teachers(lib, ids, tmp_path / "teachers", episode_length=5)
    dagger = tmp_path / "dagger"
    capsys.readouterr()
    assert main(["rollout", "--library", str(lib), "--teachers", str(teachers), "--store", str(dagger),
                 "--preset", str(cfg), "--policy", f"student:{run}", "--trajectories", "1", "--worlds", "2",
                 "--device", "cpu"]) == 0
    printed = capsys.readouterr().out
    assert "objects have 1 DAgger episodes" in printed and "acting_success_rate_run" in printed
    store = open_store(dagger)
    assert store.config["kind"] == "dagger_rollout" and store.config["acting"]["policy"] == f"student:{run}"
    from ugt.teachers.train import file_sha256

    assert store.config["acting"]["sha256"] == file_sha256(run / "checkpoint.pt")  # which student acted
    assert sorted(store.objects) == ids and all(r.length == 5 for r in store.episodes())
    slow = tmp_path / "slow.yaml"
    slow.write_text(cfg.read_text().replace("  batch_size: 8\n", "  batch_size: 8\n  lr: 1.0e-12\n"))
    again = tmp_path / "round2"
    assert main(["distill", "--store", str(st), "--store", str(dagger), "--library", str(lib), "--s-encoder",
                 str(enc), "--out", str(again), "--preset", str(slow), "--init", str(run), "--no-progress"]) == 0
    rec = json.loads((again / "distill.json").read_text())
    assert rec["init"]["checkpoint"] == str((run / "checkpoint.pt").resolve()) and len(rec["stores"]) == 2
    w0 = torch.load(run / "checkpoint.pt", weights_only=False)["model"]
    w1 = torch.load(again / "checkpoint.pt", weights_only=False)["model"]
    for k in w0:
        torch.testing.assert_close(w1[k], w0[k], atol=1e-6, rtol=0)  # started from the student's weights
    # an --init of another architecture, or with --resume: one line, and no run folder
    other = tmp_path / "other.yaml"
    other.write_text(cfg.read_text().replace("  d_model: 16\n", "  d_model: 8\n"))
    base = ["distill", "--store", str(st), "--library", str(lib), "--s-encoder", str(enc), "--no-progress"]
    e = _one_line(main, base + ["--out", str(tmp_path / "r3"), "--preset", str(other), "--init", str(run)], capsys)
    assert "its weights do not fit this student" in e and not (tmp_path / "r3").exists()
    e = _one_line(main, base + ["--out", str(again), "--preset", str(slow), "--init", str(run), "--resume"], capsys)
    assert "drop one of them" in e
    e = _one_line(main, ["rollout", "--library", str(lib), "--teachers", str(teachers), "--store",
                         str(tmp_path / "d2"), "--preset", str(cfg), "--s-encoder", str(enc)], capsys)
    assert "--s-encoder goes with --policy" in e and not (tmp_path / "d2").exists()

"""Vision-setting student in evaluation (CPU, tiny): the eval env renders the cameras the student's stores
were rendered with, the object feature is the V-Encoder's of each world's partial cloud prepared as
distillation prepares it, the student reads the env's vision groups, `ugt eval` runs it per split, the
combined state + vision report, and one-line errors."""

import json

import numpy as np
import pytest
import torch

from test_distill import GROUPS, TINY, make_encoder, make_store, random_steps
from ugt import UgtError
from ugt.sim.cameras import CameraConfig
from ugt.student.train import StudentConfig

SPLITS = ["train", "test_seen_category", "test_unseen_category"]
POINTS = 64  # points per partial cloud: not the default 1024, so the recorded cameras must reach the env
CAMS = CameraConfig(resolution=32, num_points=POINTS).model_dump(mode="json")
RECORDED = {k: v for k, v in CAMS.items() if k != "max_worlds_per_render"}  # a memory bound, not recorded


def make_vision_store(root, ids, cameras=CAMS, episodes=2, length=8, seed=0):
    """A vision store with the groups and dtypes `ugt rollout --vision` writes (random values; a few steps with
    an empty cloud), its config naming the cameras as a rollout's does (None: no cameras recorded)."""
    from ugt.data.store import TrajectoryWriter
    from ugt.teachers.rollout import vision_store_groups

    groups = {k: ((d,), "float32") for k, d in GROUPS.items()}
    groups.update(vision_store_groups(POINTS))
    config = {"kind": "teacher_rollout", "env": {"vision": True, "cameras": cameras}} if cameras else {"test": 1}
    rng = np.random.default_rng(seed)
    with TrajectoryWriter(root, config, groups, chunk_steps=64, durable=False) as w:
        for oid in ids:
            for e in range(episodes):
                arr = random_steps(rng, length)
                arr["vision_object_state"] = rng.standard_normal((length, 12)).astype(np.float32)
                arr["vision_distance"] = rng.uniform(0, 0.3, (length, 36)).astype(np.float32)
                count = rng.integers(1, 400, length).astype(np.int32)
                count[0] = 0
                cloud = (rng.uniform(-0.03, 0.03, (length, POINTS, 3)) + [0, 0, 0.63]).astype(np.float16)
                cloud[count == 0] = 0
                arr["partial_cloud"], arr["partial_count"] = cloud, count
                w.add_episode(oid, e, arr, "teacher0")
    return root


def make_v_encoder(path, seed=0):
    """An untrained V-Encoder checkpoint in the format `ugt encoder train --kind v` writes."""
    from ugt.encoders.model import make_model
    from ugt.encoders.train import CHECKPOINT_FORMAT, EncoderConfig

    torch.manual_seed(seed)
    m = make_model("v", 128, 64).eval()
    torch.save({"format": CHECKPOINT_FORMAT, "kind": "v", "model_args": m.model_args(), "model": m.state_dict(),
                "config": EncoderConfig().model_dump()}, path)
    return path


def _objects():
    from test_evaluation import _cloud
    from ugt.sim.env import EnvObject
    from ugt.sim.scene import ObjectAsset, resting_pose

    objs = []
    for a, split in ((ObjectAsset.box(0.06, id="box"), "train"),
                     (ObjectAsset.cylinder(0.03, 0.08, id="cyl"), "test_seen_category")):
        p = resting_pose(a)
        turned = np.concatenate([p[:3], [0.0, 0.0, np.sin(0.3), np.cos(0.3)]])
        objs.append(EnvObject(a, _cloud(a), np.stack([p, turned]).astype(np.float32), a.id, split))
    return objs


def test_vision_student_feature_groups_and_evaluation(tmp_path):
    from ugt.encoders import load_encoder
    from ugt.encoders.model import prepare
    from ugt.evaluation.evaluate import EvalConfig, evaluate
    from ugt.evaluation.policies import StudentPolicy
    from ugt.sim.env import EnvConfig, pose_env
    from ugt.student.distill import distill
    from ugt.student.features import partial_features, prepare_partial

    objs = _objects()
    venc = make_v_encoder(tmp_path / "venc.pt")
    run = tmp_path / "run"
    distill([make_vision_store(tmp_path / "st", ["box", "cyl"])], {o.asset.id: o.cloud for o in objs}, None, run,
            StudentConfig(**TINY, steps=2), v_encoder=venc, progress=False, setting="vision")
    rec = json.loads((run / "distill.json").read_text())
    assert rec["setting"] == "vision" and rec["cameras"] == RECORDED and rec["encoder"]["kind"] == "v"

    policy = StudentPolicy(run, None, "cpu")  # the V-Encoder comes from distill.json
    base = EnvConfig(episode_length=4, device="cpu", reward={"success_threshold": 1.0},
                     cameras={"resolution": 200, "max_worlds_per_render": 3})
    env_cfg = policy.adapt_env_config(base)
    assert env_cfg.vision and env_cfg.cameras.resolution == 32 and env_cfg.cameras.num_points == POINTS
    assert env_cfg.cameras.max_worlds_per_render == 3  # a memory bound: the eval env's own
    assert not base.vision  # a copy
    env = pose_env(objs, [0, 0, 1, 1], env_cfg)
    env.reset_to([0, 1, 0, 1])
    policy.bind(env)

    # the feature: the V-Encoder of each world's partial cloud, float16 as the store keeps it, centred its way
    got = policy.object_feature(env)
    pts, count = env.obs_group("partial_cloud"), env.obs_group("partial_count")
    assert pts.shape == (4, POINTS, 3) and (count > 0).all()
    model, ckpt = load_encoder(venc)
    with torch.no_grad():
        want = model.encode(prepare(pts.clone().half().float(), ckpt["config"]["normalize"]))
    torch.testing.assert_close(got, want, atol=1e-5, rtol=1e-5)
    assert got.abs().sum() > 0 and (got[0] - got[2]).abs().max() > 1e-4  # box and cylinder differ
    # ... and it is what distillation computes from that cloud written to the store (float16) and read back
    torch.testing.assert_close(partial_features(model, ckpt, pts.clone().half(), count.clone()), got)

    # the student's groups: object_state / hand_object_distance come from the env's vision groups
    action = policy.act(env)
    obs = {"proprioception": env.obs_group("proprioception"), "previous_action": env.obs_group("previous_action"),
           "object_state": env.obs_group("vision_object_state"),
           "hand_object_distance": env.obs_group("vision_distance"), "time": env.obs_group("time"),
           "object_feature": got}
    assert obs["object_state"].shape == (4, 12)
    with torch.no_grad():
        torch.testing.assert_close(action, policy.model(obs).clamp(-1, 1))
    torch.testing.assert_close(env.obs_group("object_feature"), got)

    # partial_count == 0: a zero cloud and a zero feature, whatever the points hold
    cloud = torch.rand(3, POINTS, 3)
    n = torch.tensor([5, 0, 2000], dtype=torch.int32)
    assert (prepare_partial(cloud, n)[1] == 0).all() and (prepare_partial(cloud, n)[0] != 0).any()
    f = partial_features(model, ckpt, cloud, n)
    assert (f[1] == 0).all() and (f[0] != 0).any() and (f[2] != 0).any()

    cfg = EvalConfig(episodes_per_object=2, worlds=4, episode_length=4, diversity_trajectories=1, device="cpu")
    r = evaluate(policy, objs, {"train": ["box"], "test_seen_category": ["cyl"], "test_unseen_category": []},
                 cfg, env_cfg, progress=False)
    for s in ("train", "test_seen_category"):
        assert 0.0 <= r["splits"][s]["success"] <= 1.0 and r["splits"][s]["episodes"] == 2
    assert r["policy"]["setting"] == "vision" and r["policy"]["cameras_from"] == "distill.json"
    assert r["config"]["env"]["vision"] is True

    # an env without cameras is refused at bind; a store that records no cameras leaves the env config's
    from ugt.sim.env import EnvConfig as E

    plain = pose_env(objs[:1], [0], E(episode_length=4, device="cpu"))
    with pytest.raises(UgtError, match="renders no cameras"):
        policy.bind(plain)
    run2 = tmp_path / "run2"
    distill([make_vision_store(tmp_path / "st2", ["box"], cameras=None)], {"box": objs[0].cloud}, None, run2,
            StudentConfig(**TINY, steps=1), v_encoder=venc, progress=False, setting="vision")
    p2 = StudentPolicy(run2, None, "cpu")
    assert p2.adapt_env_config(base).cameras.resolution == 200 and p2.describe()["cameras_from"] == "env config"


def _tiny_library(tmp_path, main):
    """box_000, cylinder_000 (train), box_001 (test_seen_category), sphere_000 (test_unseen_category), convex
    only (no CoACD), with 1 rollout and 2 eval poses each."""
    lib_cfg = tmp_path / "lib.yaml"
    lib_cfg.write_text("seed: 0\nseen_families: [box, cylinder]\nunseen_families: [sphere]\ntrain_per_family: 1\n"
                       "test_seen_per_family: 1\ntest_unseen_per_family: 1\nmin_size: 0.05\nmax_size: 0.08\n"
                       "cloud_points: 256\n")
    lib = tmp_path / "lib"
    assert main(["assets", "build", "--config", str(lib_cfg), "--out", str(lib), "--workers", "1"]) == 0
    return lib


_CLI_PRESET = ("poses:\n  train: 1\n  rollout: 1\n  eval: 2\n  worlds: 8\n  settle_seconds: 0.5\n  device: cpu\n"
               "student:\n  blocks: 1\n  d_model: 16\n  heads: 2\n  ffn: 32\n  head_dims: [32]\n"
               "  batch_size: 8\n  steps: 2\n  device: cpu\n"
               "distill:\n  buffer_chunks: 1\n")


def _vision_run(tmp_path, main, sections: str, ids: list[str]):
    """(library, preset, store, V-Encoder, run): the tiny library with poses for ``ids``, a preset of
    _CLI_PRESET + ``sections``, a random vision store of box_000 and cylinder_000, an untrained V-Encoder and the
    vision student `ugt distill` trains from them."""
    lib = _tiny_library(tmp_path, main)
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text(_CLI_PRESET + sections)
    assert main(["poses", "--library", str(lib), "--preset", str(cfg), "--objects", *ids]) == 0
    st = make_vision_store(tmp_path / "st", ["box_000", "cylinder_000"])
    venc = make_v_encoder(tmp_path / "venc.pt")
    run = tmp_path / "run"
    assert main(["distill", "--store", str(st), "--library", str(lib), "--setting", "vision", "--v-encoder",
                 str(venc), "--out", str(run), "--preset", str(cfg), "--no-progress"]) == 0
    return lib, cfg, st, venc, run


def test_eval_cli_vision_student_per_split_and_errors(tmp_path, capsys):
    from ugt.cli import main

    lib, cfg, st, venc, run = _vision_run(
        tmp_path, main, "env:\n  goal: [0.0, 0.0, 0.65]\n  reward:\n    success_threshold: 0.1\n"
                        "eval:\n  episodes_per_object: 2\n  worlds: 8\n  episode_length: 4\n  device: cpu\n",
        ["box_000", "box_001", "cylinder_000", "sphere_000"])
    capsys.readouterr()
    out = tmp_path / "eval"
    assert main(["eval", "--library", str(lib), "--policy", f"student:{run}", "--out", str(out), "--preset", str(cfg),
                 "--no-progress", "--objects", "box_000", "box_001", "sphere_000"]) == 0
    assert capsys.readouterr().out.startswith("eval (vision): train ")
    r = json.loads((out / "eval.json").read_text())
    assert list(r["splits"]) == SPLITS
    for s in SPLITS:  # one object per split, a finite rate each
        assert r["splits"][s]["objects"] == 1 and r["splits"][s]["episodes"] == 2
        assert 0.0 <= r["splits"][s]["success"] <= 1.0
    assert r["policy"]["setting"] == "vision" and r["policy"]["v_encoder"] == str(venc.resolve())
    env = r["config"]["env"]
    assert env["vision"] is True and env["cameras"]["resolution"] == 32 and env["cameras"]["num_points"] == POINTS
    rep = (out / "report.md").read_text()
    assert "(vision setting)" in rep and "88.9" in rep  # the paper's vision row
    # an explicit --v-encoder equal to the recorded one is accepted
    assert main(["eval", "--library", str(lib), "--policy", f"student:{run}", "--v-encoder", str(venc), "--out",
                 str(tmp_path / "eval2"), "--preset", str(cfg), "--no-progress", "--objects", "box_000",
                 "--splits", "train"]) == 0
    capsys.readouterr()

    base = ["eval", "--library", str(lib), "--out", str(tmp_path / "e"), "--preset", str(cfg), "--objects", "box_000"]

    def err(args):
        assert main(base + args) == 2
        e = capsys.readouterr().err.strip()
        assert e.count("\n") == 0, e
        return e

    senc = make_encoder(tmp_path / "senc.pt")
    assert "vision-setting student" in err(["--policy", f"student:{run}", "--s-encoder", str(senc)])
    other = make_v_encoder(tmp_path / "venc2.pt", seed=4)
    assert "not the encoder" in err(["--policy", f"student:{run}", "--v-encoder", str(other)])
    assert "--v-encoder is for a vision-setting student" in err(["--policy", "teachers:x", "--v-encoder", str(venc)])
    state_run = tmp_path / "state"
    assert main(["distill", "--store", str(make_store(tmp_path / "sst", ["box_000"])), "--library", str(lib),
                 "--s-encoder", str(senc), "--out", str(state_run), "--preset", str(cfg), "--no-progress"]) == 0
    capsys.readouterr()
    assert "state-setting student" in err(["--policy", f"student:{state_run}", "--v-encoder", str(venc)])
    venc.rename(tmp_path / "moved.pt")  # the recorded V-Encoder is gone
    assert "no encoder checkpoint" in err(["--policy", f"student:{run}"])
    # distill: a state store cannot give a vision student, and the error says how to get a vision store
    e = main(["distill", "--store", str(tmp_path / "sst"), "--library", str(lib), "--setting", "vision",
              "--v-encoder", str(other), "--out", str(tmp_path / "r3"), "--preset", str(cfg)])
    msg = capsys.readouterr().err.strip()
    assert e == 2 and "ugt rollout --vision" in msg and "not built yet" not in msg


def _result(setting, rates, preset="smoke"):
    sp = {s: {"success": r, "objects": 1, "episodes": 2, "successes": 0, "broken": 0} for s, r in zip(SPLITS, rates)}
    return {"splits": sp, "sizes": {"objects": 3, "episodes": 6, "episodes_per_object": 2, "episode_length": 4},
            "device": {"type": "cpu"}, "timing": {"wall_s": 1.5}, "policy": {"kind": "student", "setting": setting,
                                                                            "checkpoint": f"{setting}/ckpt.pt"},
            "config": {"preset": preset, "env": {}}}


def test_combined_report_puts_state_and_vision_side_by_side(tmp_path):
    from ugt.evaluation.report import SMOKE_WARNING, write_combined_report

    for st, rates in (("state", [1.0, 0.5, None]), ("vision", [0.25, 0.0, 1.0])):
        (tmp_path / st).mkdir()
        (tmp_path / st / "eval.json").write_text(json.dumps(_result(st, rates)))
    rep = write_combined_report({"state": tmp_path / "state" / "eval.json",
                                 "vision": tmp_path / "vision" / "eval.json"}, tmp_path)
    md = (tmp_path / "report.md").read_text()
    assert "| **ours** | **100.0 / 50.0 / n/a** | **25.0 / 0.0 / 100.0** |" in md
    assert "| UniGraspTransformer (paper) | 91.2 / 89.2 / 88.3 | 88.9 / 87.3 / 86.8 |" in md
    assert md.count(SMOKE_WARNING) == 1 and set(rep["settings"]) == {"state", "vision"}
    assert json.loads((tmp_path / "report.json").read_text())["settings"]["vision"]["ours"]["train"] == 25.0
    # only the state result: the vision column says so; a result under the wrong setting is refused
    write_combined_report({"state": tmp_path / "state" / "eval.json", "vision": tmp_path / "none.json"}, tmp_path)
    assert "| **ours** | **100.0 / 50.0 / n/a** | not evaluated |" in (tmp_path / "report.md").read_text()
    with pytest.raises(UgtError, match="evaluates a state-setting policy"):
        write_combined_report({"vision": tmp_path / "state" / "eval.json"}, tmp_path)


def test_vision_student_dagger_rollout_renders_its_cameras_and_trains_on(tmp_path, capsys):
    # ugt rollout --policy student:VISION_RUN: the vision student acts on the partial clouds of its stores' cameras
    # (not rollout.cameras), the teachers label, the store holds the vision groups; ugt distill --setting vision
    # --init trains on both stores from its weights
    from test_evaluation import tiny_teachers
    from ugt.cli import main
    from ugt.data.store import open_store
    from ugt.teachers.train import file_sha256

    ids = ["box_000", "cylinder_000"]
    lib, cfg, st, venc, run = _vision_run(tmp_path, main, "rollout:\n  cameras:\n    resolution: 24\n", ids)
    teachers = tiny_teachers(lib, ids, tmp_path / "teachers", episode_length=3)
    capsys.readouterr()
    dagger = tmp_path / "dagger"
    assert main(["rollout", "--library", str(lib), "--teachers", str(teachers), "--store", str(dagger), "--preset",
                 str(cfg), "--policy", f"student:{run}", "--vision", "--trajectories", "1", "--worlds", "1",
                 "--device", "cpu"]) == 0
    printed = capsys.readouterr().out
    assert "renders the cameras of its stores" in printed and "objects have 1 DAgger episodes" in printed
    store = open_store(dagger)
    assert store.config["kind"] == "dagger_rollout" and store.config["acting"]["sha256"] == file_sha256(
        run / "checkpoint.pt")
    cams = store.config["env"]["cameras"]
    assert store.config["env"]["vision"] and {k: cams[k] for k in RECORDED} == RECORDED  # 32 px, 64 points
    assert sorted(store.objects) == ids and all(r.length == 3 for r in store.episodes())
    ep = next(iter(store.episodes()))
    arrays = store.read_episode(ep)
    assert arrays["partial_cloud"].shape == (3, POINTS, 3) and arrays["partial_cloud"].dtype == np.float16
    assert (arrays["partial_count"] > 0).all() and arrays["vision_distance"].shape == (3, 36)
    again = tmp_path / "round2"
    assert main(["distill", "--store", str(st), "--store", str(dagger), "--library", str(lib), "--setting", "vision",
                 "--v-encoder", str(venc), "--out", str(again), "--preset", str(cfg), "--init", str(run),
                 "--no-progress"]) == 0
    rec = json.loads((again / "distill.json").read_text())
    assert rec["setting"] == "vision" and rec["cameras"] == RECORDED and len(rec["stores"]) == 2
    assert rec["init"]["checkpoint"] == str((run / "checkpoint.pt").resolve())
    # --v-encoder without --policy: one line, and no store
    assert main(["rollout", "--library", str(lib), "--teachers", str(teachers), "--store", str(tmp_path / "d2"),
                 "--preset", str(cfg), "--v-encoder", str(venc)]) == 2
    e = capsys.readouterr().err.strip()
    assert "--v-encoder goes with --policy" in e and e.count("\n") == 0 and not (tmp_path / "d2").exists()
    # a damaged cameras record in the student's distill.json: one line naming it, and no store
    rec = json.loads((run / "distill.json").read_text())
    (run / "distill.json").write_text(json.dumps({**rec, "cameras": {**rec["cameras"], "resolution": -1}}))
    assert main(["rollout", "--library", str(lib), "--teachers", str(teachers), "--store", str(tmp_path / "d3"),
                 "--preset", str(cfg), "--policy", f"student:{run}", "--device", "cpu"]) == 2
    e = capsys.readouterr().err.strip()
    assert f"{run / 'distill.json'} [cameras]" in e and "resolution" in e and e.count("\n") == 0, e
    assert not (tmp_path / "d3").exists()

"""DAgger baseline on the CPU, tiny: two 1-iteration teachers, 2 Distillation iterations over a 2-object env.

Checks that rsl-rl's Distillation runs with the multi-teacher (finite behaviour loss, rsl-rl checkpoint)
and that the multi-teacher answers every world with exactly its own object's teacher.
"""

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from ugt import UgtError, stack_versions
from ugt.sim.env import EnvConfig, EnvObject
from ugt.sim.scene import ObjectAsset, resting_pose
from ugt.teachers.config import ModelConfig, PPOConfig, TeachConfig

IDS = ["box", "cyl"]


def _obj(asset, half, seed):
    p = resting_pose(asset)
    rng = np.random.default_rng(seed)
    cloud = rng.uniform(-half, half, (64, 3)).astype(np.float32)
    table = [np.concatenate([p[:3], [0.0, 0.0, np.sin(h), np.cos(h)]]) for h in np.linspace(0, 1.2, 4)]
    return EnvObject(asset, cloud, np.asarray(table, np.float32))


def _objects():
    return [_obj(ObjectAsset.box(0.06), 0.03, 0), _obj(ObjectAsset.cylinder(0.03, 0.08), 0.03, 1)]


def _teach_cfg(seed):
    # Different seeds: the two teachers must differ, or "its own teacher" would be untestable.
    return TeachConfig(worlds=2, iterations=1, num_steps_per_env=2, checkpoint_every=1, keep_checkpoints=1,
                       model=ModelConfig(hidden_dims=[16, 16]), logger="none",
                       ppo=PPOConfig(num_learning_epochs=1, num_mini_batches=1), device="cpu", seed=seed,
                       env=EnvConfig(episode_length=4))


DAGGER = dict(worlds=2, iterations=2, num_steps_per_env=3, save_interval=1, hidden_dims=[32, 32],
              device="cpu", random_episode_start=False)


@pytest.fixture(scope="module")
def teachers(tmp_path_factory):
    from ugt.teachers.train import train_teacher

    out = tmp_path_factory.mktemp("teachers")
    for i, (oid, obj) in enumerate(zip(IDS, _objects())):
        s = train_teacher(None, oid, _teach_cfg(seed=i), out, env_object=obj)
        assert s["iterations"] == 1
    return out


def test_dagger_runs_rsl_rl_distillation(teachers, tmp_path):
    from ugt.student.dagger import train_dagger

    s = train_dagger(None, teachers, IDS, DAGGER, tmp_path / "dagger", env_objects=_objects())
    assert s["iterations"] == 2 and len(s["losses"]) == 2 and s["losses_finite"]
    assert np.isfinite(s["behavior"]) and s["behavior"] > 0
    state = torch.load(s["checkpoint"], weights_only=False)
    assert state["iter"] == 1 and {"student_state_dict", "optimizer_state_dict"} <= set(state)
    # the teachers stay in their folders, named with their sha256 in the run record, not in every checkpoint
    from ugt.teachers.train import file_sha256

    assert "teacher_state_dict" not in state
    rec = json.loads((tmp_path / "dagger" / "dagger.json").read_text())
    assert rec["teacher_sha256"] == [file_sha256(Path(p)) for p in rec["teacher_checkpoints"]]
    assert [Path(p).parent.name for p in rec["teacher_checkpoints"]] == list(IDS)
    # the run record keeps what the call trained (a lease's session_results reads it), the losses aside
    last = json.loads((tmp_path / "dagger" / "dagger.json").read_text())["last_run"]
    assert last == {k: v for k, v in s.items() if k != "losses"} and last["versions"] == stack_versions()
    # a second call is a no-op resume at the target, and leaves the record of the call that trained
    again = train_dagger(None, teachers, IDS, DAGGER, tmp_path / "dagger", env_objects=_objects())
    assert again["iterations"] == 2 and again["iterations_this_run"] == 0
    assert json.loads((tmp_path / "dagger" / "dagger.json").read_text())["last_run"] == last
    # the trained student is an evaluation policy: its mean action from the saved student weights
    from ugt.evaluation.policies import make_policy
    from ugt.sim.env import EnvConfig, GraspEnv

    policy = make_policy(f"dagger:{tmp_path / 'dagger'}")
    env = GraspEnv(_objects(), [0, 1], EnvConfig(episode_length=5, device="cpu"))
    policy.bind(env)
    a = policy.act(env)
    assert a.shape == (2, 24) and torch.isfinite(a).all() and policy.describe()["kind"] == "dagger"
    assert torch.equal(a, policy.act(env))  # deterministic
    # it can act in a DAgger rollout too (ugt rollout --policy dagger:DIR): the store records its checkpoint's hash
    from ugt.teachers.rollout import acting_policy

    _, record = acting_policy(f"dagger:{tmp_path / 'dagger'}")
    assert record == {"policy": f"dagger:{tmp_path / 'dagger'}", "sha256": file_sha256(Path(policy.describe()["checkpoint"]))}
    # the teachers as one policy: each world gets its own object's teacher action
    teach = make_policy(f"teachers:{teachers}")
    env_t = GraspEnv(_objects(), [0, 1], EnvConfig(episode_length=5, device="cpu"))
    env_t.objects[0].asset.id, env_t.objects[1].asset.id = IDS[0], IDS[1]
    teach.bind(env_t)
    from ugt.teachers.train import load_policy
    from tensordict import TensorDict

    got = teach.act(env_t)
    for w, oid in enumerate(IDS):
        actor, _, _ = load_policy(teachers / oid, "cpu")
        ref = actor(TensorDict({"policy": env_t.obs_t[w:w + 1]}, batch_size=[1]))
        assert torch.allclose(got[w], ref[0].clamp(-1, 1), atol=1e-6)


def test_multi_teacher_answers_each_world_with_its_own_teacher(teachers):
    from ugt.student.dagger import MultiTeacher
    from ugt.teachers.train import load_policy

    world_objects = [0, 1, 1, 0, 1]  # not grouped: the dispatch must not rely on contiguous slices
    multi = MultiTeacher.from_folders([teachers / o for o in IDS], world_objects)
    obs = TensorDict({"policy": torch.randn(5, 272)}, batch_size=[5])
    with torch.inference_mode():
        got = multi(obs)
        own = [load_policy(teachers / o, "cpu")[0] for o in IDS]
        ref = [a(obs) for a in own]  # each teacher on every world
        idx = [torch.tensor([w for w, o in enumerate(world_objects) if o == k]) for k in range(len(IDS))]
        ref_own = [a(obs[i]) for a, i in zip(own, idx)]  # each teacher on its own worlds: the same shapes
    assert (ref[0] - ref[1]).abs().max() > 1e-3, "teachers are identical; the test would prove nothing"
    for k, i in enumerate(idx):
        assert torch.equal(got[i], ref_own[k]), f"worlds {i.tolist()} did not get teacher {k}'s actions"
    for w, k in enumerate(world_objects):
        # against the teacher run on all 5 worlds: a matmul of another batch size may round differently
        # (seen with a fresh venv's CPU torch), far below the teachers' difference
        assert torch.allclose(got[w], ref[k][w], rtol=0, atol=1e-6), f"world {w} did not get teacher {k}'s action"
    with pytest.raises(UgtError):
        multi(obs[:3])


def test_runner_teacher_matches_each_teacher_on_env_observations(teachers):
    from ugt.student.dagger import DaggerConfig, build_runner
    from ugt.teachers.train import load_policy

    runner, world_objects = build_runner(None, teachers, IDS, DaggerConfig(**DAGGER), None, env_objects=_objects())
    assert runner.alg.teacher_loaded and list(world_objects) == [0, 0, 1, 1]
    obs = runner.env.get_observations()
    with torch.inference_mode():
        got = runner.alg.teacher(obs)
        for k, oid in enumerate(IDS):
            sl = slice(2 * k, 2 * k + 2)  # worlds grouped by object, 2 each
            assert torch.equal(got[sl], load_policy(teachers / oid, "cpu")[0](obs[sl]))


def test_dagger_student_gets_the_object_feature(teachers, tmp_path):
    """With s_encoder the MLP's input is the 272-d state plus the 128-d S-Encoder feature of each world's
    posed cloud, in training (rsl-rl's obs groups) and in evaluation (DaggerPolicy), and the feature is
    the one ObjectFeaturizer gives for that world's object and pose."""
    from test_distill import make_encoder

    from ugt.evaluation.policies import make_policy
    from ugt.sim.env import EnvConfig, GraspEnv
    from ugt.student.dagger import DaggerConfig, student_groups, train_dagger
    from ugt.student.features import ObjectFeaturizer, stack_clouds

    enc = make_encoder(tmp_path / "enc.pt", points=64)
    cfg = dict(DAGGER, s_encoder=str(enc))
    s = train_dagger(None, teachers, IDS, cfg, tmp_path / "dagger_f", env_objects=_objects())
    assert s["iterations"] == 2 and s["losses_finite"]
    state = torch.load(s["checkpoint"], weights_only=False)["student_state_dict"]
    first = next(v for k, v in state.items() if k.startswith("mlp") and k.endswith("weight"))
    assert first.shape[1] == 272 + 128
    policy = make_policy(f"dagger:{tmp_path / 'dagger_f'}")
    env = GraspEnv(_objects(), [1, 0, 1], EnvConfig(episode_length=5, device="cpu"))
    policy.bind(env)
    a = policy.act(env)
    assert a.shape == (3, 24) and torch.isfinite(a).all()
    feat = ObjectFeaturizer.from_checkpoint(enc, stack_clouds([o.cloud for o in env.objects]))
    want = feat(torch.tensor([1, 0, 1]), env.object_pose_t())
    assert torch.allclose(policy._feature(env), want)
    assert not torch.allclose(want[0], want[1])  # different objects, different features
    # bad input: the group without an encoder; a resume with another encoder
    with pytest.raises(UgtError, match="no s_encoder"):
        student_groups(DaggerConfig(student_obs=["policy", "object_feature"]))
    other = make_encoder(tmp_path / "other.pt", points=64, seed=1)
    with pytest.raises(UgtError, match="another S-Encoder"):
        train_dagger(None, teachers, IDS, dict(DAGGER, s_encoder=str(other)), tmp_path / "dagger_f",
                     env_objects=_objects())


# ---- bad input: one line naming the input, nothing left at --out

def _copy_teachers(teachers, dst):
    import shutil

    shutil.copytree(teachers, dst)
    return dst


def _newest(folder):
    from ugt.teachers.train import newest_checkpoint

    return newest_checkpoint(folder)


def test_a_damaged_teacher_checkpoint_or_config_is_named_and_leaves_no_out(teachers, tmp_path):
    from ugt.student.dagger import train_dagger

    bad = _copy_teachers(teachers, tmp_path / "t_ck")
    ck = _newest(bad / "cyl")
    ck.write_bytes(b"\x09garbage" * 300)
    with pytest.raises(UgtError, match=rf"{ck}: not a readable teacher checkpoint") as e:
        train_dagger(None, bad, IDS, DAGGER, tmp_path / "d1", env_objects=_objects())
    assert "\n" not in str(e.value) and not (tmp_path / "d1").exists()
    bad = _copy_teachers(teachers, tmp_path / "t_cfg")
    (bad / "box" / "config.json").write_bytes(b"\x00\xc7garbage" * 300)
    with pytest.raises(UgtError, match=rf"{bad / 'box' / 'config.json'}: not a readable teacher config"):
        train_dagger(None, bad, IDS, DAGGER, tmp_path / "d2", env_objects=_objects())
    assert not (tmp_path / "d2").exists()
    (bad / "box" / "config.json").write_text('{"worlds": "many"}')
    with pytest.raises(UgtError, match=rf"{bad / 'box' / 'config.json'}: bad value for 'worlds'"):
        train_dagger(None, bad, IDS, DAGGER, tmp_path / "d2", env_objects=_objects())
    assert not (tmp_path / "d2").exists()
    # a checkpoint of another architecture than its config.json
    bad = _copy_teachers(teachers, tmp_path / "t_arch")
    state = torch.load(_newest(bad / "box"), weights_only=False)
    state["actor_state_dict"] = {k: v[..., :3] for k, v in state["actor_state_dict"].items()}
    torch.save(state, _newest(bad / "box"))
    with pytest.raises(UgtError, match=rf"{_newest(bad / 'box')}: the teacher checkpoint does not fit its config"):
        train_dagger(None, bad, IDS, DAGGER, tmp_path / "d3", env_objects=_objects())
    assert not (tmp_path / "d3").exists()
    # the same teachers as an evaluation policy: named at bind, not a traceback
    from ugt.student.dagger import MultiTeacher

    with pytest.raises(UgtError, match="does not fit its config"):
        MultiTeacher.from_folders([bad / o for o in IDS], [0, 1])


def test_bad_inputs_are_checked_before_the_run_folder_is_made(teachers, tmp_path, capsys):
    from test_distill import make_encoder

    from ugt.cli import main
    from ugt.student.dagger import train_dagger

    out = tmp_path / "d"
    with pytest.raises(UgtError, match="unknown device 'nonsense'"):
        train_dagger(None, teachers, IDS, dict(DAGGER, device="nonsense"), out, env_objects=_objects())
    assert not out.exists()
    garbage = tmp_path / "enc.pt"
    garbage.write_bytes(b"\x09garbage" * 300)
    with pytest.raises(UgtError, match=str(garbage)):
        train_dagger(None, teachers, IDS, dict(DAGGER, s_encoder=str(garbage)), out, env_objects=_objects())
    assert not out.exists()
    with pytest.raises(UgtError, match="no encoder checkpoint"):
        train_dagger(None, teachers, IDS, dict(DAGGER, s_encoder=str(tmp_path / "none.pt")), out,
                     env_objects=_objects())
    assert not out.exists()
    with pytest.raises(UgtError, match="unknown key 'worldz'"):
        train_dagger(None, teachers, IDS, dict(DAGGER, worldz=2), out, env_objects=_objects())
    assert not out.exists()
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    with pytest.raises(UgtError, match="is a file, not a folder; pass another --out"):
        train_dagger(None, teachers, IDS, DAGGER, a_file, env_objects=_objects())

    def err(*args):
        assert main(["dagger", "--teachers", str(teachers), "--out", str(out), *args]) == 2
        e = capsys.readouterr().err.strip()
        assert e.count("\n") == 0 and "Traceback" not in e, e
        assert not out.exists(), e
        return e

    lib = tmp_path / "nope"
    assert str(lib) in err("--library", str(lib))
    assert "no teacher for object 'sphere'" in err("--library", str(lib), "--objects", "box", "sphere")
    assert "unknown device 'nonsense'" in err("--library", str(lib), "--device", "nonsense")
    assert str(garbage) in err("--library", str(lib), "--s-encoder", str(garbage))
    enc = make_encoder(tmp_path / "ok_enc.pt")
    assert err("--library", str(lib), "--s-encoder", str(enc)).startswith("ugt: error: no library.json")


def test_dagger_config_strings_are_rsl_rl_choices(teachers, tmp_path, capsys):
    import importlib.util
    import typing

    from rsl_rl.utils import resolve_nn_activation

    from ugt.cli import main
    from ugt.config import validate
    from ugt.student.dagger import Activation, DaggerConfig, LossType

    for a in typing.get_args(Activation):
        resolve_nn_activation(a)  # every accepted name is one rsl-rl resolves
    assert set(typing.get_args(LossType)) == {"mse", "huber"}
    for key in ("logger", "loss_type", "activation"):
        with pytest.raises(UgtError, match=f"dg.yaml: bad value for '{key}'"):
            validate(DaggerConfig, {key: "bogus"}, "dg.yaml")
    out = tmp_path / "dg"
    cfg = tmp_path / "dg.yaml"
    base = ["dagger", "--library", str(tmp_path / "lib"), "--teachers", str(teachers), "--out", str(out),
            "--config", str(cfg)]
    for line in ("logger: none", "loss_type: bogus", "activation: bogus"):
        cfg.write_text(f"worlds: 2\niterations: 1\nnum_steps_per_env: 4\nhidden_dims: [32]\ndevice: cpu\n{line}\n")
        assert main(base) == 2
        e = capsys.readouterr().err.strip()
        assert e.count("\n") == 0 and f"{cfg}: bad value for '{line.split(':')[0]}'" in e, e
        assert not out.exists()
    if importlib.util.find_spec("wandb") is None:
        from ugt.student.dagger import train_dagger

        with pytest.raises(UgtError, match="logger: wandb needs the wandb package"):
            train_dagger(None, teachers, IDS, dict(DAGGER, logger="wandb"), out, env_objects=_objects())
        assert not out.exists()


def test_dagger_config_is_a_yaml_file_of_dagger_keys(teachers, tmp_path, capsys):
    from ugt.cli import main
    from ugt.config import preset_path

    out = tmp_path / "dg"

    def err(config):
        assert main(["dagger", "--library", str(tmp_path / "lib"), "--teachers", str(teachers), "--out", str(out),
                     "--config", str(config)]) == 2
        e = capsys.readouterr().err.strip()
        assert e.count("\n") == 0 and not out.exists(), e
        assert "YAML file of DaggerConfig keys" in e and "worlds" in e, e
        return e

    e = err(tmp_path / "nope.yaml")
    assert f"--config {tmp_path / 'nope.yaml'}: no such file" in e and "smoke, demo, paper" not in e
    e = err("smoke")
    assert "no such file ('smoke' is a preset of the pipeline stages" in e and "unknown key 'pipeline'" not in e
    e = err(preset_path("smoke"))
    assert "is a pipeline config (sections" in e and "unknown key" not in e


def test_a_damaged_dagger_checkpoint_is_named_in_eval_and_on_resume(teachers, tmp_path):
    from ugt.evaluation.policies import make_policy
    from ugt.student.dagger import train_dagger

    run = tmp_path / "run"
    train_dagger(None, teachers, IDS, dict(DAGGER, iterations=1), run, env_objects=_objects())
    ck = _newest(run)
    good = ck.read_bytes()
    ck.write_bytes(b"\x09garbage" * 300)
    with pytest.raises(UgtError, match=rf"{ck}: not a readable DAgger checkpoint .*pass the --out folder of "
                                       r"`ugt dagger`") as e:
        make_policy(f"dagger:{run}")
    assert "\n" not in str(e.value)
    before = sorted(p.name for p in run.iterdir())
    with pytest.raises(UgtError, match=rf"{ck}: not a readable DAgger checkpoint .*pass another --out"):
        train_dagger(None, teachers, IDS, dict(DAGGER, iterations=2), run, env_objects=_objects())
    assert sorted(p.name for p in run.iterdir()) == before
    torch.save({"student_state_dict": {"mlp.0.weight": torch.zeros(1)}}, ck)  # foreign weights
    with pytest.raises(UgtError, match=rf"{ck}: the student weights do not fit"):
        make_policy(f"dagger:{run}")
    ck.write_bytes(good)
    (run / "dagger.json").write_bytes(b"\x00\xc7garbage")
    with pytest.raises(UgtError, match=rf"{run / 'dagger.json'}: not a readable DAgger run record"):
        make_policy(f"dagger:{run}")
    with pytest.raises(UgtError, match=rf"{run / 'dagger.json'}: not a readable DAgger run record"):
        train_dagger(None, teachers, IDS, dict(DAGGER, iterations=2), run, env_objects=_objects())


def test_a_stop_signal_checkpoints_the_dagger_iteration_and_the_rerun_resumes(teachers, tmp_path, monkeypatch):
    # a lease call's deadline ends `ugt dagger` with a TERM: the iteration finishes and is saved, so the next call
    # resumes there instead of at the last periodic checkpoint (session 29 lost 32 of 132 iterations that way)
    import os
    import signal

    from ugt.sim.env import GraspEnv
    from ugt.student.dagger import train_dagger
    from ugt.teachers.stop import TeachingStopped
    from ugt.teachers.train import newest_checkpoint

    cfg = dict(DAGGER, iterations=4, save_interval=100)  # no periodic save before the end
    step, calls = GraspEnv.step, []

    def step_and_signal(self, actions):
        calls.append(1)
        if len(calls) == cfg["num_steps_per_env"] + 1:  # inside the second iteration's collection
            os.kill(os.getpid(), signal.SIGTERM)
        return step(self, actions)

    before = signal.getsignal(signal.SIGTERM)
    monkeypatch.setattr(GraspEnv, "step", step_and_signal)
    run = tmp_path / "dagger"
    with pytest.raises(TeachingStopped, match=f"dagger: stopped by SIGTERM with {run} at 2 of 4 iterations; "
                                              "the checkpoints are saved"):
        train_dagger(None, teachers, IDS, cfg, run, env_objects=_objects())
    assert signal.getsignal(signal.SIGTERM) is before  # handlers restored
    ck = newest_checkpoint(run)
    assert ck.name == "model_1.pt" and torch.load(ck, weights_only=False)["iter"] == 1
    monkeypatch.undo()
    s = train_dagger(None, teachers, IDS, cfg, run, env_objects=_objects())
    assert s["resumed_from"] == 2 and s["iterations_this_run"] == 2 and s["iterations"] == 4 and s["losses_finite"]

"""DAgger baseline on the CPU, tiny: two 1-iteration teachers, 2 Distillation iterations over a 2-object env.

Checks that rsl-rl's Distillation runs with the multi-teacher (finite behaviour loss, rsl-rl checkpoint)
and that the multi-teacher answers every world with exactly its own object's teacher.
"""

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from ugt import UgtError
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
    assert state["iter"] == 1 and {"student_state_dict", "teacher_state_dict", "optimizer_state_dict"} <= set(state)
    # the saved teacher is the two loaded actors, unchanged by training
    t0 = torch.load(next((teachers / "box").glob("model_*.pt")), weights_only=False)["actor_state_dict"]
    for k, v in t0.items():
        assert torch.equal(state["teacher_state_dict"][f"actors.0.{k}"], v)
    # a second call is a no-op resume at the target
    again = train_dagger(None, teachers, IDS, DAGGER, tmp_path / "dagger", env_objects=_objects())
    assert again["iterations"] == 2 and again["iterations_this_run"] == 0
    # the trained student is an evaluation policy: its mean action from the saved student weights
    from ugt.evaluation.policies import make_policy
    from ugt.sim.env import EnvConfig, GraspEnv

    policy = make_policy(f"dagger:{tmp_path / 'dagger'}")
    env = GraspEnv(_objects(), [0, 1], EnvConfig(episode_length=5, device="cpu"))
    policy.bind(env)
    a = policy.act(env)
    assert a.shape == (2, 24) and torch.isfinite(a).all() and policy.describe()["kind"] == "dagger"
    assert torch.equal(a, policy.act(env))  # deterministic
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

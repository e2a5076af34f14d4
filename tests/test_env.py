"""The grasp environment on the CPU: observation groups, kernels in place, rewards, resets, guard, rsl-rl."""

import numpy as np
import pytest
import torch

from ugt.sim.env import EnvConfig, EnvObject, GraspEnv
from ugt.sim.scene import SOLVER_CAP_BITS, ObjectAsset, resting_pose

W = 2


def _cloud(asset, n=256, seed=0):
    import trimesh

    m = trimesh.util.concatenate([trimesh.Trimesh(v, f) for v, f in asset.pieces])
    return trimesh.sample.sample_surface(m, n, seed=seed)[0].astype(np.float32)


@pytest.fixture(scope="module")
def env():
    box, cyl = ObjectAsset.box(0.06), ObjectAsset.cylinder(0.03, 0.08)
    rot = np.array([0.0, 0.0, np.sin(0.3), np.cos(0.3)], np.float32)  # a second pose: turned about z
    objs = []
    for a in (box, cyl):
        p = resting_pose(a)
        objs.append(EnvObject(a, _cloud(a), np.stack([p, np.concatenate([p[:3], rot])])))
    return GraspEnv(objs, [0, 1], EnvConfig(episode_length=6, device="cpu", seed=3))


def _quat_rotate(q, v):
    u, w = q[:3], q[3]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def test_groups_have_paper_sizes_and_share_memory(env):
    sizes = {n: env.obs_group(n).shape[1] for n in env.layout}
    assert sizes == {"proprioception": 167, "previous_action": 24, "object_state": 16,
                     "hand_object_distance": 36, "time": 29}
    assert env.obs_t.shape == (W, 272) and env.obs_group("object_feature").shape == (W, 128)
    view = env.obs_group("time")
    view[0, 0] = 123.0
    assert env.obs.numpy()[0, env.layout["time"][0]] == 123.0  # same memory as the Warp buffer
    with pytest.raises(Exception, match="unknown observation group"):
        env.obs_group("vision")


def test_observations_and_rewards_match_numpy(env):
    env.reset()
    rng = np.random.default_rng(0)
    for _ in range(3):
        env.step(torch.as_tensor(rng.uniform(-0.3, 0.3, (W, 24)), dtype=torch.float32))
    sc = env.scene
    body_q = sc.state_0.body_q.numpy()
    spec = sc.spec
    for w in range(W):
        # keypoints and distances, recomputed in numpy from body poses, the keypoint table and the cloud
        base = sc.first_body[w]
        names = sc.body_names
        kps = np.array([body_q[base + names.index(b), :3] + _quat_rotate(body_q[base + names.index(b), 3:], np.asarray(o))
                        for b, o in zip(spec.keypoint_bodies, spec.keypoint_offsets)])
        ob = body_q[sc.obj_body.numpy()[w]]
        cloud = env.objects[env.world_objects[w]].cloud
        world_cloud = np.array([ob[:3] + _quat_rotate(ob[3:], p) for p in cloud])
        d = np.linalg.norm(kps[:, None] - world_cloud[None], axis=2).min(1)
        a, n = env.layout["hand_object_distance"]
        np.testing.assert_allclose(env.obs_t[w, a:a + n].numpy(), np.clip(d, -5, 5), atol=2e-5)
        # object state: centre, quaternion, object-to-goal
        a, _ = env.layout["object_state"]
        np.testing.assert_allclose(env.obs_t[w, a:a + 3].numpy(), ob[:3], atol=1e-6)
        np.testing.assert_allclose(np.abs(env.obs_t[w, a + 3:a + 7].numpy()), np.abs(ob[3:]), atol=1e-6)
        np.testing.assert_allclose(env.obs_t[w, a + 13:a + 16].numpy(), np.array(env.cfg.goal) - ob[:3], atol=1e-6)
        # time: t/T then sin/cos of the raw step
        a, _ = env.layout["time"]
        t = env.progress_t[w].item()
        assert t == 3 and abs(env.obs_t[w, a].item() - t / env.cfg.episode_length) < 1e-6
        assert abs(env.obs_t[w, a + 1].item() - np.sin(t)) < 1e-5 and abs(env.obs_t[w, a + 2].item() - np.cos(t)) < 1e-5
        # reward of eq. (1)
        q = sc.finger_q()[w]
        mean_d = d.mean()
        f_c = float(mean_d < 0.06)
        g = np.linalg.norm(ob[:3] - np.array(env.cfg.goal))
        lift = world_cloud[:, 2].min() - env.cfg.scene.table_top  # the object's lowest point above the table
        assert abs(env.lift.numpy()[w] - lift) < 1e-5
        r_l = 0.1 * (1 + env.actions_t[w, 2].item()) * float(lift > 0.01)
        r = -mean_d + (1 - f_c) * -0.1 * np.linalg.norm(q - np.array(spec.q_open)) + \
            f_c * (r_l + 0.9 - 2.0 * g + float(g < 0.05))
        assert abs(env.reward_t[w].item() - r) < 1e-4
        # previous action = the sanitised action just applied
        a, n = env.layout["previous_action"]
        np.testing.assert_allclose(env.obs_t[w, a:a + n].numpy(), env.actions_t[w].numpy())


def test_time_out_resets_with_stored_poses(env):
    env.reset()
    env.pop_episode_stats()
    dones_seen = []
    for _ in range(env.max_episode_length):
        _, r, d, ex = env.step(torch.zeros(W, 24))
        dones_seen.append(d.clone())
        assert torch.isfinite(r).all()
    assert dones_seen[-1].all() and not torch.stack(dones_seen[:-1]).any()
    assert ex["time_outs"].all()
    ended, won = env.pop_episode_stats()  # one episode per world ended (none succeeded: zero actions)
    assert ended.tolist() == [1] * W and won.tolist() == [0] * W
    assert env.pop_episode_stats()[0].sum() == 0  # popped: cleared
    assert (env.progress_t == 0).all()
    poses = env.scene.object_pose()
    for w in range(W):  # the object stands at one of its object's two stored poses
        table = env.objects[env.world_objects[w]].poses
        k = env.pose_index[w].item()
        np.testing.assert_allclose(poses[w, :3], table[k, :3], atol=1e-5)


def test_bad_actions_and_broken_worlds_are_contained(env):
    env.reset()
    a = torch.zeros(W, 24)
    a[0, 3] = float("nan")
    a[1, 7] = float("inf")
    a[1, 8] = 7.0
    obs, r, d, ex = env.step(a)
    assert ex["log"]["/bad_actions"] == 3 and torch.isfinite(obs).all() and torch.isfinite(r).all()
    assert ex["log"]["/overflow_worlds"] == 0
    # a world whose state went non-finite is flagged, reset and reported; the other keeps running
    q = env.scene.state_0.joint_q.numpy()
    q[env.scene.finger_coord[1, 0]] = np.nan
    env.scene.state_0.joint_q.assign(q)
    obs, r, d, ex = env.step(torch.zeros(W, 24))
    assert ex["log"]["/nan_worlds"] == 1 and d.tolist() == [0, 1]
    # a guard reset is a truncation: PPO bootstraps through it, so ending an episode early earns nothing
    assert ex["time_outs"].tolist() == [False, True] and ex["guard_resets"].tolist() == [False, True]
    assert ex["guard_flags"].tolist() == [0, 1]  # FLAG_NONFINITE
    assert not ex["episode_success"][1]
    assert torch.isfinite(obs).all() and env.progress_t.tolist() == [2, 0]
    obs, r, d, ex = env.step(torch.zeros(W, 24))
    assert ex["log"]["/nan_worlds"] == 0 and torch.isfinite(obs).all()


def test_worlds_stopped_at_the_solver_cap_are_counted_apart_from_capacity_overflow():
    # a capped solve (scene.iterations) sets MuJoCo Warp's ITERATIONS overflow bit: counted as
    # /solver_capped_worlds, not as the capacity overflow that /overflow_worlds reports (raise nconmax / njmax)
    from ugt.sim.scene import SceneConfig

    box = ObjectAsset.box(0.06)
    capped = GraspEnv([EnvObject(box, _cloud(box), resting_pose(box)[None])], [0, 0],
                      EnvConfig(episode_length=6, device="cpu", seed=0,
                                scene=SceneConfig(iterations=1, ls_iterations=1)))
    capped.reset()
    g = torch.Generator().manual_seed(0)
    seen = 0
    for _ in range(6):  # random wrenches press the hand into the box and the table: one iteration is not enough
        _, _, _, ex = capped.step(torch.rand(2, 24, generator=g) * 2 - 1)
        assert ex["log"]["/overflow_worlds"] == 0
        seen += int(ex["log"]["/solver_capped_worlds"])
        niter = capped.scene.solver_iterations()
        bits = capped.overflow_t.numpy()
        assert ((bits & SOLVER_CAP_BITS) != 0).sum() == int(ex["log"]["/solver_capped_worlds"])
        assert (niter <= 1).all()
    assert seen > 0


def test_guarded_episodes_keep_why_the_guard_cut_a_world(env):
    # ugt eval's guard_reasons: the flag bits a world showed over its episode, kept after its reset
    from ugt.sim.episodes import GuardedEpisodes, guard_reason_counts

    env.reset()
    batch = GuardedEpisodes(env)
    q = env.scene.state_0.joint_q.numpy()
    q[env.scene.finger_coord[1, 0]] = np.nan
    env.scene.state_0.joint_q.assign(q)
    batch.step(torch.zeros(W, 24))
    batch.step(torch.zeros(W, 24))  # world 1 runs on from its reset; the flags stay
    assert batch.broken.tolist() == [False, True] and batch.guard_flags.tolist() == [0, 1]
    counts = guard_reason_counts(batch.guard_flags.cpu().numpy(), np.array([0, 1]), 3)  # world w in group w
    assert counts == {"non_finite": [0, 1, 0], "too_fast": [0, 0, 0], "left_workspace": [0, 0, 0]}


def test_guarded_episodes_count_the_steps_at_the_goal(env):
    # ugt eval's mean_steps_at_goal / left_goal: a world whose goal is put at its resting object counts every step
    # there; one whose goal is far away counts none (last_at_goal stays -1); the goal is restored after
    import warp as wp

    from ugt.sim.episodes import GuardedEpisodes

    env.reset()
    saved = env.goal.numpy().copy()
    g = saved.copy()
    g[0] = env.object_pose_t()[0, :3].cpu().numpy()  # world 0: the goal where its object rests
    env.goal.assign(g)
    try:
        batch = GuardedEpisodes(env)
        for _ in range(3):
            batch.step(torch.zeros(W, 24))
        assert batch.steps_at_goal.tolist() == [3, 0] and batch.last_at_goal.tolist() == [2, -1]
        assert batch.held().tolist() == [True, False] and batch.at_goal().tolist() == [True, False]
    finally:
        env.goal.assign(wp.array(saved, dtype=wp.vec3, device=env.goal.device))


def test_env_differences_name_each_setting_that_differs():
    from ugt.sim.env import EnvConfig, env_differences

    a = EnvConfig(scene={"multiccd": False}, device="cpu", seed=3).model_dump(mode="json")
    b = EnvConfig(episode_length=100, device="cuda:0", reward={"success_threshold": 0.04}).model_dump(mode="json")
    # device and seed are where and how it runs, not what the policy meets: left out
    assert env_differences(a, b) == ["episode_length: 200 -> 100", "reward.success_threshold: 0.05 -> 0.04",
                                     "scene.multiccd: False -> True"]
    assert env_differences(a, a) == []
    old = {k: v for k, v in a.items() if k != "obs"}  # an older config without a section: not a difference
    assert env_differences(old, b) == env_differences(a, b)


def test_hold_summary_matches_a_plain_count():
    # per group: steps at the goal summed, and of those that reached the goal but ended away from it, when they
    # were last there; tallies of two batches add up to those of the whole
    from ugt.sim.episodes import add_tallies, hold_fields, hold_summary

    rng = np.random.default_rng(0)
    n, Wn = 3, 40
    groups = rng.integers(0, n, Wn)
    at = rng.integers(0, 200, Wn)
    last = rng.integers(-1, 200, Wn)
    success = rng.random(Wn) < 0.7
    held = success & (rng.random(Wn) < 0.5)
    whole = hold_summary(at, last, success, held, groups, n)
    for g in range(n):
        m = groups == g
        left = m & success & ~held
        assert whole[g]["episodes"] == m.sum() and whole[g]["steps_at_goal"] == at[m].sum()
        assert whole[g]["left_goal"] == left.sum() and whole[g]["left_goal_last_steps"] == last[left].tolist()
        f = hold_fields(whole[g])
        assert f["mean_steps_at_goal"] == round(at[m].sum() / m.sum(), 2)
        assert f["left_goal_last_step_median"] == (float(np.median(last[left])) if left.any() else None)
    half = Wn // 2
    parts = [hold_summary(at[s], last[s], success[s], held[s], groups[s], n) for s in (slice(0, half), slice(half, None))]
    for g in range(n):
        merged = add_tallies(add_tallies(None, parts[0][g]), parts[1][g])
        assert merged == whole[g]
    assert hold_fields({"episodes": 0, "steps_at_goal": 0, "left_goal": 0, "left_goal_last_steps": []}) == \
        {"mean_steps_at_goal": None, "left_goal": 0, "left_goal_last_step_median": None}


def test_pass_after_a_reset_equals_a_full_pass(env):
    # The step recomputes only the reset worlds after a reset; a full recomputation must change nothing.
    env.reset()
    for _ in range(2):
        env.step(torch.full((W, 24), 0.2))
    q = env.scene.state_0.joint_q.numpy()
    q[env.scene.finger_coord[0, 0]] = np.nan  # world 0 breaks and is reset; world 1 runs on
    env.scene.state_0.joint_q.assign(q)
    obs, _, d, ex = env.step(torch.full((W, 24), 0.2))
    assert d.tolist() == [1, 0] and ex["log"]["/nan_worlds"] == 1
    assert env.scene.reset_mask.numpy().tolist() == [1, 0]
    after = (obs.clone(), env.dist.numpy().copy(), env.success_t.clone())
    env._post_physics()
    assert torch.equal(env.obs_t, after[0]) and np.array_equal(env.dist.numpy(), after[1])
    assert torch.equal(env.success_t, after[2])


def test_rsl_rl_ppo_learns_a_few_iterations(env, tmp_path):
    from rsl_rl.runners import OnPolicyRunner

    from ugt.sim.vecenv import GraspVecEnv

    venv = GraspVecEnv(env)
    obs = venv.get_observations()
    assert obs["policy"].shape == (W, 272) and obs["hand_object_distance"].shape == (W, 36)
    mlp = {"class_name": "rsl_rl.models.MLPModel", "hidden_dims": [32, 32], "activation": "elu",
           "distribution_cfg": {"class_name": "rsl_rl.modules.GaussianDistribution", "init_std": 0.8}}
    cfg = {
        "num_steps_per_env": 4, "save_interval": 100, "obs_groups": {"actor": ["policy"], "critic": ["policy"]},
        "algorithm": {"class_name": "rsl_rl.algorithms.PPO", "num_learning_epochs": 1, "num_mini_batches": 1,
                      "learning_rate": 3e-4, "schedule": "adaptive", "desired_kl": 0.016, "gamma": 0.96,
                      "lam": 0.95, "clip_param": 0.2, "entropy_coef": 0.0},
        "actor": mlp, "critic": {k: v for k, v in mlp.items() if k != "distribution_cfg"},
        "multi_gpu": None, "logger": "tensorboard",
    }
    runner = OnPolicyRunner(venv, cfg, log_dir=str(tmp_path), device="cpu")
    runner.learn(num_learning_iterations=2)
    assert runner.current_learning_iteration >= 1
    for p in runner.alg.actor.parameters():
        assert torch.isfinite(p).all()


def test_vecenv_observations_are_snapshots_and_reset_to_uses_given_poses(env):
    from ugt.sim.vecenv import GraspVecEnv

    # /success: the success rate of the episodes that ended in each window of success_every steps
    env.reset()
    env.pop_episode_stats()
    wins = GraspVecEnv(env, success_every=3)
    logged = [("/success" in wins.step(torch.zeros(W, 24))[3]["log"]) for _ in range(2 * env.max_episode_length)]
    assert logged == [False] * 5 + [True] + [False] * 5 + [True]  # 6-step episodes end in windows 2 and 4
    venv = GraspVecEnv(env)
    before = venv.get_observations()
    kept = before["policy"].clone()
    venv.step(torch.full((W, 24), 0.2))
    # rsl-rl stores the act() observations after the step: they must not have changed underneath it
    assert torch.equal(before["policy"], kept)
    a, n = env.layout["time"]
    assert torch.equal(before["time"], kept[:, a:a + n])
    env.reset_to(torch.tensor([1, 0]))
    assert env.pose_index.tolist() == [1, 0]
    poses = env.scene.object_pose()
    np.testing.assert_allclose(poses[0, 3:], env.objects[0].poses[1, 3:], atol=1e-5)
    with pytest.raises(Exception, match="pose_index"):
        env.reset_to(torch.tensor([2, 0]))  # object 0 has two stored poses


def test_vision_groups_from_the_cameras():
    """Vision setting: the partial cloud's 12-d state and the 36 keypoint distances to it, per world."""
    box = ObjectAsset.box(0.06)
    p = resting_pose(box)
    from ugt.sim.cameras import CameraConfig

    cfg = EnvConfig(episode_length=6, device="cpu", vision=True, cameras=CameraConfig(resolution=48))
    env = GraspEnv([EnvObject(box, _cloud(box), p[None])], [0], cfg)
    env.step(torch.zeros(1, 24))
    state, dist = env.obs_group("vision_object_state"), env.obs_group("vision_distance")
    assert state.shape == (1, 12) and dist.shape == (1, 36)
    n = int(env.obs_group("partial_count")[0])
    assert n > 0
    pts = env.obs_group("partial_cloud")[0, :min(n, 1024)].numpy()
    kps = env.keypoints.numpy()[0]
    ref = np.linalg.norm(kps[:, None] - pts[None], axis=2).min(1)
    np.testing.assert_allclose(dist[0].numpy(), np.clip(ref, -5, 5), atol=2e-5)
    np.testing.assert_allclose(state[0, :3].numpy(), pts.mean(0), atol=1e-4)
    plain = GraspEnv([EnvObject(box, _cloud(box), p[None])], [0], EnvConfig(episode_length=6, device="cpu"))
    with pytest.raises(Exception, match="vision setting"):
        plain.obs_group("vision_distance")


def test_a_step_returns_its_own_tensors_and_resets_to_the_pose_drawn_for_it(env):
    # the step's outputs are fresh tensors (a caller may keep them past the next step), and a world whose episode
    # ends starts from the pose drawn for it that step (episode_reset_kernel), the other world untouched
    env.reset()
    _, r1, d1, ex1 = env.step(torch.full((W, 24), 0.2))
    kept = (r1.clone(), d1.clone(), ex1["guard_flags"].clone(), ex1["time_outs"].clone(),
            float(ex1["log"]["/reward/R_d"]))
    q = env.scene.state_0.joint_q.numpy()
    q[env.scene.finger_coord[1, 0]] = np.nan  # world 1 breaks: the guard cuts its episode
    env.scene.state_0.joint_q.assign(q)
    before = env.pose_index.clone()
    _, r2, d2, ex2 = env.step(torch.full((W, 24), 0.2))
    assert d2.tolist() == [0, 1] and ex2["guard_flags"].tolist() == [0, 1]
    assert torch.equal(r1, kept[0]) and torch.equal(d1, kept[1]) and torch.equal(ex1["guard_flags"], kept[2])
    assert torch.equal(ex1["time_outs"], kept[3]) and float(ex1["log"]["/reward/R_d"]) == kept[4]
    assert env.pose_index[0] == before[0] and env.pose_index[1] == env._next_index[1]
    table = env.objects[env.world_objects[1]].poses
    np.testing.assert_allclose(env.scene.object_pose()[1, :3], table[int(env.pose_index[1]), :3], atol=1e-5)
    assert env.progress_t.tolist() == [2, 0] and env.scene.reset_mask.numpy().tolist() == [0, 1]
    # the reward returned for the cut world is the step's own, not the reset pass's recomputation
    assert torch.equal(r2, env.reward_out_t) and torch.isfinite(r2).all()


def test_capture_step_is_a_launch_choice_that_changes_nothing_on_the_cpu():
    # capture_step replays the step as one CUDA graph on a GPU; on the CPU the same steps run eagerly, and it is
    # a run-only key (a policy trained with it meets the same env)
    from ugt.sim.env import RUN_ONLY_KEYS, env_differences

    box = ObjectAsset.box(0.06)
    obj = EnvObject(box, _cloud(box), resting_pose(box)[None])
    runs = []
    for capture in (False, True):
        e = GraspEnv([obj], [0, 0], EnvConfig(episode_length=3, device="cpu", seed=5, capture_step=capture))
        e.reset()
        out = [e.step(torch.full((2, 24), 0.3))[0].clone() for _ in range(4)]
        assert e._step_graph is None
        runs.append(torch.stack(out))
    assert torch.equal(runs[0], runs[1])
    assert "capture_step" in RUN_ONLY_KEYS
    assert env_differences(EnvConfig().model_dump(mode="json"),
                           EnvConfig(capture_step=True).model_dump(mode="json")) == []


def test_the_graph_body_steps_as_the_eager_step_does(monkeypatch):
    # what capture_step records into its CUDA graph (_advance(in_graph=True), then _reset_ended) run eagerly in
    # place of a replay: the same observations, rewards, dones and counts as the eager step, across a time-out
    # reset and a guard reset. Only the capture itself needs a GPU.
    import warp as wp

    box = ObjectAsset.box(0.06)
    obj = EnvObject(box, _cloud(box), resting_pose(box)[None])
    envs = [GraspEnv([obj], [0, 0], EnvConfig(episode_length=3, device="cpu", seed=7)) for _ in range(2)]
    graph_env = envs[1]
    graph_env._graph_ready = lambda: True
    graph_env._step_graph = "graph"

    def replay(graph):
        assert graph == "graph"
        graph_env._advance(in_graph=True)
        graph_env._reset_ended()

    monkeypatch.setattr(wp, "capture_launch", replay)
    for e in envs:
        e.reset()
    seen = []
    for t in range(5):
        if t == 3:  # world 1 breaks in both
            for e in envs:
                q = e.scene.state_0.joint_q.numpy()
                q[e.scene.finger_coord[1, 0]] = np.nan
                e.scene.state_0.joint_q.assign(q)
        out = [e.step(torch.full((2, 24), 0.3)) for e in envs]
        (o0, r0, d0, x0), (o1, r1, d1, x1) = out
        assert torch.equal(o0, o1) and torch.equal(r0, r1) and torch.equal(d0, d1), t
        assert {k: int(v) for k, v in x0["log"].items() if "reward" not in k} == \
            {k: int(v) for k, v in x1["log"].items() if "reward" not in k}
        seen.append(d0.tolist())
    assert seen == [[0, 0], [0, 0], [1, 1], [0, 1], [0, 0]]  # the time-out at 3 steps, then world 1's guard reset
    assert envs[0].scene.steps == envs[1].scene.steps == 5

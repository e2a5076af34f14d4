"""The grasp scene on the CPU (MuJoCo Warp): sanitiser, scripted grasps, random-action stability, resets.

One module-scoped scene of 2 worlds (a 6 cm box and an r 3 cm x 8 cm cylinder: heterogeneous worlds)
serves every test; the first build compiles Warp kernels (~2 min cold, seconds when cached).
"""

from __future__ import annotations

import numpy as np
import pytest

wp = pytest.importorskip("warp")
pytest.importorskip("newton")

from ugt.sim.env import EnvConfig  # noqa: E402
from ugt.sim.physics import FLAG_NONFINITE, FLAG_SPEED  # noqa: E402
from ugt.sim.scene import ObjectAsset, SceneConfig, build_scene  # noqa: E402
from ugt.sim.scripted_grasp import (GRASPS, ScriptedGrasp, cloud_top, draw_params, narrowest_direction,  # noqa: E402
                                    rotation_error, scripted_scene, scripted_start)

GOAL = np.asarray(EnvConfig().goal)


@pytest.fixture(scope="module")
def scene():
    wp.config.quiet = True
    return scripted_scene()


def test_scripted_grasp_lifts_a_thin_cylinder_lying_on_the_table():
    # The bottle_000 teacher's object lies 2 cm high in every settled pose and its teacher is at 0%: the hand can
    # still lift such an object (tools/low_object_grasp.py found 104 of 675 grasps of this family that do,
    # docs/results/logs/low_object_grasp_cpu.log), so that 0% is the teacher's, not the physics'.
    s45 = np.sin(np.pi / 4)
    scene = build_scene([ObjectAsset.cylinder(0.01, 0.07, id="thin")], [0], SceneConfig(), device="cpu")
    scene.reset_worlds(object_poses=np.array([[0, 0, 0.61, s45, 0, 0, s45]], np.float32))  # axis along y
    top = scene.object_pose()[:, 2] + 0.01
    grasp = [dict(J2=1.5, J1=1.4, THJ4=1.0, THJ3=1.0, THJ1=0.3, THJ0=0.0, dy=0.12, dz=0.01)]
    near, ctl = [], ScriptedGrasp(scene, grasp, top)
    for t in range(200):
        scene.step(ctl.actions(t))
        near.append(float(np.linalg.norm(scene.object_pose()[0, :3] - GOAL)))
    assert not scene.flags.numpy().any()
    assert max(near[-20:]) < 0.05, f"distance to the goal over the last 20 steps up to {max(near[-20:]):.3f} m"


def test_sanitiser_counts_and_neutralises(scene):
    W = scene.num_worlds
    a = np.zeros((W, 24), np.float32)
    a[0, 0] = np.nan
    a[0, 5] = np.inf
    a[0, 7] = -np.inf
    a[0, 10] = 3.0
    a[1, 23] = -1.5
    a[1, 2] = 0.5  # in range: kept, not counted
    scene.apply_actions(a)
    out = scene.actions.numpy()
    assert scene.bad_actions.numpy().tolist() == [4, 1]
    assert np.isfinite(out).all() and np.abs(out).max() <= 1.0
    assert out[0, 0] == 0 and out[0, 5] == 0 and out[0, 7] == 0 and out[0, 10] == 1.0 and out[1, 23] == -1.0
    assert out[1, 2] == pytest.approx(0.5)
    # the wrench reached the palm: world 1 force z = 0.5 * force_scale; finger targets inside the limits
    f = scene.state_0.body_f.numpy()[scene.palm_body.numpy()]
    assert f[1, 2] == pytest.approx(0.5 * scene.cfg.force_scale, rel=1e-5)
    tq = scene.control.joint_target_q.numpy()[scene._target_coord.numpy()]
    assert (tq >= scene.target_lo.numpy() - 1e-6).all() and (tq <= scene.target_hi.numpy() + 1e-6).all()
    scene.apply_actions(np.zeros((W, 24), np.float32))
    assert scene.bad_actions.numpy().tolist() == [0, 0]


def test_rotation_error_matches_scipy_for_small_rotations():
    # the grasp's wrist-torque feedback: the rotation vector from q to q_target, here against scipy's
    from scipy.spatial.transform import Rotation as R

    rng = np.random.default_rng(0)
    q = R.random(50, random_state=1)
    delta = R.from_rotvec(rng.normal(scale=0.05, size=(50, 3)))
    target = (delta * q).as_quat()  # xyzw: target = delta applied in the world frame after q
    got = rotation_error(target, q.as_quat())
    assert np.allclose(got, delta.as_rotvec(), atol=2e-4)  # the small-angle vector part: 2 sin(a/2) ~ a
    assert np.allclose(rotation_error(target, -q.as_quat()), got, atol=1e-12)  # q and -q are one rotation


def test_cloud_top_and_drawn_parameters():
    from scipy.spatial.transform import Rotation as R

    rng = np.random.default_rng(2)
    cloud = rng.normal(size=(300, 3)) * [0.05, 0.02, 0.01]
    pose = np.concatenate([rng.uniform(-0.1, 0.7, (6, 3)), R.random(6, random_state=3).as_quat()], 1)
    ref = [p[2] + R.from_quat(p[3:]).apply(cloud)[:, 2].max() for p in pose]
    assert np.allclose(cloud_top(pose, cloud), ref, atol=1e-12)
    # a 10 x 4 x 2 cm box turned 30 degrees about z: 4 cm across at its narrowest, along 120 degrees
    box = np.random.default_rng(4).uniform(-0.5, 0.5, (4000, 3)) * [0.10, 0.04, 0.02]
    width, angle = narrowest_direction([0, 0, 0.6, 0, 0, np.sin(np.pi / 12), np.cos(np.pi / 12)], box)
    assert width == pytest.approx(0.04, abs=1e-3) and np.degrees(angle) == pytest.approx(120.0, abs=1.0)
    drawn = draw_params(40, np.random.default_rng(0), dict(J2=[0.9, 1.5], dy=[0.06]))
    assert {d["J2"] for d in drawn} == {0.9, 1.5} and {d["dy"] for d in drawn} == {0.06}
    assert all(d["THJ4"] == 1.0 and d["THJ0"] == 0.0 for d in drawn)


def test_scripted_grasp_refuses_parameter_sets_that_do_not_fit(scene):
    with pytest.raises(ValueError, match="1 parameter sets for 2 worlds"):
        ScriptedGrasp(scene, [GRASPS["box"]], [0.7, 0.7])
    with pytest.raises(ValueError, match=r"lack \['dz'\]"):
        ScriptedGrasp(scene, [{k: v for k, v in GRASPS["box"].items() if k != "dz"}, GRASPS["box"]], [0.7, 0.7])


def test_scripted_grasp_lifts_box_and_cylinder(scene):
    params, top = scripted_start(scene)
    near, ctl = [], ScriptedGrasp(scene, params, top)
    for t in range(200):
        scene.step(ctl.actions(t))
        near.append(np.linalg.norm(scene.object_pose()[:, :3] - GOAL, axis=1))
    near = np.array(near)
    assert not scene.flags.numpy().any()
    # within 0.05 m of the goal, and held there for the last 0.33 s (20 control steps)
    assert (near[-20:] < 0.05).all(), f"final distances to the goal {near[-1]}, max over the hold {near[-20:].max(0)}"


def test_episode_batch_reports_what_a_scripted_grasp_did():
    # run_batch (teacher eval and rollout) on the env: the scripted grasp succeeds, touched its box (f_c on
    # for most of the episode), lifted it 0.3 m and holds it at the goal at the end; a policy that holds still
    # does none of it; a grasp that lets go once the box is at the goal succeeds by the sticky flag but does
    # not hold it (as session 21's box teacher, which set the box back on the table).
    import torch
    import trimesh

    from ugt.sim.env import EnvObject, GraspEnv
    from ugt.teachers.rollout import run_batch

    box = ObjectAsset.box(0.06, id="box")
    cloud = trimesh.Trimesh(*box.pieces[0]).sample(1024, seed=0).astype(np.float32)
    pose = np.array([[0, 0, 0.6 + box.half_height, 0, 0, 0, 1]], np.float32)
    env = GraspEnv([EnvObject(box, cloud, pose)], [0, 0, 0])
    env.max_episode_length = 1 << 30  # run_batch ends the episodes itself, as pose_env does
    sc, top = env.scene, None
    env.reset_to([0, 0, 0])
    top = sc.object_pose()[:, 2] + 0.03
    step, ctl = {"t": 0}, ScriptedGrasp(sc, [GRASPS["box"]] * 3, top)

    def scripted(td):  # world 0 grasps, world 1 holds still, world 2 grasps and lets go at step 175
        a = ctl.actions(step["t"])
        a[1] = 0.0
        if step["t"] >= 175:
            a[2, :6], a[2, 6:] = 0.0, ctl.open[2]
        step["t"] += 1
        return torch.from_numpy(a)

    r = run_batch(env, [(slice(0, 3), scripted)], 200)
    assert r["success"].tolist() == [True, False, True] and not r["broken"].any()
    assert r["guard_flags"].tolist() == [0, 0, 0]
    assert r["held"].tolist() == [True, False, False]
    # what rollout keeps: the sticky successes (the paper's), or with keep="held" only the hold
    from ugt.teachers.rollout import kept_worlds

    hit = r["hit"].cpu().numpy()
    assert kept_worlds(r, hit, "success").tolist() == [True, False, True]
    assert kept_worlds(r, hit, "held").tolist() == [True, False, False]
    assert r["hit"][-1].tolist() == [True, False, False] and r["hit"][:175, 2].any()
    assert r["contact_steps"][0] > 100 and r["max_lift"][0] > 0.25 and r["max_lift"][1] < 0.01


def test_a_success_before_a_guard_reset_counts_only_before_guard():
    # world 0 grasps, lifts to the goal, then the hand is shoved sideways out of a narrow workspace (|x| < 0.3 m)
    # and the guard resets it: a failure for `success`, a success for `success_before_guard` (the paper's sticky
    # flag). World 1 holds still: neither.
    import torch
    import trimesh

    from ugt.sim.env import EnvConfig, EnvObject, GraspEnv
    from ugt.teachers.rollout import run_batch

    box = ObjectAsset.box(0.06, id="box")
    cloud = trimesh.Trimesh(*box.pieces[0]).sample(1024, seed=0).astype(np.float32)
    pose = np.array([[0, 0, 0.6 + box.half_height, 0, 0, 0, 1]], np.float32)
    env = GraspEnv([EnvObject(box, cloud, pose)], [0, 0], EnvConfig(scene=SceneConfig(max_dist=0.3)))
    env.max_episode_length = 1 << 30
    sc = env.scene
    env.reset_to([0, 0])
    top = sc.object_pose()[:, 2] + 0.03
    step, ctl = {"t": 0}, ScriptedGrasp(sc, [GRASPS["box"]] * 2, top)

    def scripted(td):
        a = ctl.actions(step["t"])
        a[1] = 0.0  # world 1 holds still
        if step["t"] >= 175:
            a[0, 0] = 1.0  # shove: about 2 m/s sideways, out of |x| < 0.3 m within a few steps
        step["t"] += 1
        return torch.from_numpy(a)

    r = run_batch(env, [(slice(0, 2), scripted)], 200)
    assert r["broken"].tolist() == [True, False] and r["guard_flags"][0] != 0
    assert r["success"].tolist() == [False, False]
    assert r["success_before_guard"].tolist() == [True, False]
    assert r["held"].tolist() == [False, False]


def test_constraint_rows_cover_a_full_contact_buffer(scene):
    # njmax must hold nconmax contacts of the largest condim plus every joint, equality and tendon row: the
    # H100 lease of session 4 overflowed 400 rows once trained teachers pressed on object and table.
    from ugt.sim.scene import constraint_rows_needed

    m, cfg = scene.solver.mjw_model, scene.cfg
    rows = cfg.nconmax * int(m.geom_condim.numpy().max()) + m.njnt + m.neq + m.ntendon  # elliptic: condim rows
    assert cfg.cone == "elliptic" and constraint_rows_needed(m, cfg) == rows <= cfg.njmax
    # a pyramidal cone needs 2 (condim - 1) rows a contact: the default njmax is too small, and a build says so
    pyramidal = cfg.model_copy(update={"cone": "pyramidal"})
    assert constraint_rows_needed(m, pyramidal) > cfg.njmax
    with pytest.warns(UserWarning, match=r"scene.njmax 480 < \d+ constraint rows .*cone=pyramidal; raise scene.njmax"):
        build_scene([ObjectAsset.box(0.06, id="box")], [0], pyramidal, device="cpu")


def test_convex_collision_knobs_reach_mujoco_warp(scene):
    # scene.ccd_iterations / ccd_tolerance (bench_env's variants under a grasping teacher) must reach the solver;
    # unset, MuJoCo's defaults (35, 1e-6) stay
    from pydantic import ValidationError

    opt = scene.solver.mjw_model.opt
    assert int(opt.ccd_iterations) == 35 and abs(float(opt.ccd_tolerance.numpy()[0]) - 1e-6) < 1e-12
    s = build_scene([ObjectAsset.box(0.06, id="box")], [0], SceneConfig(ccd_iterations=12, ccd_tolerance=1e-4,
                                                                        multiccd=False), device="cpu")
    opt = s.solver.mjw_model.opt
    assert int(opt.ccd_iterations) == 12 and abs(float(opt.ccd_tolerance.numpy()[0]) - 1e-4) < 1e-10
    with pytest.raises(ValidationError, match="ccd_iterations"):
        SceneConfig(ccd_iterations=0)


def test_solver_tolerances_reach_mujoco_warp(scene):
    # scene.tolerance / ls_tolerance (bench_env's variants for the GPU's solver loop) must reach the solver;
    # unset, Newton's 1e-6 and 0.01 stay
    from pydantic import ValidationError

    opt = scene.solver.mjw_model.opt
    assert abs(float(opt.tolerance.numpy()[0]) - 1e-6) < 1e-12 and abs(float(opt.ls_tolerance.numpy()[0]) - 0.01) < 1e-9
    s = build_scene([ObjectAsset.box(0.06, id="box")], [0], SceneConfig(tolerance=1e-4, ls_tolerance=0.05),
                    device="cpu")
    opt = s.solver.mjw_model.opt
    assert abs(float(opt.tolerance.numpy()[0]) - 1e-4) < 1e-10 and abs(float(opt.ls_tolerance.numpy()[0]) - 0.05) < 1e-9
    with pytest.raises(ValidationError, match="tolerance"):
        SceneConfig(tolerance=0)


def test_a_capped_solve_is_counted_not_printed(scene):
    # SOLVER_CAP_BITS are MuJoCo Warp's iteration-cap overflow bits; the scene turns their per-world printf off
    # (the env counts those worlds) and keeps every other overflow warning
    import mujoco_warp as mjw

    from ugt.sim.scene import SOLVER_CAP_BITS

    assert SOLVER_CAP_BITS == int(mjw.OverflowType.ITERATIONS | mjw.OverflowType.LS_ITERATIONS)
    warn = int(scene.solver.mjw_model.opt.warn_overflow)
    assert warn & SOLVER_CAP_BITS == 0 and warn & int(mjw.OverflowType.NEFC) != 0


def test_finger_force_scale_scales_every_finger_drives_forcerange(scene):
    # scene.finger_force_scale multiplies the MJCF forcerange that each of the 18 finger drives arrives with in
    # MuJoCo Warp; 1 leaves the MJCF's 0.7-2.4 N m, the default (2 since session 33) doubles it
    from pydantic import ValidationError

    def forcerange(s):
        return s.solver.mjw_model.actuator_forcerange.numpy().reshape(-1, 18, 2)[0]

    box = [ObjectAsset.box(0.06, id="box")]
    base = forcerange(build_scene(box, [0], SceneConfig(finger_force_scale=1.0), device="cpu"))
    assert np.all(base[:, 1] > 0.5) and np.all(base[:, 1] < 2.5) and np.allclose(base[:, 0], -base[:, 1])
    assert SceneConfig().finger_force_scale == 2.0
    np.testing.assert_allclose(forcerange(scene), 2.0 * base, rtol=1e-6)
    scaled = forcerange(build_scene(box, [0], SceneConfig(finger_force_scale=2.5), device="cpu"))
    np.testing.assert_allclose(scaled, 2.5 * base, rtol=1e-6)
    with pytest.raises(ValidationError, match="finger_force_scale"):
        SceneConfig(finger_force_scale=0)


def test_the_jacobian_layout_reaches_mujoco_warp(scene):
    # 34 dofs: MuJoCo Warp's auto picks sparse (above 32); scene.jacobian "dense" (a bench_env variant) must arrive
    from pydantic import ValidationError

    assert scene.solver.mjw_model.nv == 34 and scene.solver.mjw_model.is_sparse
    s = build_scene([ObjectAsset.box(0.06, id="box")], [0], SceneConfig(jacobian="dense"), device="cpu")
    assert not s.solver.mjw_model.is_sparse
    s.step(np.zeros((1, 24), np.float32))
    assert np.isfinite(s.object_pose()).all()
    with pytest.raises(ValidationError, match="jacobian"):
        SceneConfig(jacobian="blocked")


@pytest.mark.parametrize("ground", [True, False])
def test_an_object_off_the_table_lands_on_the_ground(ground):
    # the reference's Isaac Gym scene has a ground plane: an object knocked off the table lands on it and its
    # episode goes on; without one it falls out of the workspace and the guard flags the world
    s = build_scene([ObjectAsset.box(0.06, id="box")], [0], SceneConfig(ground=ground), device="cpu")
    pose = s.initial_object_pose.copy()
    pose[0, :3] = [0.7, 0.0, 0.2]  # beside the table (x in +-0.5), 20 cm up
    s.reset_worlds(np.ones(1, bool), pose)
    flagged = False
    for _ in range(60):  # 1 s: the drop takes 0.2 s
        s.step(np.zeros((1, 24), np.float32))
        flagged |= bool(s.flags.numpy().any())
    if ground:
        assert not flagged and abs(float(s.object_pose()[0, 2]) - 0.03) < 0.005  # resting on its face at z = 0
    else:
        assert flagged


def test_eager_steps_without_the_graph_and_restores_it(scene):
    # bench_env --profile times each launch, so its steps run outside the CUDA graph, which comes back after
    graph, use = scene._graph, scene.use_graph
    scene.use_graph, scene._graph = True, "captured"
    try:
        with scene.eager():
            assert scene.use_graph is False and scene._graph is None
            scene.step()  # eager: a graph would be captured only where use_graph is on
            assert scene._graph is None
        assert scene.use_graph is True and scene._graph == "captured"
    finally:
        scene._graph, scene.use_graph = graph, use


def test_random_actions_stay_finite_or_get_reset(scene):
    scene.reset_worlds()
    rng = np.random.default_rng(0)
    W = scene.num_worlds
    unstable = 0
    for t in range(200):
        scene.step(rng.uniform(-1.0, 1.0, (W, 24)).astype(np.float32))
        flags = scene.flags.numpy()
        if flags.any():
            unstable += int(((flags & (FLAG_NONFINITE | FLAG_SPEED)) != 0).sum())
            scene.reset_worlds(flags != 0)
        assert np.isfinite(scene.body_q()).all()
    # the settings are chosen so that no world blows up (the guard path is tested below); a random wrench may knock
    # the object off the table and out of the workspace (FLAG_FAR), as in bench_env: with the finger force limits
    # doubled (session 33) world 0's box leaves at step 95 here
    assert unstable == 0


def test_guard_flags_and_reset_restores_only_flagged_worlds(scene):
    scene.reset_worlds()
    for _ in range(3):
        scene.step(np.zeros((scene.num_worlds, 24), np.float32))
    before = scene.body_q().copy()
    # poison world 1's object velocity: the guard must flag world 1 only
    qd = scene.state_0.joint_qd.numpy()
    qd[scene._obj_dof.numpy()[1]] = np.nan
    scene.state_0.joint_qd.assign(qd)
    scene.step(np.zeros((scene.num_worlds, 24), np.float32))
    flags = scene.flags.numpy()
    assert flags[1] != 0 and flags[0] == 0
    poses = scene.initial_object_pose.copy()
    poses[1, :3] += [0.05, 0.0, 0.0]
    q0 = scene.state_0.joint_q.numpy().copy()
    scene.reset_worlds(flags != 0, poses)
    assert scene.flags.numpy().tolist() == [0, 0]
    q1 = scene.state_0.joint_q.numpy()
    oc = scene._obj_coord.numpy()
    assert np.allclose(q1[oc[1]:oc[1] + 7], poses[1])
    assert np.array_equal(q1[oc[0]:oc[0] + 7], q0[oc[0]:oc[0] + 7])  # world 0 untouched
    assert np.allclose(scene.object_pose()[1, :3], poses[1, :3], atol=1e-5)  # body_q follows (eval_fk)
    for _ in range(5):
        scene.step(np.zeros((scene.num_worlds, 24), np.float32))
    assert np.isfinite(scene.body_q()).all() and not scene.flags.numpy().any()
    del before


def test_rollout_saves_as_usd(tmp_path):
    """A rollout recorded with Newton's USD viewer opens with usd-core and carries animated body poses."""
    from pxr import Usd, UsdGeom

    from ugt.sim.scene import ObjectAsset, SceneConfig, build_scene, save_rollout_usd

    scene = build_scene([ObjectAsset.box(0.06)], [0], SceneConfig(), device="cpu")
    a = np.zeros((1, 24), np.float32)
    a[0, 2] = -0.3  # palm moves down: its pose must change over the frames
    path = save_rollout_usd(scene, lambda sc, t: sc.step(a), steps=3, path=tmp_path / "rollout.usda")
    stage = Usd.Stage.Open(str(path))
    assert stage is not None and stage.GetEndTimeCode() >= 3
    animated = [p for p in stage.Traverse() if p.IsA(UsdGeom.Xformable)
                and any(op.GetNumTimeSamples() >= 3 for op in UsdGeom.Xformable(p).GetOrderedXformOps())]
    assert len(animated) >= 2  # hand bodies and the object

"""Partial object clouds: kernels against numpy on synthetic images, then Newton's ray tracer on the CPU.

Newton 1.8's ``SensorCamera`` ray-traces on the CPU, so the rendering tests run here too (a 2-world grasp
scene, 96-128 px images: ~1 s per test once the scene's kernels are cached).
Surface tolerance: the renderer returns exact ray hits, so back-projected points are on the surface to
float32 precision; 0.1 mm is asserted (measured: ~1e-5 m).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

wp = pytest.importorskip("warp")

from ugt.kernels import pointcloud as K  # noqa: E402

SURFACE_TOL = 1e-4
NO_HIT = 0xFFFFFFFF


# --------------------------------------------------------------------------------------------- numpy references


def _quat_mat(q):
    x, y, z, w = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def ref_partial_cloud(depth, sidx, owner, poses, intr, lo, hi, P):
    """numpy version of kernels.pointcloud.partial_cloud: (points [W,P,3], count [W])."""
    nv, H, Wd = depth.shape
    V = len(poses)
    W = nv // V
    fx, fy, cx, cy = intr
    pts, cnt = np.zeros((W, P, 3)), np.zeros(W, np.int64)
    for w in range(W):
        kept = []
        for c in range(V):
            v = w * V + c
            R, t = _quat_mat(poses[c][3:]), poses[c][:3]
            for y in range(H):
                for x in range(Wd):
                    s, z = int(sidx[v, y, x]), float(depth[v, y, x])
                    if s >= len(owner) or z <= 0 or owner[s] != w:
                        continue
                    p = R @ np.array([(x + 0.5 - cx) / fx * z, -(y + 0.5 - cy) / fy * z, -z]) + t
                    if np.all(p > lo) and np.all(p < hi):
                        kept.append(p)
        n = len(kept)
        cnt[w] = n
        if n >= P:
            pts[w] = [kept[(k * n) // P] for k in range(P)]
        elif n > 0:
            pts[w] = [kept[k % n] for k in range(P)]
    return pts, cnt


def ref_state(points, count):
    W, P, _ = points.shape
    out, var = np.zeros((W, 12)), np.zeros((W, 3))
    for w in range(W):
        m = min(int(count[w]), P)
        if m == 0:
            continue
        p = points[w, :m].astype(np.float64)
        c = p.mean(0)
        lam, Q = np.linalg.eigh((p - c).T @ (p - c) / m)
        order = np.argsort(lam)[::-1]
        e = [Q[:, order[0]], Q[:, order[1]]]
        e = [a if a[np.argmax(np.abs(a))] > 0 else -a for a in e]
        out[w] = np.concatenate([c, e[0], e[1], np.cross(e[0], e[1])])
        var[w] = lam[order]
    return out, var


# --------------------------------------------------------------------------------------------- kernels (synthetic)


def test_partial_cloud_matches_numpy():
    rng = np.random.default_rng(0)
    W, V, H, Wd, P = 4, 2, 6, 8, 9
    poses = np.zeros((V, 7))
    for c in range(V):
        q = rng.normal(size=4)
        poses[c] = np.concatenate([0.3 * rng.normal(size=3), q / np.linalg.norm(q)])
    intr = (7.0, 6.5, 4.2, 2.9)
    owner = np.array([-1, 0, 1, 1, 2, -1], np.int32)  # shapes 1: world 0, 2-3: world 1, 4: world 2
    sidx = rng.choice([0, 1, 2, 3, 4, 5, NO_HIT, 0xFFFFFFF5], size=(W * V, H, Wd)).astype(np.uint32)
    sidx[0:V] = 0
    sidx[0, 1, 2:6] = 1
    sidx[1, 4, 3:5] = 1  # world 0: few pixels (< P: cyclic fill)
    sidx[3 * V:] = 1  # world 3 owns no shape: empty
    depth = rng.uniform(0.2, 2.0, size=sidx.shape).astype(np.float32)
    depth[rng.random(sidx.shape) < 0.1] = 0.0
    lo, hi = np.array([-5.0, -5.0, -1.0]), np.array([5.0, 5.0, 5.0])  # crops some
    pts = wp.zeros((W, P), dtype=wp.vec3)
    cnt = wp.zeros(W, dtype=wp.int32)
    # two batches of 2 worlds (world_offset) like PartialCloudSensor with max_worlds_per_render=2
    for w0 in (0, 2):
        K.partial_cloud(wp.array(depth[w0 * V:(w0 + 2) * V]), wp.array(sidx[w0 * V:(w0 + 2) * V], dtype=wp.uint32),
                        wp.array(owner), wp.array(poses.astype(np.float32), dtype=wp.transformf), intr, lo, hi,
                        pts, cnt, world_offset=w0)
    ref_p, ref_n = ref_partial_cloud(depth, sidx, owner, poses, intr, lo, hi, P)
    assert 0 < ref_n[0] < P and ref_n[1] > P and ref_n[2] > P and ref_n[3] == 0
    np.testing.assert_array_equal(cnt.numpy(), ref_n)
    np.testing.assert_allclose(pts.numpy(), ref_p, atol=2e-5)
    assert np.all(pts.numpy()[3] == K.EMPTY_FILL)


def test_cloud_state_matches_eigh():
    rng = np.random.default_rng(1)
    W, P = 6, 256
    pts = np.zeros((W, P, 3), np.float32)
    count = np.array([P, 5000, 40, 3, 0, P], np.int32)  # full, more than P, cyclic, tiny, empty, full
    for w in range(W):
        q = rng.normal(size=4)
        R = _quat_mat(q / np.linalg.norm(q))
        local = rng.normal(size=(P, 3)) * [0.05, 0.02, 0.005]  # distinct variances
        pts[w] = local @ R.T + [0.1, -0.2, 0.75]
    m = np.minimum(count, P)
    for w in range(W):  # cyclic fill as the sensor writes it
        if 0 < m[w] < P:
            pts[w] = pts[w, np.arange(P) % m[w]]
    pts[4] = 0.0
    st, var = K.cloud_state(wp.array(pts, dtype=wp.vec3), wp.array(count))
    ref, ref_var = ref_state(pts, count)
    st = st.numpy()
    np.testing.assert_allclose(st[:, :3], ref[:, :3], atol=1e-6)
    np.testing.assert_allclose(var.numpy(), ref_var, rtol=1e-3, atol=1e-9)
    for w in range(W):
        if m[w] >= 3:  # axes are defined for non-degenerate clouds
            np.testing.assert_allclose(st[w, 3:], ref[w, 3:], atol=2e-4)
            A = st[w, 3:].reshape(3, 3)
            np.testing.assert_allclose(A @ A.T, np.eye(3), atol=1e-5)
            assert np.linalg.det(A) > 0.999
    assert np.all(st[4] == 0.0)


def test_intrinsics_match_newton_rays():
    sensors = pytest.importorskip("newton.sensors")
    from ugt.sim.cameras import CameraConfig, intrinsics

    cfg = CameraConfig(resolution=16)
    fx, fy, cx, cy = intrinsics(cfg)
    rays = sensors.SensorCamera.compute_camera_rays_pinhole(16, 16, camera_fov=math.radians(cfg.fov_deg),
                                                            device="cpu").numpy()[:, :, 0, 1]
    y, x = np.mgrid[0:16, 0:16]
    d = np.stack([(x + 0.5 - cx) / fx, -(y + 0.5 - cy) / fy, -np.ones_like(x, float)], -1)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    np.testing.assert_allclose(rays, d, atol=1e-6)


def test_camera_poses_look_at_target():
    from ugt.sim.cameras import CameraConfig, camera_transforms

    cfg = CameraConfig()
    T = camera_transforms(cfg, 0.6)
    assert T.shape == (5, 7)
    target = np.array([0.0, 0.0, 0.75])
    np.testing.assert_allclose(T[0, :3], [0, 0, 1.15], atol=1e-6)
    for pose in T:
        fwd = -_quat_mat(pose[3:])[:, 2]  # the camera looks along its local -Z
        to_t = (target - pose[:3]) / np.linalg.norm(target - pose[:3])
        np.testing.assert_allclose(fwd, to_t, atol=1e-6)


# --------------------------------------------------------------------------------------------- rendering (CPU)

newton = pytest.importorskip("newton")
from ugt.sim.cameras import CameraConfig, PartialCloudSensor, intrinsics  # noqa: E402
from ugt.sim.scene import ObjectAsset, SceneConfig, build_scene  # noqa: E402

BOX = (0.06, 0.06, 0.06)


@pytest.fixture(scope="module")
def scene():
    wp.config.quiet = True
    objs = [ObjectAsset.box(BOX, id="box"), ObjectAsset.cylinder(0.03, 0.08, id="cylinder")]
    sc = build_scene(objs, [0, 1], SceneConfig(), device="cpu")
    _BASE[id(sc)] = sc.state_0.body_q.numpy().copy()  # start poses: every _pose call starts from these
    return sc


_BASE: dict[int, np.ndarray] = {}


def _pose(scene, obj=None, hand_offset=(0.0, 0.0, 0.0)):
    """From the start poses: write object poses {world: (pos, quat xyzw)}, shift every hand body."""
    bq = _BASE[id(scene)].copy()
    nb = scene.bodies_per_world
    for w in range(scene.num_worlds):
        bq[w * nb: w * nb + nb - 1, :3] += np.asarray(hand_offset)
    for w, (p, q) in (obj or {}).items():
        bq[scene.obj_body.numpy()[w]] = np.concatenate([p, q])
    scene.state_0.body_q.assign(bq)


@pytest.fixture
def restore(scene):
    saved = scene.state_0.body_q.numpy().copy()
    yield
    scene.state_0.body_q.assign(saved)


AWAY = (3.0, 0.0, 0.0)  # hand moved far out of the table region (still rendered, occludes nothing)


def _box_sdf(p, pos, quat, half):
    q = (p - pos) @ _quat_mat(quat)  # into the box frame
    d = np.abs(q) - half
    return np.linalg.norm(np.maximum(d, 0.0), axis=1) + np.minimum(d.max(1), 0.0)


def _cyl_sdf(p, pos, quat, r, h):
    q = (p - pos) @ _quat_mat(quat)
    d = np.stack([np.linalg.norm(q[:, :2], axis=1) - r, np.abs(q[:, 2]) - h / 2], 1)
    return np.linalg.norm(np.maximum(d, 0.0), axis=1) + np.minimum(d.max(1), 0.0)


def _seen(sensor, pts, w, obj_shapes):
    """Per point: True if some camera's pixel through it shows this world's object at that depth."""
    depth, sidx = sensor.images()
    fx, fy, cx, cy = intrinsics(sensor.cfg)
    n = sensor.cfg.resolution
    ok = np.zeros(len(pts), bool)
    for c, pose in enumerate(sensor.poses):
        pc = (pts - pose[:3]) @ _quat_mat(pose[3:])
        z = -pc[:, 2]
        x = np.round(fx * pc[:, 0] / z + cx - 0.5).astype(int)
        y = np.round(-fy * pc[:, 1] / z + cy - 0.5).astype(int)
        inside = (z > 0) & (x >= 0) & (x < n) & (y >= 0) & (y < n)
        xi, yi = np.clip(x, 0, n - 1), np.clip(y, 0, n - 1)
        hit = np.isin(sidx[w, c, yi, xi], obj_shapes) & (np.abs(depth[w, c, yi, xi] - z) < SURFACE_TOL)
        ok |= inside & hit
    return ok


def _obj_shapes(sensor, w):
    return np.nonzero(sensor.shape_owner.numpy() == w)[0]


def test_points_on_surface_and_visible(scene, restore):
    qb = np.array([np.sin(0.3), 0.0, 0.0, np.cos(0.3)])  # box tilted 0.6 rad about x, lifted off the table
    qc = np.array([0.0, np.sin(0.4), 0.0, np.cos(0.4)])
    poses = {0: (np.array([0.05, -0.03, 0.70]), qb), 1: (np.array([-0.04, 0.02, 0.68]), qc)}
    _pose(scene, poses, AWAY)
    sensor = PartialCloudSensor(scene, CameraConfig(resolution=128))
    sensor.update()
    count = sensor.count.numpy()
    pts = sensor.points.numpy()
    assert tuple(sensor.points.shape) == (2, 1024, 3) and count.dtype == np.int32
    assert np.all(count > 300), count
    m = np.minimum(count, 1024)
    d0 = np.abs(_box_sdf(pts[0, :m[0]], *poses[0], np.array(BOX) / 2))
    d1 = np.abs(_cyl_sdf(pts[1, :m[1]], *poses[1], 0.03, 0.08))
    assert d0.max() < SURFACE_TOL, d0.max()
    # the cylinder is a 24-sided prism: up to r (1 - cos(pi/24)) = 0.26 mm inside the true circle
    assert d1.max() < 0.03 * (1 - np.cos(np.pi / 24)) + SURFACE_TOL, d1.max()
    for w in range(2):
        assert _seen(sensor, pts[w, :m[w]], w, _obj_shapes(sensor, w)).all()
        lo, hi = np.array(sensor.cfg.crop_lo), np.array(sensor.cfg.crop_hi)
        assert np.all((pts[w, :m[w]] > lo) & (pts[w, :m[w]] < hi))
    # the count is every object pixel of that world inside the crop (nothing else is kept)
    depth, sidx = sensor.images()
    for w in range(2):
        assert count[w] <= np.isin(sidx[w], _obj_shapes(sensor, w)).sum()


def test_top_camera_sees_top_face_only(scene, restore):
    _pose(scene, {0: (np.array([0.0, 0.0, 0.6 + BOX[2] / 2]), np.array([0, 0, 0, 1.0]))}, AWAY)
    sensor = PartialCloudSensor(scene, CameraConfig(eyes=((0.0, 0.0, 0.55),), resolution=128))
    sensor.update()
    n = int(sensor.count.numpy()[0])
    assert n > 40  # the 6 cm face is ~8 px across at 128 px, 0.49 m
    z = sensor.points.numpy()[0, :min(n, 1024), 2]
    np.testing.assert_allclose(z, 0.6 + BOX[2], atol=SURFACE_TOL)


def test_hand_occludes_object(scene, restore):
    pose = {0: (np.array([0.0, 0.0, 0.6 + BOX[2] / 2]), np.array([0, 0, 0, 1.0]))}
    sensor = PartialCloudSensor(scene, CameraConfig(eyes=((0.0, 0.0, 0.55),), resolution=96))
    _pose(scene, pose, AWAY)
    sensor.update()
    n_free = int(sensor.count.numpy()[0])
    free_pts = sensor.points.numpy()[0, :min(n_free, 1024)].copy()
    _, s_free = sensor.images()
    # the palm right above the box, 10 cm over its top face (start pose is palm at y = 0.08, z = 0.8)
    _pose(scene, pose, (0.0, -0.08, 0.0))
    sensor.update()
    n_occ = int(sensor.count.numpy()[0])
    occ_pts = sensor.points.numpy()[0, :min(n_occ, 1024)]
    _, s_occ = sensor.images()
    obj = _obj_shapes(sensor, 0)
    hand = np.nonzero(scene.model.shape_body.numpy()[:scene.model.shape_count // 2] <
                      scene.obj_body.numpy()[0])[0]
    hand = hand[scene.model.shape_body.numpy()[hand] >= 0]
    covered = np.isin(s_free[0, 0], obj) & np.isin(s_occ[0, 0], hand)
    assert covered.sum() > 0.5 * n_free  # the palm hides most of the top face
    assert n_occ == n_free - covered.sum()
    # what remains is a subset of the unoccluded cloud (same pixels, same points)
    dmin = np.min(np.linalg.norm(occ_pts[:, None] - free_pts[None], axis=-1), axis=1) if n_occ else np.zeros(0)
    assert np.all(dmin < 1e-6)


def test_hidden_object_gives_empty_cloud(scene, restore):
    # world 0's box inside the table (hidden from every camera); world 1 is untouched
    _pose(scene, {0: (np.array([0.0, 0.0, 0.3]), np.array([0, 0, 0, 1.0]))}, AWAY)
    sensor = PartialCloudSensor(scene, CameraConfig(resolution=64, max_worlds_per_render=1))
    sensor.update()
    count = sensor.count.numpy()
    assert count[0] == 0 and count[1] > 0
    assert np.all(sensor.points.numpy()[0] == K.EMPTY_FILL)
    assert np.all(sensor.vision_state.numpy()[0] == K.EMPTY_FILL)
    st = sensor.vision_state.numpy()[1]
    A = st[3:].reshape(3, 3)
    np.testing.assert_allclose(A @ A.T, np.eye(3), atol=1e-5)

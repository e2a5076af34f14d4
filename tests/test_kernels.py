"""Warp kernels (ugt.kernels) against independent numpy/scipy references, on the CPU, tiny sizes.

The references use scipy's Rotation (also x, y, z, w quaternions) and float64 brute force, never the
kernel code. Tolerances: 1e-5 absolute on float32 outputs of order 1 (positions, distances, rewards);
exact equality for flags and thresholds.
"""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
import warp as wp
from scipy.spatial.transform import Rotation

from ugt.kernels import distance as kd
from ugt.kernels import keypoints as kk
from ugt.kernels import observations as ko
from ugt.kernels import rewards as kr

DEV = os.environ.get("UGT_TEST_DEVICE", "cpu")  # "cuda:0" runs the same checks on a GPU
ATOL = 1e-5
N_HAND = 24  # bodies per hand; the object is body N_HAND of each world
N_BODY = N_HAND + 1
N_COORD = 7 + 22 + 7  # hand free joint, fingers, object free joint
N_DOF = 6 + 22 + 6


@pytest.fixture(scope="module", autouse=True)
def _warp():
    wp.init()
    wp.config.quiet = True


def random_poses(rng, n, spread=0.5):
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    p = rng.uniform(-spread, spread, size=(n, 3))
    return np.concatenate([p, q], 1).astype(np.float32)


def world_points(pose, pts):
    """pose [7] (p, q xyzw) applied to body-frame points [..., 3], float64."""
    return Rotation.from_quat(pose[3:].astype(np.float64)).apply(pts.reshape(-1, 3).astype(np.float64)).reshape(
        pts.shape
    ) + pose[:3].astype(np.float64)


def wa(x, dtype):
    return wp.array(x, dtype=dtype, device=DEV)


# ---------------------------------------------------------------- keypoints


def test_keypoints_match_numpy():
    rng = np.random.default_rng(0)
    n_w, n_k = 3, 36
    body_q = random_poses(rng, n_w * N_BODY)
    kp_body = rng.integers(0, N_HAND, size=n_k).astype(np.int32)
    kp_off = rng.uniform(-0.03, 0.03, size=(n_k, 3)).astype(np.float32)
    start = (np.arange(n_w) * N_BODY).astype(np.int32)
    out = kk.compute_keypoints(
        wa(body_q, wp.transform), wa(kp_body, wp.int32), wa(kp_off, wp.vec3), wa(start, wp.int32)
    )
    assert out.shape == (n_w, n_k)
    got = out.numpy()
    for w in range(n_w):
        for k in range(n_k):
            ref = world_points(body_q[start[w] + kp_body[k]], kp_off[k])
            np.testing.assert_allclose(got[w, k], ref, atol=ATOL)


# ---------------------------------------------------------------- distance


def nearest_ref(kp, cloud_world):
    """kp [K, 3], cloud [P, 3] -> [K] float64."""
    d = kp[:, None, :].astype(np.float64) - cloud_world[None, :, :].astype(np.float64)
    return np.sqrt((d**2).sum(-1)).min(1)


@pytest.mark.parametrize("variant", ["simple", "blocked"])
@pytest.mark.parametrize("n_k", [36, 10])  # 10: the blocked layout's last group is partly empty
def test_object_distance_match_numpy(variant, n_k):
    rng = np.random.default_rng(1)
    n_w, n_p, n_obj = 5, 64, 3
    clouds = (rng.normal(size=(n_obj, n_p, 3)) * 0.05).astype(np.float32)
    body_q = random_poses(rng, n_w * N_BODY, spread=0.2)
    object_body = (np.arange(n_w) * N_BODY + N_HAND).astype(np.int32)
    world_object = rng.integers(0, n_obj, size=n_w).astype(np.int32)
    kp = rng.uniform(-0.3, 0.3, size=(n_w, n_k, 3)).astype(np.float32)
    dist, mean = kd.object_distance(
        wa(kp, wp.vec3), wa(clouds, wp.vec3), wa(world_object, wp.int32), wa(body_q, wp.transform),
        wa(object_body, wp.int32), variant=variant,
    )  # fmt: skip
    ref = np.stack(
        [nearest_ref(kp[w], world_points(body_q[object_body[w]], clouds[world_object[w]])) for w in range(n_w)]
    )
    np.testing.assert_allclose(dist.numpy(), ref, atol=ATOL)
    np.testing.assert_allclose(mean.numpy(), ref.mean(1), atol=ATOL)


def test_object_distance_point_on_cloud_is_zero():
    # A keypoint placed exactly on a (transformed) cloud point must read ~0, not a neighbour's distance.
    rng = np.random.default_rng(2)
    clouds = (rng.normal(size=(1, 32, 3)) * 0.05).astype(np.float32)
    pose = random_poses(rng, 1, spread=0.3)
    kp = world_points(pose[0], clouds[0, :4]).astype(np.float32)[None]
    dist, _ = kd.object_distance(
        wa(kp, wp.vec3), wa(clouds, wp.vec3), wa(np.zeros(1, np.int32), wp.int32), wa(pose, wp.transform),
        wa(np.zeros(1, np.int32), wp.int32), with_mean=False,
    )  # fmt: skip
    assert np.abs(dist.numpy()).max() < 1e-5


@pytest.mark.parametrize("variant", ["simple", "blocked"])
def test_partial_distance_valid_counts_and_empty(variant):
    rng = np.random.default_rng(3)
    n_w, n_k, n_p = 4, 36, 50
    n_valid = np.array([0, 1, 37, 77], np.int32)  # 77 > P: clamped to P
    clouds = rng.uniform(-0.2, 0.2, size=(n_w, n_p, 3)).astype(np.float32)
    for w in range(n_w):
        clouds[w, max(0, min(n_valid[w], n_p)) :] = np.nan  # never to be read
    kp = rng.uniform(-0.3, 0.3, size=(n_w, n_k, 3)).astype(np.float32)
    dist, mean = kd.partial_distance(wa(kp, wp.vec3), wa(clouds, wp.vec3), wa(n_valid, wp.int32), variant=variant)
    got = dist.numpy()
    assert np.isfinite(got).all() and np.isfinite(mean.numpy()).all()
    np.testing.assert_array_equal(got[0], np.full(n_k, kd.EMPTY_DISTANCE, np.float32))
    for w in range(1, n_w):
        ref = nearest_ref(kp[w], clouds[w, : min(n_valid[w], n_p)])
        np.testing.assert_allclose(got[w], ref, atol=ATOL)
    np.testing.assert_allclose(mean.numpy(), got.mean(1), atol=ATOL)
    d2, _ = kd.partial_distance(
        wa(kp, wp.vec3), wa(clouds, wp.vec3), wa(n_valid, wp.int32), empty_value=3.5, variant=variant
    )
    np.testing.assert_array_equal(d2.numpy()[0], np.full(n_k, 3.5, np.float32))


def test_distance_rejects_bad_variant():
    kp = wp.zeros((1, 4), dtype=wp.vec3, device=DEV)
    with pytest.raises(ValueError, match="variant"):
        kd.partial_distance(kp, wp.zeros((1, 4), dtype=wp.vec3, device=DEV), wp.zeros(1, dtype=wp.int32, device=DEV),
                            variant="tiled")  # fmt: skip


# ---------------------------------------------------------------- rewards


def reward_ref(p: kr.RewardParams, mean_dist, q, q_open, a_z, x_obj, goal, lift):
    r_d = -p.w_d * mean_dist
    # The kernel compares float32 values: a mean of float32(0.06) is not below a threshold of 0.06.
    f_c = (mean_dist.astype(np.float32) < np.float32(p.contact_threshold)).astype(np.float64)
    r_o = -p.w_o * np.linalg.norm(q - q_open, axis=1)
    lifted = np.ones(len(lift), bool) if p.lift_gate is None else lift.astype(np.float32) > np.float32(p.lift_gate)
    capped = np.zeros(len(lift), bool) if p.lift_cap is None else lift.astype(np.float32) >= np.float32(p.lift_cap)
    r_l = np.where(capped, 2.0 * p.w_l, p.w_l * (1.0 + a_z) * lifted)
    gd = np.linalg.norm(x_obj - goal, axis=1)
    r_g = p.goal_offset - p.w_g * gd
    r_s = p.w_s * (gd < p.success_threshold)
    total = r_d + (1 - f_c) * r_o + f_c * (r_l + r_g + r_s)
    return total, np.stack([r_d, f_c, r_o, r_l, r_g, r_s], 1), gd < p.success_threshold


def reward_setup(rng, mean_dist, obj_offset, lift=None):
    """Worlds whose mean distance and object-goal offset are given (and object lift: default 5 cm, above the
    gate); everything else random."""
    n_w = len(mean_dist)
    joint_q = rng.uniform(-1, 1, size=n_w * N_COORD).astype(np.float32)
    q_start = (np.arange(n_w) * N_COORD + 7).astype(np.int32)
    q_off = rng.permutation(22).astype(np.int32)  # any coordinate map must work, not only 0..21
    actions = rng.uniform(-1, 1, size=(n_w, 24)).astype(np.float32)
    body_q = random_poses(rng, n_w * N_BODY)
    object_body = (np.arange(n_w) * N_BODY + N_HAND).astype(np.int32)
    goal = np.tile(np.array([0.0, 0.0, 0.9], np.float32), (n_w, 1))
    body_q[object_body, :3] = goal + np.asarray(obj_offset, np.float32)
    q = joint_q[q_start[:, None] + q_off[None, :]].astype(np.float64)
    return dict(
        mean_dist=np.asarray(mean_dist, np.float32), joint_q=joint_q, q_start=q_start, q_off=q_off,
        actions=actions, body_q=body_q, object_body=object_body, goal=goal, q=q,
        lift=np.full(n_w, 0.05, np.float32) if lift is None else np.asarray(lift, np.float32),
    )  # fmt: skip


def run_reward(params, s, success, lift_index=2, reward=None, terms=None, world_mask=None):
    reward, terms = kr.compute_rewards(
        params, wa(s["mean_dist"], wp.float32), wa(s["joint_q"], wp.float32), wa(s["q_start"], wp.int32),
        wa(s["q_off"], wp.int32), wa(np.array(kr.Q_OPEN, np.float32), wp.float32), wa(s["actions"], wp.float32),
        wa(s["body_q"], wp.transform), wa(s["object_body"], wp.int32), wa(s["goal"], wp.vec3), success,
        wa(s["lift"], wp.float32), reward=reward, terms=terms, lift_index=lift_index, world_mask=world_mask,
    )  # fmt: skip
    return reward.numpy(), terms.numpy()


@pytest.mark.parametrize("params", [
    kr.RewardParams(), kr.RewardParams(goal_offset=0.0, lift_gate=None, lift_cap=None),  # authors' code, paper's form
    kr.RewardParams(w_d=0.5, w_o=0.3, w_l=0.2, w_g=1.5, goal_offset=0.4, w_s=4.0, contact_threshold=0.1,
                    success_threshold=0.02, lift_gate=0.03)])
def test_reward_matches_numpy_with_threshold_edges(params):
    rng = np.random.default_rng(4)
    c, g = params.contact_threshold, params.success_threshold
    h = 0.01 if params.lift_gate is None else params.lift_gate
    # mean distance just below / exactly at / just above the contact threshold (strict <), and far;
    # object 1e-4 inside / exactly at (float32) / 1e-4 outside the success radius, and far;
    # lift just above / exactly at / below the gate (strict >), at rest (-2 mm) and high.
    mean_dist = [c - 1e-4, c, c + 1e-4, 0.3, c - 1e-4, c - 1e-4]
    offsets = [[0, 0, g - 1e-4], [g - 1e-4, 0, 0], [0, g - 1e-4, 0], [0, 0, 0], [0, 0, g + 1e-4], [0.3, 0.1, 0]]
    lift = [h + 1e-4, h, h - 1e-4, -0.002, 0.3, h + 1e-4]
    s = reward_setup(rng, mean_dist, offsets, lift)
    success = wa(np.zeros(len(mean_dist), np.int32), wp.int32)
    got, terms = run_reward(params, s, success)
    x_obj = s["body_q"][s["object_body"], :3].astype(np.float64)
    ref, ref_terms, ref_succ = reward_ref(
        params, s["mean_dist"].astype(np.float64), s["q"], np.array(kr.Q_OPEN), s["actions"][:, 2].astype(np.float64),
        x_obj, s["goal"].astype(np.float64), s["lift"],
    )  # fmt: skip
    np.testing.assert_allclose(terms, ref_terms, atol=ATOL)
    lifted = terms[:, 3] != 0  # a_z is uniform in (-1, 1): 1 + a_z is never 0
    np.testing.assert_array_equal(lifted, [True] * 6 if params.lift_gate is None else [1, 0, 0, 0, 1, 1])
    np.testing.assert_allclose(got, ref, atol=ATOL)
    np.testing.assert_array_equal(terms[:, 1], [1, 0, 0, 0, 1, 1])  # f_c, strict at the threshold
    np.testing.assert_array_equal(success.numpy(), [1, 1, 1, 1, 0, 0])
    np.testing.assert_array_equal(terms[:, 5] > 0, success.numpy() == 1)


def test_contact_pays_with_the_goal_offset():
    # Object on the table (0.3 m below the goal), open hand, no lift action: touching it (mean distance 5 cm)
    # must beat hovering 7 cm away with the authors' goal offset, and loses under the paper's written R_g:
    # the trap that kept the session-3 teachers from ever touching their objects.
    rng = np.random.default_rng(6)
    s = reward_setup(rng, [0.05, 0.07], [[0, 0, -0.3], [0, 0, -0.3]], lift=[-0.002, -0.002])
    s["joint_q"][(s["q_start"][:, None] + s["q_off"][None, :]).ravel()] = np.tile(np.float32(kr.Q_OPEN), 2)
    s["actions"][:, 2] = 0.0
    touch, hover = run_reward(kr.RewardParams(), s, wa(np.zeros(2, np.int32), wp.int32))[0]
    assert touch > hover
    touch, hover = run_reward(kr.RewardParams(goal_offset=0.0), s, wa(np.zeros(2, np.int32), wp.int32))[0]
    assert touch < hover


def test_pressing_down_pays_nothing_with_the_lift_gate():
    # Two grasps of an object on the table: one pushes down (a_z = -1), one pulls up (a_z = +1) without the
    # object rising. Gated (the authors' code), both earn the same: R_l pays for lift, not for the action.
    # Ungated (the paper's form), pushing up pays 0.2 a step more whatever the object does.
    rng = np.random.default_rng(7)
    s = reward_setup(rng, [0.04, 0.04, 0.04], [[0, 0, -0.3]] * 3, lift=[-0.002, -0.002, 0.02])
    s["actions"][:, 2] = [-1.0, 1.0, 1.0]
    s["joint_q"][:] = 0.0
    gated, _ = run_reward(kr.RewardParams(), s, wa(np.zeros(3, np.int32), wp.int32))
    assert gated[0] == pytest.approx(gated[1], abs=1e-6)
    assert gated[2] == pytest.approx(gated[1] + 0.2, abs=1e-5)  # 2 cm up: R_l pays w_l * (1 + 1)
    ungated, _ = run_reward(kr.RewardParams(lift_gate=None), s, wa(np.zeros(3, np.int32), wp.int32))
    assert ungated[1] == pytest.approx(ungated[0] + 0.2, abs=1e-5)
    with pytest.raises(ValueError, match="lift_gate"):
        kr.RewardParams(lift_gate=-0.01)
    with pytest.raises(ValueError, match="lift has shape"):
        run_reward(kr.RewardParams(), {**s, "lift": np.zeros(2, np.float32)}, wa(np.zeros(3, np.int32), wp.int32))


def test_lift_reward_is_constant_from_the_cap():
    # Just below the cap R_l follows a_z; at it and above, it is 2 w_l whatever a_z (no pay for pushing on up).
    rng = np.random.default_rng(8)
    cap = np.float32(0.2)
    lift = [np.nextafter(cap, np.float32(0)), cap, np.float32(0.5), np.float32(0.5)]
    s = reward_setup(rng, [0.04] * 4, [[0, 0, 0.3]] * 4, lift=lift)
    s["actions"][:, 2] = [1.0, -1.0, -1.0, 1.0]
    _, terms = run_reward(kr.RewardParams(), s, wa(np.zeros(4, np.int32), wp.int32))
    np.testing.assert_allclose(terms[:, 3], [0.2, 0.2, 0.2, 0.2], atol=1e-6)
    s["actions"][:, 2] = -0.5
    _, terms = run_reward(kr.RewardParams(), s, wa(np.zeros(4, np.int32), wp.int32))
    np.testing.assert_allclose(terms[:, 3], [0.05, 0.2, 0.2, 0.2], atol=1e-6)
    _, terms = run_reward(kr.RewardParams(lift_cap=None), s, wa(np.zeros(4, np.int32), wp.int32))
    np.testing.assert_allclose(terms[:, 3], [0.05] * 4, atol=1e-6)
    for bad in (0.01, 0.0, -1.0):
        with pytest.raises(ValueError, match="lift_cap must be above lift_gate"):
            kr.RewardParams(lift_cap=bad)


@pytest.mark.parametrize("n_p", [300, 5])  # not a multiple of LIFT_SPLIT; fewer points than its threads
def test_object_lift_matches_numpy(n_p):
    rng = np.random.default_rng(8)
    n_w, n_obj = 5, 2
    clouds = rng.uniform(-0.06, 0.06, size=(n_obj, n_p, 3)).astype(np.float32)
    world_object = np.array([0, 1, 1, 0, 1], np.int32)
    body_q = random_poses(rng, n_w * N_BODY)
    object_body = (np.arange(n_w) * N_BODY + N_HAND).astype(np.int32)
    lift = kr.object_lift(wa(clouds, wp.vec3), wa(world_object, wp.int32), wa(body_q, wp.transform),
                          wa(object_body, wp.int32), 0.6).numpy()
    ref = [world_points(body_q[object_body[w]], clouds[world_object[w]])[:, 2].min() - 0.6 for w in range(n_w)]
    np.testing.assert_allclose(lift, ref, atol=ATOL)
    # masked: only world 2 is rewritten
    out = wa(np.full(n_w, 7.0, np.float32), wp.float32)
    mask = wa(np.array([0, 0, 1, 0, 0], np.int32), wp.int32)
    kr.object_lift(wa(clouds, wp.vec3), wa(world_object, wp.int32), wa(body_q, wp.transform),
                   wa(object_body, wp.int32), 0.6, lift=out, world_mask=mask)
    np.testing.assert_allclose(out.numpy(), [7.0, 7.0, ref[2], 7.0, 7.0], atol=ATOL)


def test_success_is_sticky_and_lift_index_is_an_argument():
    rng = np.random.default_rng(5)
    p = kr.RewardParams()
    s = reward_setup(rng, [0.01, 0.01, 0.01], [[0, 0, 0.01], [0, 0, 0.2], [0, 0, 0.2]])
    success = wa(np.array([0, 0, 1], np.int32), wp.int32)  # world 2 succeeded earlier in the episode
    run_reward(p, s, success)
    np.testing.assert_array_equal(success.numpy(), [1, 0, 1])
    s["body_q"][s["object_body"][0], 2] += 0.5  # world 0 drops the object: the flag stays
    _, terms = run_reward(p, s, success, lift_index=5)
    np.testing.assert_array_equal(success.numpy(), [1, 0, 1])
    np.testing.assert_allclose(terms[:, 3], 0.1 * (1 + s["actions"][:, 5]), atol=ATOL)
    assert terms[0, 5] == 0.0


# ---------------------------------------------------------------- observations


def time_ref(t, time_scale=1.0, clip=5.0):
    t = np.asarray(t, np.float64)
    div = np.exp(np.arange(0, 28, 2) * (-math.log(10000.0) / 28.0))
    emb = np.zeros((len(t), 28))
    emb[:, 0::2] = np.sin(t[:, None] * div)
    emb[:, 1::2] = np.cos(t[:, None] * div)
    return np.clip(np.concatenate([t[:, None] * time_scale, emb], 1), -clip, clip)


@pytest.mark.parametrize("time_scale", [1.0, 1.0 / 200])
def test_time_embedding_matches_numpy(time_scale):
    steps = np.array([0, 1, 4, 57, 199], np.int32)
    out = ko.time_embedding(wa(steps, wp.int32), time_scale=time_scale)
    assert out.shape == (5, ko.TIME_DIM)
    # sin/cos of t up to 199 rad in float32: absolute error ~1e-5, so a slightly wider tolerance here.
    np.testing.assert_allclose(out.numpy(), time_ref(steps, time_scale), atol=3e-5)


def test_layout_tables_are_contiguous():
    end = 0
    for _, (start, size) in ko.TEACHER_LAYOUT.items():
        assert start == end
        end = start + size
    assert end == ko.TEACHER_DIM == 272
    assert ko.TEACHER_LAYOUT["proprioception"][1] == 167 and ko.TEACHER_LAYOUT["object_state"][1] == 16
    prop = [v for k, v in ko.SUB_LAYOUT.items() if not k.startswith("object_")]
    obj = [v for k, v in ko.SUB_LAYOUT.items() if k.startswith("object_")]
    for parts, (g0, gsize) in ((prop, ko.TEACHER_LAYOUT["proprioception"]), (obj, ko.TEACHER_LAYOUT["object_state"])):
        end = g0
        for start, size in parts:
            assert start == end
            end += size
        assert end == g0 + gsize


def obs_setup(rng, n_w):
    body_q = random_poses(rng, n_w * N_BODY)
    body_qd = rng.uniform(-30, 30, size=(n_w * N_BODY, 6)).astype(np.float32)  # large: exercises the clamp
    wrench = rng.uniform(-1, 1, size=(n_w * N_BODY, 6)).astype(np.float32)
    lo = rng.uniform(-1.0, 0.0, size=22).astype(np.float32)
    hi = (lo + rng.uniform(0.2, 1.5, size=22)).astype(np.float32)
    hi[3] = lo[3]  # a locked joint reads 0
    return dict(
        body_q=body_q, body_qd=body_qd, wrench=wrench,
        hand_start=(np.arange(n_w) * N_BODY).astype(np.int32), palm=0,
        tips=np.array([5, 9, 13, 18, 23], np.int32),
        joint_q=rng.uniform(-1.5, 1.5, size=n_w * N_COORD).astype(np.float32),
        joint_qd=rng.uniform(-40, 40, size=n_w * N_DOF).astype(np.float32),
        joint_f=rng.uniform(-0.8, 0.8, size=n_w * N_DOF).astype(np.float32),
        q_start=(np.arange(n_w) * N_COORD + 7).astype(np.int32), q_off=rng.permutation(22).astype(np.int32),
        qd_start=(np.arange(n_w) * N_DOF + 6).astype(np.int32), qd_off=rng.permutation(22).astype(np.int32),
        lo=lo, hi=hi,
        actions=rng.uniform(-1, 1, size=(n_w, 24)).astype(np.float32),
        object_body=(np.arange(n_w) * N_BODY + N_HAND).astype(np.int32),
        goal=rng.uniform(-1, 1, size=(n_w, 3)).astype(np.float32),
        dist=rng.uniform(0, 8, size=(n_w, 36)).astype(np.float32),
        progress=rng.integers(0, 200, size=n_w).astype(np.int32),
    )  # fmt: skip


def obs_ref(s, sc: ko.ObsScales, with_force=True, with_wrench=True):
    n_w = len(s["hand_start"])
    rows = []
    for w in range(n_w):
        hb = s["hand_start"][w]
        palm = s["body_q"][hb + s["palm"]]
        euler = Rotation.from_quat(palm[3:].astype(np.float64)).as_euler("xyz")
        qi = s["q_start"][w] + s["q_off"]
        di = s["qd_start"][w] + s["qd_off"]
        span = (s["hi"] - s["lo"]).astype(np.float64)
        qs = np.where(span > 0, (2 * s["joint_q"][qi] - s["hi"] - s["lo"]) / np.where(span > 0, span, 1), 0)
        jf = s["joint_f"][di] * sc.joint_force_scale if with_force else np.zeros(22)
        tb = hb + s["tips"]
        wr = s["wrench"][tb] * sc.wrench_scale if with_wrench else np.zeros((5, 6))
        ob = s["object_body"][w]
        po = s["body_q"][ob, :3]
        t = time_ref(s["progress"][w : w + 1], sc.time_scale, sc.clip)[0]
        row = np.concatenate([
            palm[:3], euler, qs, s["joint_qd"][di] * sc.joint_vel_scale, jf,
            s["body_q"][tb, :3].ravel(), s["body_q"][tb, 3:].ravel(),
            s["body_qd"][tb, :3].ravel(), s["body_qd"][tb, 3:].ravel(), wr[:, :3].ravel(), wr[:, 3:].ravel(),
            s["actions"][w],
            po, s["body_q"][ob, 3:], s["body_qd"][ob, :3], s["body_qd"][ob, 3:] * sc.obj_angvel_scale,
            s["goal"][w] - po,
            s["dist"][w], t,
        ])  # fmt: skip
        rows.append(row)
    return np.clip(np.array(rows), -sc.clip, sc.clip)


def run_obs(s, obs, sc=ko.ObsScales(), with_force=True, with_wrench=True, layout=ko.TEACHER_LAYOUT, world_mask=None):
    return ko.assemble_teacher_obs(
        obs, body_q=wa(s["body_q"], wp.transform), body_qd=wa(s["body_qd"], wp.spatial_vector),
        hand_body_start=wa(s["hand_start"], wp.int32), palm_body=s["palm"], fingertip_body=wa(s["tips"], wp.int32),
        joint_q=wa(s["joint_q"], wp.float32), joint_qd=wa(s["joint_qd"], wp.float32),
        finger_q_start=wa(s["q_start"], wp.int32), finger_q_offset=wa(s["q_off"], wp.int32),
        finger_qd_start=wa(s["qd_start"], wp.int32), finger_qd_offset=wa(s["qd_off"], wp.int32),
        q_lower=wa(s["lo"], wp.float32), q_upper=wa(s["hi"], wp.float32), actions=wa(s["actions"], wp.float32),
        object_body=wa(s["object_body"], wp.int32), goal=wa(s["goal"], wp.vec3), dist=wa(s["dist"], wp.float32),
        progress=wa(s["progress"], wp.int32),
        joint_force=wa(s["joint_f"], wp.float32) if with_force else None,
        body_wrench=wa(s["wrench"], wp.spatial_vector) if with_wrench else None,
        scales=sc, layout=layout, world_mask=world_mask,
    ).numpy()  # fmt: skip


def assert_obs_close(got, ref):
    r0, rn = ko.SUB_LAYOUT["wrist_rot"]
    rot = slice(r0, r0 + rn)
    # Euler angles near +-pi may land on either side of the cut in float32 vs float64: compare wrapped.
    dr = got[:, rot] - ref[:, rot]
    dr = (dr + np.pi) % (2 * np.pi) - np.pi
    assert np.abs(dr).max() < 1e-4
    keep = np.ones(got.shape[1], bool)
    keep[rot] = False
    # time columns: sin/cos of t up to 199 rad in float32 (see test_time_embedding_matches_numpy)
    np.testing.assert_allclose(got[:, keep], ref[:, keep], atol=3e-5)


@pytest.mark.parametrize("sc", [ko.ObsScales(), ko.ObsScales(0.5, 2.0, 3.0, 1.0, 1.0 / 200, 4.0)])
def test_teacher_obs_matches_numpy(sc):
    rng = np.random.default_rng(6)
    s = obs_setup(rng, 3)
    obs = wp.full((3, ko.TEACHER_DIM), 123.0, dtype=wp.float32, device=DEV)
    got = run_obs(s, obs, sc)
    assert np.abs(got).max() <= sc.clip  # every column written and clamped
    assert_obs_close(got, obs_ref(s, sc))
    assert (got[:, ko.SUB_LAYOUT["joint_pos"][0] + 3] == 0).all()  # joint 3 is locked (hi == lo)


def test_teacher_obs_without_force_inputs_and_partial_layout():
    rng = np.random.default_rng(7)
    s = obs_setup(rng, 2)
    got = run_obs(s, wp.zeros((2, ko.TEACHER_DIM), dtype=wp.float32, device=DEV), with_force=False, with_wrench=False)
    assert_obs_close(got, obs_ref(s, ko.ObsScales(), with_force=False, with_wrench=False))
    # A student-style buffer: only the time group, written at column 3 of a wider buffer; the rest untouched.
    obs = wp.full((2, 40), 7.0, dtype=wp.float32, device=DEV)
    got = run_obs(s, obs, layout={"time": (3, ko.TIME_DIM)})
    np.testing.assert_allclose(got[:, 3:32], time_ref(s["progress"]), atol=3e-5)
    assert (got[:, :3] == 7).all() and (got[:, 32:] == 7).all()
    with pytest.raises(ValueError, match="writes 24 columns"):
        run_obs(s, obs, layout={"previous_action": (0, 20)})


def test_euler_matches_scipy_and_identity():
    # Euler angles alone, including identity and the gimbal-lock-adjacent pitch of +-pi/2.
    rng = np.random.default_rng(8)
    rots = np.concatenate([
        Rotation.identity().as_quat()[None],
        Rotation.from_euler("xyz", [[0.3, 1.5707, -0.2], [2.0, -1.2, 3.0]]).as_quat(),
        Rotation.random(20, random_state=9).as_quat(),
    ]).astype(np.float32)  # fmt: skip
    n = len(rots)
    s = obs_setup(rng, n)
    s["body_q"][s["hand_start"] + s["palm"], 3:] = rots
    got = run_obs(s, wp.zeros((n, ko.TEACHER_DIM), dtype=wp.float32, device=DEV))[:, 3:6]
    # The angles must rebuild the same rotation (robust even where the decomposition is ill-conditioned).
    back = Rotation.from_euler("xyz", got.astype(np.float64))
    assert (back.inv() * Rotation.from_quat(rots.astype(np.float64))).magnitude().max() < 2e-3
    np.testing.assert_allclose(got[0], 0, atol=1e-6)


# ---------------------------------------------------------------- world masks (the env's pass after a reset)


def test_world_masks_write_only_the_masked_worlds():
    # Every masked kernel: a masked-out world keeps its old outputs (a sentinel here), a masked-in world
    # gets exactly what the unmasked launch writes.
    rng = np.random.default_rng(10)
    n_w = 6
    mask = np.array([1, 0, 0, 1, 0, 1], np.int32)
    keep = mask == 0
    m = wa(mask, wp.int32)

    s = obs_setup(rng, n_w)
    full = run_obs(s, wp.zeros((n_w, ko.TEACHER_DIM), dtype=wp.float32, device=DEV))
    got = run_obs(s, wp.full((n_w, ko.TEACHER_DIM), 123.0, dtype=wp.float32, device=DEV), world_mask=m)
    assert (got[keep] == 123.0).all()
    np.testing.assert_array_equal(got[~keep], full[~keep])

    n_k = 36
    body_q = random_poses(rng, n_w * N_BODY)
    kp_body = rng.integers(0, N_HAND, size=n_k).astype(np.int32)
    kp_off = rng.uniform(-0.03, 0.03, size=(n_k, 3)).astype(np.float32)
    start = (np.arange(n_w) * N_BODY).astype(np.int32)
    args = (wa(body_q, wp.transform), wa(kp_body, wp.int32), wa(kp_off, wp.vec3), wa(start, wp.int32))
    kp_full = kk.compute_keypoints(*args).numpy()
    kp = wa(np.full((n_w, n_k, 3), 9.0, np.float32), wp.vec3)
    kk.compute_keypoints(*args, out=kp, world_mask=m)
    assert (kp.numpy()[keep] == 9.0).all()
    np.testing.assert_array_equal(kp.numpy()[~keep], kp_full[~keep])

    clouds = (rng.normal(size=(2, 64, 3)) * 0.05).astype(np.float32)
    object_body = (np.arange(n_w) * N_BODY + N_HAND).astype(np.int32)
    dargs = (wa(kp_full, wp.vec3), wa(clouds, wp.vec3), wa(rng.integers(0, 2, n_w).astype(np.int32), wp.int32),
             wa(body_q, wp.transform), wa(object_body, wp.int32))
    for variant in ("simple", "blocked"):
        d_full, mean_full = kd.object_distance(*dargs, variant=variant)
        dist = wa(np.full((n_w, n_k), -1.0, np.float32), wp.float32)
        mean = wa(np.full(n_w, -1.0, np.float32), wp.float32)
        kd.object_distance(*dargs, dist=dist, mean=mean, variant=variant, world_mask=m)
        assert (dist.numpy()[keep] == -1.0).all() and (mean.numpy()[keep] == -1.0).all()
        np.testing.assert_array_equal(dist.numpy()[~keep], d_full.numpy()[~keep])
        np.testing.assert_array_equal(mean.numpy()[~keep], mean_full.numpy()[~keep])

    r = reward_setup(rng, [0.01] * n_w, [[0, 0, 0.01]] * n_w)  # every world at the goal: success would be set
    success_full = wa(np.zeros(n_w, np.int32), wp.int32)
    reward_full, terms_full = run_reward(kr.RewardParams(), r, success_full)
    success = wa(np.zeros(n_w, np.int32), wp.int32)
    reward, terms = run_reward(kr.RewardParams(), r, success, reward=wa(np.full(n_w, 5.0, np.float32), wp.float32),
                               terms=wa(np.full((n_w, 6), 5.0, np.float32), wp.float32), world_mask=m)
    np.testing.assert_array_equal(success.numpy(), mask)  # the sticky flag is set only where the mask is
    assert (reward[keep] == 5.0).all() and (terms[keep] == 5.0).all()
    np.testing.assert_array_equal(reward[~keep], reward_full[~keep])
    np.testing.assert_array_equal(terms[~keep], terms_full[~keep])

    with pytest.raises(ValueError, match="world_mask must be int32"):
        kk.compute_keypoints(*args, world_mask=wa(np.ones(n_w - 1, np.int32), wp.int32))


def test_episode_step_matches_the_torch_bookkeeping_it_replaced():
    # GraspEnv.step's episode bookkeeping, as the torch ops it was until session 35 computed it, on random worlds:
    # guard flags of every bit combination, the sticky success flag, overflow bits inside and outside the solver
    # cap's, bad action counts, and episodes before, at and past their length
    import torch

    from ugt.kernels import episodes as ke
    from ugt.sim.scene import SOLVER_CAP_BITS

    rng = np.random.default_rng(11)
    W, T = 257, 50
    progress = rng.integers(1, T + 3, W).astype(np.int32)
    flags = (rng.integers(0, 8, W) * (rng.random(W) < 0.4)).astype(np.int32)
    success = (rng.random(W) < 0.5).astype(np.int32)
    overflow = rng.choice([0, 1, 4, 512, 1024, 512 | 1024, 2 | 512], W).astype(np.int32)
    bad = (rng.integers(0, 5, W) * (rng.random(W) < 0.2)).astype(np.int32)
    ended0, won0 = rng.integers(0, 9, W).astype(np.int32), rng.integers(0, 3, W).astype(np.int32)

    t = {k: torch.as_tensor(v) for k, v in dict(progress=progress, flags=flags, success=success,
                                                overflow=overflow, bad=bad).items()}
    time_out = t["progress"] >= T
    broken = t["flags"] != 0
    dones = time_out | broken
    won = t["success"].bool() & ~broken
    capped = t["overflow"] & SOLVER_CAP_BITS
    ref_counts = {"nan_worlds": int(((t["flags"] & 1) != 0).sum()), "guard_speed": int(((t["flags"] & 2) != 0).sum()),
                  "guard_workspace": int(((t["flags"] & 4) != 0).sum()), "bad_actions": int(t["bad"].sum()),
                  "overflow_worlds": int((t["overflow"] != capped).sum()), "solver_capped_worlds": int((capped != 0).sum())}

    masks = wp.full((3, W), 7, dtype=wp.uint8, device=DEV)
    ended, won_count = wa(ended0, wp.int32), wa(won0, wp.int32)
    counts = wa(np.full(6, 99, np.int32), wp.int32)  # stale: episode_step zeroes it first
    reward0 = rng.normal(size=W).astype(np.float32)
    reward0[(flags & 1) != 0] = np.nan  # a non-finite world's reward and terms
    terms0 = rng.normal(size=(W, 6)).astype(np.float32)
    terms0[(flags & 1) != 0] = np.nan
    reward, terms = wa(reward0, wp.float32), wa(terms0, wp.float32)
    ke.episode_step(wa(progress, wp.int32), T, wa(flags, wp.int32), wa(success, wp.int32), wa(overflow, wp.int32),
                    wa(bad, wp.int32), SOLVER_CAP_BITS, reward, terms, masks, ended, won_count, counts)
    nonfinite = (flags & 1) != 0
    np.testing.assert_array_equal(reward.numpy(), np.where(nonfinite, 0.0, reward0))  # 0 there, kept elsewhere
    np.testing.assert_array_equal(terms.numpy(), np.where(nonfinite[:, None], 0.0, terms0))
    m = masks.numpy().astype(bool)
    np.testing.assert_array_equal(m[0], dones.numpy())
    np.testing.assert_array_equal(m[1], broken.numpy())
    np.testing.assert_array_equal(m[2], won.numpy())
    np.testing.assert_array_equal(ended.numpy(), ended0 + dones.numpy())
    np.testing.assert_array_equal(won_count.numpy(), won0 + (won & time_out).numpy())
    # by name: the kernel's indices, COUNT_NAMES and the env's log keys (COUNTS) are one table
    assert dict(zip(ke.COUNT_NAMES, counts.numpy().tolist())) == ref_counts and all(ref_counts.values())
    assert [k for _, k in ke.COUNTS][:3] == ["/nan_worlds", "/guard/speed", "/guard/workspace"]
    with pytest.raises(ValueError, match="masks must be uint8"):
        ke.episode_step(wa(progress, wp.int32), T, wa(flags, wp.int32), wa(success, wp.int32),
                        wa(overflow, wp.int32), wa(bad, wp.int32), SOLVER_CAP_BITS, reward, terms,
                        wp.zeros((2, W), dtype=wp.uint8, device=DEV), ended, won_count, counts)


def test_episode_reset_moves_only_the_ended_worlds_to_their_drawn_pose():
    from ugt.kernels import episodes as ke

    rng = np.random.default_rng(12)
    W = 37
    done = rng.random(W) < 0.4
    masks = np.stack([done, rng.random(W) < 0.5, rng.random(W) < 0.5]).astype(np.uint8)
    next_index = rng.integers(0, 100, W).astype(np.int64)
    next_pose = rng.normal(size=(W, 7)).astype(np.float32)
    pose_index0 = rng.integers(0, 100, W).astype(np.int64)
    pose0, scene0 = rng.normal(size=(W, 7)).astype(np.float32), rng.normal(size=(W, 7)).astype(np.float32)
    progress0, success0 = rng.integers(1, 50, W).astype(np.int32), rng.integers(0, 2, W).astype(np.int32)
    actions0 = rng.normal(size=(W, 24)).astype(np.float32)
    out = dict(pose_index=wa(pose_index0, wp.int64), object_pose=wa(pose0, wp.float32),
               scene_pose=wa(scene0, wp.float32), progress=wa(progress0, wp.int32), success=wa(success0, wp.int32),
               actions=wa(actions0, wp.float32), reset_mask=wa(np.full(W, 5, np.int32), wp.int32),
               solver_mask=wa(np.ones(W + 1, bool), wp.bool))
    ke.episode_reset(wa(masks, wp.uint8), wa(next_index, wp.int64), wa(next_pose, wp.float32), *out.values())
    got = {k: v.numpy() for k, v in out.items()}
    np.testing.assert_array_equal(got["pose_index"], np.where(done, next_index, pose_index0))
    np.testing.assert_array_equal(got["object_pose"], np.where(done[:, None], next_pose, pose0))
    np.testing.assert_array_equal(got["scene_pose"], np.where(done[:, None], next_pose, scene0))
    np.testing.assert_array_equal(got["progress"], np.where(done, 0, progress0))
    np.testing.assert_array_equal(got["success"], np.where(done, 0, success0))
    np.testing.assert_array_equal(got["actions"], np.where(done[:, None], 0.0, actions0))
    np.testing.assert_array_equal(got["reset_mask"], done.astype(np.int32))
    np.testing.assert_array_equal(got["solver_mask"], np.concatenate([done, [True]]))  # the global entry untouched
    progress = wa(progress0, wp.int32)
    ke.advance_progress(progress)
    np.testing.assert_array_equal(progress.numpy(), progress0 + 1)

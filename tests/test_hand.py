"""The Shadow Hand asset: MJCF and USD conversions agree with each other and with MuJoCo (CPU, fast)."""

from __future__ import annotations

import numpy as np
import pytest

from ugt import UgtError
from ugt.assets.hand import HandIndices, add_hand, convert_hand, hand_spec, keypoints_world, write_hand_mjcf

newton = pytest.importorskip("newton")
wp = pytest.importorskip("warp")


@pytest.fixture(scope="module")
def out(tmp_path_factory):
    d = tmp_path_factory.mktemp("hand") / "asset"
    convert_hand(d, visual_meshes=False)  # meshes only cost load time here
    return d


def _load(out, source, xform=None):
    b = newton.ModelBuilder()
    idx = add_hand(b, source, out / ("hand.usda" if source == "usd" else "hand.xml"), xform)
    return b, idx


@pytest.fixture(scope="module")
def loaded(out):
    return {s: _load(out, s) for s in ("mjcf", "usd")}


def _fk(b: "newton.ModelBuilder", idx: HandIndices, q22, root=(0, 0, 0, 0, 0, 0, 1)):
    model = b.finalize(device="cpu")
    q = model.joint_q.numpy()
    q[idx.free_q_start:idx.free_q_start + 7] = root
    q[idx.q] = q22
    state = model.state()
    newton.eval_fk(model, wp.array(q, dtype=wp.float32, device="cpu"), model.joint_qd, state)
    return state.body_q.numpy()


def test_spec_tables():
    s = hand_spec()
    assert s.joint_names[:4] == ("FFJ3", "FFJ2", "FFJ1", "FFJ0") and s.joint_names[-1] == "THJ0"
    assert len(s.actuated) == 18 and not set(s.actuated) & set(s.passive)
    assert s.passive == ("FFJ0", "MFJ0", "RFJ0", "LFJ0")
    q = np.array(s.q_open)
    assert np.all(q >= np.array(s.joint_lower)) and np.all(q <= np.array(s.joint_upper))
    assert len(s.keypoint_bodies) == 36
    assert sum(1 for o in s.keypoint_offsets if not any(o)) == 17  # body origins
    assert sum(1 for b, o in zip(s.keypoint_bodies, s.keypoint_offsets) if b == "palm" and any(o)) == 7
    assert np.isclose(np.linalg.norm(s.start_quat_xyzw), 1.0, atol=1e-6)


def test_outputs(out):
    names = {p.name for p in out.iterdir()}
    assert {"hand.xml", "hand.usda", "LICENSE.md", "hand_report.json"} <= names
    assert "Apache" in (out / "LICENSE.md").read_text()
    assert not [p for p in out.parent.iterdir() if p.name.startswith(".")]  # no temp folder left
    mujoco = pytest.importorskip("mujoco")
    m = mujoco.MjModel.from_xml_path(str(out / "hand.xml"))
    assert (m.nbody, m.njnt, m.nu, m.neq) == (24, 23, 18, 4)
    assert "WRJ" not in (out / "hand.xml").read_text() and "forearm" not in (out / "hand.xml").read_text()
    assert np.isclose(m.body_mass[1:].sum(), 0.611)


def test_same_joints_limits_masses_drives(loaded):
    s = hand_spec()
    (bm, im), (bu, iu) = loaded["mjcf"], loaded["usd"]
    for b, i in ((bm, im), (bu, iu)):
        assert b.joint_count == 23 and b.body_count == 23 and b.joint_dof_count == 28
        assert b.joint_type[i.free_joint] == newton.JointType.FREE and b.joint_child[i.free_joint] == i.palm_body
        lo = np.array([b.joint_limit_lower[d] for d in i.dof])
        hi = np.array([b.joint_limit_upper[d] for d in i.dof])
        np.testing.assert_allclose(lo, s.joint_lower, atol=1e-6)
        np.testing.assert_allclose(hi, s.joint_upper, atol=1e-6)
        ke = np.array(b.joint_target_ke)
        assert np.allclose(ke[i.actuated_dof], 1.0, atol=1e-6)  # MJCF kp
        assert np.allclose(ke[i.coupled_dof[:, 0]], 0.0)
    assert set(bm.body_label[k].rsplit("/", 1)[-1] for k in range(23)) == set(iu.body)
    for name in im.body:
        assert abs(bm.body_mass[im.body[name]] - bu.body_mass[iu.body[name]]) < 1e-6, name
    np.testing.assert_allclose(np.array(bm.joint_effort_limit)[im.actuated_dof],
                               np.array(bu.joint_effort_limit)[iu.actuated_dof], atol=1e-6)


def _couplings(b):
    """(follower, leader, coef) by joint name, from either of Newton's two mimic tables (Newton 1.9 has only the
    per-joint one: docs/results/logs/newton19_upgrade_probe_cpu.log)."""
    leaf = lambda j: b.joint_label[j].rsplit("/", 1)[-1]  # noqa: E731
    pairs = {(leaf(f), leaf(r), c[1]) for f, (r, c) in enumerate(zip(b.joint_mimic_joint, b.joint_mimic_coeffs)) if r >= 0}
    legacy = (getattr(b, f"constraint_mimic_{k}", ()) for k in ("joint0", "joint1", "coef1"))
    pairs |= {(leaf(f), leaf(r), c) for f, r, c in zip(*legacy)}
    return pairs


def test_couplings(loaded):
    want = {(f, lead, c) for f, lead, c, _ in hand_spec().couplings}
    for b, _ in loaded.values():
        assert _couplings(b) == want
        # the per-joint table, which every Newton solver reads, holds all four in both paths
        assert sum(r >= 0 for r in b.joint_mimic_joint) == 4


def test_keypoints_match_across_formats_and_mujoco(out, loaded):
    mujoco = pytest.importorskip("mujoco")
    s = hand_spec()
    m = mujoco.MjModel.from_xml_path(str(out / "hand.xml"))
    d = mujoco.MjData(m)
    rng = np.random.default_rng(0)
    for _ in range(3):
        q22 = rng.uniform(s.joint_lower, s.joint_upper)
        quat = rng.normal(size=4)
        root = (*rng.uniform(-1, 1, 3), *(quat / np.linalg.norm(quat)))  # xyzw
        kp = {src: keypoints_world(_fk(*loaded[src], q22, root), loaded[src][1]) for src in loaded}
        np.testing.assert_allclose(kp["mjcf"], kp["usd"], atol=1e-5)
        # Ground truth: MuJoCo's own kinematics of hand.xml (free joint qpos: xyz, quat wxyz).
        d.qpos[:7] = [*root[:3], root[6], *root[3:6]]
        for n, v in zip(s.joint_names, q22):
            d.qpos[m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)]] = v
        mujoco.mj_kinematics(m, d)
        for k, (body, off) in enumerate(zip(s.keypoint_bodies, s.keypoint_offsets)):
            bid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, body)
            ref = d.xpos[bid] + d.xmat[bid].reshape(3, 3) @ np.array(off)
            np.testing.assert_allclose(kp["usd"][k], ref, atol=1e-5, err_msg=f"keypoint {k} on {body}")


def test_palm_down_start_pose(out):
    import warp as wp

    s = hand_spec()
    b, idx = _load(out, "usd", wp.transform(s.start_pos, s.start_quat_xyzw))
    root = (*s.start_pos, *s.start_quat_xyzw)
    bq = _fk(b, idx, np.zeros(22), root)
    kp = keypoints_world(bq, idx)
    palm_face = kp[17:24]
    knuckles = bq[[idx.body[n] for n in ("ffknuckle", "mfknuckle", "rfknuckle", "lfknuckle")], :3]
    assert np.allclose(bq[idx.palm_body, :3], s.start_pos, atol=1e-6)
    assert palm_face[:, 2].max() < knuckles[:, 2].min() - 0.005  # the palm face is below the knuckles
    x, y, z, w = s.start_quat_xyzw
    rot = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                    [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                    [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    np.testing.assert_allclose(rot @ [0, -1, 0], [0, 0, -1], atol=1e-6)  # palm normal points down
    assert abs((rot @ [0, 0, 1])[2]) < 1e-6  # fingers point horizontally
    # Curling the fingers (J2, J1) brings the fingertips below the palm: they close towards the table.
    q = np.zeros(22)
    for n in ("FFJ2", "FFJ1", "MFJ2", "MFJ1"):
        q[s.joint_names.index(n)] = 1.2
    tips = _fk(b, idx, q, root)[idx.fingertip_body[:2], 2]
    assert np.all(tips < s.start_pos[2] - 0.03)


def test_bad_output_path_is_one_line_error(tmp_path):
    f = tmp_path / "afile"
    f.write_text("x")
    for bad in (f, f / "sub"):
        with pytest.raises(UgtError) as e:
            convert_hand(bad)
        assert "\n" not in str(e.value) and str(f) in str(e.value)
    with pytest.raises(UgtError):
        write_hand_mjcf(f / "sub")
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("keep me")
    with pytest.raises(UgtError):
        convert_hand(tmp_path / "other")
    assert (tmp_path / "other" / "notes.txt").read_text() == "keep me"


def test_reconvert_replaces_in_place(tmp_path):
    d = tmp_path / "h"
    convert_hand(d, visual_meshes=False)
    (d / "stale.txt").write_text("old")
    convert_hand(d, visual_meshes=True)
    assert not (d / "stale.txt").exists() and (d / "meshes" / "palm.stl").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["h"]


def test_add_hand_errors(out, tmp_path):
    b = newton.ModelBuilder()
    with pytest.raises(UgtError):
        add_hand(b, "urdf", out / "hand.xml")
    with pytest.raises(UgtError):
        add_hand(b, "usd", tmp_path / "missing.usda")


def test_only_tendons_that_cannot_act_are_dropped(out):
    import mujoco

    from ugt.assets.hand import TENDON_SLACK_RAD, _inert_tendons

    # the OpenAI hand's 36 stroke-limit tendons never reach their limits inside the joint ranges: none is left
    assert mujoco.MjModel.from_xml_path(str(out / "hand.xml")).ntendon == 0
    spare = TENDON_SLACK_RAD
    xml = f"""<mujoco><compiler angle="radian"/><worldbody><body>
      <joint name="a" axis="1 0 0" range="0 1"/><joint name="b" axis="0 1 0" range="-1 1"/>
      <geom size="0.1"/></body></worldbody><tendon>
      <fixed name="slack" limited="true" range="-0.5 1.5"><joint joint="a" coef="1"/></fixed>
      <fixed name="binds" limited="true" range="-0.5 0.8"><joint joint="a" coef="1"/></fixed>
      <fixed name="too_close" limited="true" range="-0.5 {1 + spare / 2}"><joint joint="a" coef="1"/></fixed>
      <fixed name="springy" limited="true" range="-0.5 1.5" stiffness="1"><joint joint="a" coef="1"/></fixed>
      <fixed name="two_joints" limited="true" range="-2.5 2.5"><joint joint="a" coef="1"/><joint joint="b" coef="-1"/></fixed>
      <fixed name="two_binds" limited="true" range="-1.05 2.5"><joint joint="a" coef="1"/><joint joint="b" coef="-1"/></fixed>
      <fixed name="unlimited"><joint joint="a" coef="1"/></fixed>
    </tendon></mujoco>"""
    # two_binds: a - b reaches -1 at a = 0, b = 1: inside its -1.05 bound, but not by the spare (2 joints x 0.05)
    assert _inert_tendons(mujoco.MjSpec.from_string(xml)) == ["slack", "two_joints", "unlimited"]

"""Vision rollout on the CPU, tiny: the store gets the camera groups, and V-Encoder pairs come from it.

Success is made trivial as in tests/test_teachers.py (goal at the box's resting position, threshold
0.1); one world, 32-pixel cameras (CPU rendering is slow).
"""

import json

import numpy as np

from ugt.sim.cameras import CameraConfig
from ugt.sim.env import EnvConfig, EnvObject
from ugt.sim.scene import ObjectAsset, resting_pose
from ugt.teachers.config import ModelConfig, PPOConfig, RolloutConfig, TeachConfig

T = 4
YAW = 0.4  # a turned pose: posing the complete cloud must rotate, not only translate


def _box():
    a = ObjectAsset.box(0.06)
    p = resting_pose(a)
    cloud = np.random.default_rng(0).uniform(-0.03, 0.03, (1024, 3)).astype(np.float32)
    pose = np.concatenate([p[:3], [0.0, 0.0, np.sin(YAW / 2), np.cos(YAW / 2)]]).astype(np.float32)
    return EnvObject(a, cloud, pose[None])


def _env_cfg():
    z = float(resting_pose(ObjectAsset.box(0.06))[2])
    return EnvConfig(episode_length=T, goal=(0.0, 0.0, z), reward={"success_threshold": 0.1})


def _library(root, cloud):
    # the smallest library load_library reads: pairs_from_store needs only the object's cloud
    from ugt.assets.library import LIBRARY_FORMAT, LIBRARY_JSON

    (root / "box").mkdir(parents=True)
    np.save(root / "box" / "cloud.npy", cloud)
    (root / LIBRARY_JSON).write_text(json.dumps({"format": LIBRARY_FORMAT, "objects": [
        {"id": "box", "category": "box", "split": "train", "paths": {"cloud": "box/cloud.npy"}}]}))


def _posed(cloud, pose):
    x, y, z, w = pose[3:] / np.linalg.norm(pose[3:])
    R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    return cloud.astype(np.float64) @ R.T + pose[:3]


def test_vision_rollout_stores_camera_groups_and_gives_v_encoder_pairs(tmp_path):
    from ugt.data.store import open_store
    from ugt.encoders.pairs import pairs_from_store, save_pairs
    from ugt.encoders.train import load_pairs
    from ugt.teachers.rollout import rollout_teachers
    from ugt.teachers.train import train_teacher

    obj = _box()
    tcfg = TeachConfig(worlds=1, iterations=1, num_steps_per_env=2, checkpoint_every=1, logger="none",
                       model=ModelConfig(hidden_dims=[8]), ppo=PPOConfig(num_learning_epochs=1, num_mini_batches=1),
                       device="cpu", env=_env_cfg())
    teachers = tmp_path / "teachers"
    train_teacher(None, "box", tcfg, teachers, env_object=obj)  # a state teacher, trained without cameras
    rcfg = RolloutConfig(trajectories_per_object=1, worlds=1, trim_after_success=T, chunk_steps=16, device="cpu",
                         vision=True, cameras=CameraConfig(resolution=32))
    store = tmp_path / "store"
    summary = rollout_teachers(None, teachers, store, rcfg, env_objects={"box": obj}, progress=False)
    assert summary["box"]["trajectories"] == 1

    s = open_store(store)
    assert s.config["env"]["vision"] is True
    g = s.groups
    assert g["partial_cloud"] == ((1024, 3), np.dtype("float16")) and g["partial_count"] == ((), np.dtype("int32"))
    assert g["vision_object_state"][0] == (12,) and g["vision_distance"][0] == (36,)
    (ref,) = s.episodes("box")
    a = s.read_episode(ref)
    L = ref.length
    assert a["partial_cloud"].shape == (L, 1024, 3) and a["vision_distance"].shape == (L, 36)
    assert (a["partial_count"] > 0).all()
    # the 12-d state's centre is the stored cloud's mean (both from the same render)
    np.testing.assert_allclose(a["vision_object_state"][:, :3], a["partial_cloud"].astype(np.float64).mean(1),
                               atol=2e-3)

    lib = tmp_path / "lib"
    _library(lib, obj.cloud)
    pairs = pairs_from_store(store, lib, max_pairs=100, seed=0)
    N = L  # every step has a partial cloud, so all are drawn
    assert pairs["partial"].shape == (N, 1024, 3) and pairs["complete"].shape == (N, 1024, 3)
    assert list(pairs["object_id"]) == ["box"] * N
    stored = {tuple(p) for p in a["object_pose"].tolist()}
    for partial, complete, pose in zip(pairs["partial"], pairs["complete"], pairs["object_pose"]):
        assert tuple(pose.tolist()) in stored
        ref_cloud = _posed(obj.cloud, pose.astype(np.float64))
        np.testing.assert_allclose(complete, ref_cloud, atol=1e-5)
        np.testing.assert_allclose(complete.mean(0), ref_cloud.mean(0), atol=1e-4)
        # the partial cloud sees the box's surface: its centre lies within the box around the pose
        assert np.linalg.norm(partial.mean(0) - pose[:3]) < 0.06
    f = save_pairs(pairs, tmp_path / "pairs.npz")
    back = load_pairs(f)
    assert back["partial"].shape == (N, 1024, 3) and back["complete"].dtype == np.float32

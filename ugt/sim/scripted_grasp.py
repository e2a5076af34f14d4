"""A scripted top-down grasp: palm above the object with the fingers open, down, close, lift to the goal.

No learning: feedback on the palm's and the object's poses read from the scene each step, one parameter set per
world (closed finger angles, the palm's offset from the object). It is the evidence that a grasp is physically
possible (tests/test_scene.py), the probe of which objects the hand can lift at all (tools/low_object_grasp.py)
and a contact-rich action source for the env benchmark that needs no trained teacher (tools/bench_env.py
--scripted). Vectorised over worlds: numpy on [W, ...] arrays, no Python loop over worlds.
"""

from __future__ import annotations

import numpy as np

# Phases by step: above the object (open), down (open), close, then lift towards the scene's goal.
ABOVE_UNTIL, DOWN_UNTIL, CLOSE_UNTIL = 25, 50, 80
ABOVE_M = 0.06  # the first phase's height over the grasp point
LIFT_CAP = 0.15  # |wrist-force action| while lifting: about 0.3 m/s with the object (slow, so it is not flung)
POS_GAIN, ROT_GAIN = 6.0, 8.0  # wrist force / torque action per metre / radian of error

KEYS = ("J2", "J1", "THJ4", "THJ3", "THJ1", "THJ0", "dy", "dz")
# A grid of the parameters that vary most between objects: closed J2, J1 and THJ3 [rad], the palm's offset dy
# and its height dz over the object's top [m]; the thumb's other joints fixed (FIXED). tools/low_object_grasp.py
# tries every point of it; 519 of its 675 hold the library's box_000 at the goal
# (docs/results/logs/low_object_grasp_library_cpu.log).
PARAM_GRID = dict(J2=[0.9, 1.2, 1.5], J1=[0.6, 1.0, 1.4], THJ3=[0.6, 1.0, 1.3], dy=[0.06, 0.075, 0.09, 0.1, 0.12],
                  dz=[-0.02, -0.01, 0.0, 0.01, 0.02])
FIXED = dict(THJ4=1.0, THJ1=0.3, THJ0=0.0)


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton products of [..., 4] xyzw quaternions."""
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz], -1)


def rotation_error(q_target: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Rotation vectors [..., 3] (world, small-angle) taking each q to q_target, both xyzw."""
    d = quat_mul(np.broadcast_to(q_target, q.shape), q * np.array([-1.0, -1.0, -1.0, 1.0]))
    return 2.0 * np.where(d[..., 3:] >= 0, d[..., :3], -d[..., :3])


def closed_targets(p: dict) -> dict:
    """Finger joint targets [rad] of the closed hand: J2 and J1 of the four fingers alike, the thumb's own."""
    q = {f"{f}J2": p["J2"] for f in ("FF", "MF", "RF", "LF")}
    q.update({f"{f}J1": p["J1"] for f in ("FF", "MF", "RF", "LF")})
    q.update({k: p[k] for k in ("THJ4", "THJ3", "THJ1", "THJ0")})
    return q


def draw_params(n: int, rng: np.random.Generator, grid: dict | None = None) -> list[dict]:
    """n parameter sets, each key drawn uniformly from its grid values, the FIXED ones added."""
    grid = grid or PARAM_GRID
    return [{**{k: float(rng.choice(v)) for k, v in grid.items()}, **FIXED} for _ in range(n)]


def cloud_top(pose: np.ndarray, cloud: np.ndarray) -> np.ndarray:
    """The z of the highest cloud point [W] of an object cloud [P, 3] (object frame) at poses [W, 7] (xyz xyzw).
    Only the rotation's third row: encoders.pairs.pose_cloud would build the whole [W, P, 3] posed cloud (400 MB
    at 16,384 worlds of 1,024 points) for its z."""
    pose = np.asarray(pose, np.float64).reshape(-1, 7)
    x, y, z, w = (pose[:, 3 + i, None] for i in range(4))
    rz = np.concatenate([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], 1)  # R's 3rd row
    return pose[:, 2] + (rz @ np.asarray(cloud, np.float64).T).max(1)


def narrowest_direction(pose: np.ndarray, cloud: np.ndarray, directions: int = 180) -> tuple[float, float]:
    """(width [m], angle [rad] from x in the table plane) of the least horizontal extent of a cloud [P, 3]
    (object frame) at a pose [7] (xyz xyzw): what a top-down grasp must straddle, and along which direction."""
    from ugt.encoders.pairs import pose_cloud

    a = np.linspace(0.0, np.pi, directions, endpoint=False)
    proj = pose_cloud(cloud, pose)[:, :2].astype(np.float64) @ np.stack([np.cos(a), np.sin(a)])  # [P, D]
    ext = proj.max(0) - proj.min(0)
    return float(ext.min()), float(a[ext.argmin()])


def finger_actions(scene, q: dict) -> np.ndarray:
    """Actions [18] whose absolute targets are the angles in q (a joint not named: 0, the open hand)."""
    lo, hi = scene.target_lo.numpy(), scene.target_hi.numpy()
    return np.array([2.0 * (q.get(n, 0.0) - lo[k]) / (hi[k] - lo[k]) - 1.0
                     for k, n in enumerate(scene.spec.actuated)], np.float32)


class ScriptedGrasp:
    """The grasp's actions for every world of ``scene`` at step t of an episode.

    ``params``: one dict per world with the closed angles J2, J1 (all four fingers), THJ4, THJ3, THJ1, THJ0 and
    the palm's offset dy (along y from the object's centre) and dz (above the object's top). ``top``: the z of
    each object's top at the start. ``centre_xy``: each object's centre at the start (default x = y = 0, the
    table centre where the settled poses put it). ``goal``: where the lift takes the object (default the env's).
    """

    def __init__(self, scene, params: list[dict], top, centre_xy=None, goal=None):
        W = scene.num_worlds
        if len(params) != W:
            raise ValueError(f"ScriptedGrasp: {len(params)} parameter sets for {W} worlds")
        missing = sorted({k for p in params for k in KEYS if k not in p})
        if missing:
            raise ValueError(f"ScriptedGrasp: parameter sets lack {missing}; each needs {list(KEYS)}")
        self.scene = scene
        xy = np.zeros((W, 2)) if centre_xy is None else np.asarray(centre_xy, np.float64).reshape(W, 2)
        dy = np.array([p["dy"] for p in params])
        dz = np.array([p["dz"] for p in params])
        self.grasp = np.stack([xy[:, 0], xy[:, 1] + dy, np.asarray(top, np.float64).reshape(W) + dz], 1)
        self.open = np.tile(finger_actions(scene, {}), (W, 1))
        self.closed = np.stack([finger_actions(scene, closed_targets(p)) for p in params])
        self.q_start = np.asarray(scene.hand_start_q[3:7], np.float64)
        if goal is None:
            from ugt.sim.env import EnvConfig

            goal = EnvConfig().goal
        self.goal = np.asarray(goal, np.float64)

    def actions(self, t: int) -> np.ndarray:
        """Step t's actions [W, 24] from the scene's current palm and object poses."""
        P, O = self.scene.palm_pose(), self.scene.object_pose()
        a = np.zeros((len(P), 24), np.float32)
        if t < ABOVE_UNTIL:
            target, fingers, cap = self.grasp + [0.0, 0.0, ABOVE_M], self.open, 1.0
        elif t < DOWN_UNTIL:
            target, fingers, cap = self.grasp, self.open, 1.0
        elif t < CLOSE_UNTIL:
            target, fingers, cap = self.grasp, self.closed, 1.0
        else:  # move the palm so that the object goes to the goal
            target, fingers, cap = P[:, :3] + (self.goal - O[:, :3]), self.closed, LIFT_CAP
        a[:, :3] = np.clip(POS_GAIN * (target - P[:, :3]), -cap, cap)
        a[:, 3:6] = np.clip(ROT_GAIN * rotation_error(self.q_start, P[:, 3:].astype(np.float64)), -1.0, 1.0)
        a[:, 6:] = fingers
        return a


# Parameters for the two objects of scripted_scene (a 6 cm box, an r 3 cm x 8 cm cylinder), the cylinder's found
# by hand. The box's hand-found set (J1 1.0, THJ3 1.0, dz 0.016) dropped the box once the finger force limits
# doubled (scene.finger_force_scale 2, session 33); this one and each of its grid neighbours hold the box at the goal
# for the last 20 steps at both 1x and 2x (docs/results/logs/scripted_box_grasp_force_cpu.log).
GRASPS = {
    "box": dict(J2=1.0, J1=1.2, THJ4=1.0, THJ3=0.8, THJ1=0.3, THJ0=-0.3, dy=0.075, dz=0.008),
    "cylinder": dict(J2=1.0, J1=1.2, THJ4=1.0, THJ3=1.2, THJ1=0.3, THJ0=0.0, dy=0.086, dz=0.016),
}


def scripted_scene(cfg=None):
    """The two CPU worlds GRASPS is tuned for: world 0 the box, world 1 the cylinder (the scene tests and the
    tools that measure holding build them, some with other scene settings)."""
    from ugt.sim.scene import ObjectAsset, SceneConfig, build_scene

    objs = [ObjectAsset.box(0.06, id="box"), ObjectAsset.cylinder(0.03, 0.08, id="cylinder")]
    return build_scene(objs, [0, 1], cfg or SceneConfig(), device="cpu")


def scripted_start(scene) -> tuple[list[dict], np.ndarray]:
    """Reset both worlds of scripted_scene; GRASPS per world and each object's top (z)."""
    scene.reset_worlds()
    return [GRASPS[o] for o in ("box", "cylinder")], scene.object_pose()[:, 2] + np.array([0.03, 0.04])

"""Grasp reward of paper eq. (1), with the appendix weights as defaults.

    R = R_d + (1 - f_c) R_o + f_c (R_l + R_g + R_s)
    R_d = -w_d * mean_i d_i                  d_i: keypoint-to-cloud distances (kernels/distance.py)
    f_c = 1[mean_i d_i < contact_threshold]
    R_o = -w_o * ||q - q_open||              q: the 22 finger joint angles
    R_l =  w_l * (1 + a_z) * 1[h > lift_gate] a_z: the wrist-force z action, in [-1, 1]; h: height of the
                                             object's lowest cloud point above the table top;
           2 w_l once h >= lift_cap            constant from lift_cap up (authors' code)
    R_g =  g_0 - w_g * ||x_obj - x_goal||
    R_s =  w_s * 1[||x_obj - x_goal|| < success_threshold]
The goal offset g_0 = 0.9 is the authors' code (their goal reward is ``0.9 - 2 * goal_dist`` once the hand holds
the object); the paper's appendix writes R_g without it, and ``goal_offset: 0`` gives that literal form. Why
it matters: without it, making contact *lowers* the reward. A scripted grasp of a 6 cm box measured on the
CPU went from -0.24 per step (hovering, f_c = 0: R_d + R_o) to -0.47 to -0.49 on contact (R_g = -0.54 with the
object still on the table, 0.27 m below the goal), and only beat hovering once the object was about 0.13 m up
(R_l ungated; docs/results/logs/scripted_grasp_rewards_cpu.log, tools/scripted_grasp_rewards.py). A PPO
teacher then learns to hover next to the object and never touch it, which is what the session-3 H100
teachers did (0/100 each). With g_0 = 0.9 contact pays (R_g = +0.36 with the object on the table) and every cm of lift pays more.
The lift gate is the authors' code too (their lift reward ``0.1 + 0.1 * a_z`` pays only once the object's lowest
point is 1 cm above the table top, ``lowest >= 0.61`` with the table top at 0.6); the paper writes R_l ungated
and ``lift_gate: null`` gives that form. Why it matters: ungated, R_l pays for pushing up whether or not anything
rises, so it is a constant 0.1 for contact plus 0.1 * a_z, and the first centimetre of lift adds only what R_g
pays for it (0.02). Gated, that centimetre is worth up to 0.2 a step more than pressing. Along the scripted box
grasp (the log above, with g_0 = 0.9), grasping on the table (t = 30-80) earns 0.32-0.37 a step gated against
0.41-0.49 ungated, and the lifted grasp at t = 90 0.60-0.62 either way. A box teacher trained
ungated on the CPU (128 worlds, 146 iterations) learned to press the object into the table: 99.5% of its
evaluation steps in contact, the object never 2 cm up, R_l falling as a_z went negative. The gated run of the
same size had not lifted either at 97 iterations; at 336 it lifted the box 2 cm in 16 of 32 evaluation episodes,
none to the goal (docs/results/logs/lift_gate_probe_cpu.log). The ungated run stopped at 146, so the two do not
compare: what the gate does to learning is for a GPU run to measure.
The lift cap is the authors' code as well (``hand_up`` becomes the constant 0.2 once ``lowest >= 0.80``, 0.2 m
above their table top; ``lift_cap: null`` removes it). Why it matters: uncapped, pushing up pays at any height,
and session 16's H100 teachers carried their objects through the goal (0.3 m up) and on out of the workspace:
torus and ellipsoid lifted 0.77 m and 1.13 m at the most on average, and the guard's resets took their
evaluation success from 100% to 76% and from 92% to 72% (docs/results/teachers.json). From 0.2 m up, only R_g and
R_s say where to go.
Both distance thresholds are strict (``<``), as in the paper; the lift gate too (``h > lift_gate``); the cap is
reached at ``h >= lift_cap``, as in the authors' code. ``x_obj`` is
the object body's origin (the frame of its canonical cloud), read from ``body_q``.

Public API
----------
``TERM_NAMES = ("R_d", "f_c", "R_o", "R_l", "R_g", "R_s")``: the columns of ``terms``. Terms are written
without the f_c gating (R_o even when f_c = 1, etc.), so a logger sees each one; the reward applies it. R_l
keeps its lift gate, which is part of its definition.

``RewardParams``: dataclass of weights and thresholds (paper defaults); ``RewardParams(**section)`` from a
config mapping.

``object_low_kernel(world_mask, clouds, world_object, body_q, object_body, low)``, ``dim=(W, LIFT_SPLIT)``:
    low[w, s] = min of the world z of the object's cloud points s, s + LIFT_SPLIT, ... Inputs as in
    kernels/distance.py. A world's 1,024 points are split over LIFT_SPLIT threads: one thread a world left
    16,384 threads on 132 SMs waiting on loads (run 8's profile: 0.17 ms a step, half the distances' time).
    z is the translation's z plus the rotation's third row dotted with the point: 3 FMAs a point, not a full
    rotation.
``object_lift_kernel(world_mask, low, table_top, lift)``, ``dim=W``:
    lift[w] = min over s of low[w, s], minus ``table_top`` [m] (about -0.002 for an object at rest: MuJoCo's
    soft contact lets it sink that far).
``object_lift(clouds, world_object, body_q, object_body, table_top, lift=None, world_mask=None, low=None)
-> lift``; ``low`` (float32 [W, LIFT_SPLIT]) is scratch a caller may keep between calls.

``reward_kernel(...)``, ``dim=W``; inputs:
    world_mask      wp.array(int32)          [W] or [0] worlds to write (0 = skip); [0] = every world
    mean_dist       wp.array(float32)        [W]       mean keypoint distance (distance.py's ``mean``)
    joint_q         wp.array(float32)        [n_coords] Newton's state.joint_q (flat over worlds)
    finger_q_start  wp.array(int32)          [W]       index in joint_q of each world's first finger coord
    finger_q_offset wp.array(int32)          [J]       coord offset from that start, in q_open's order
    q_open          wp.array(float32)        [J]       the opening pose (reference.md's order)
    actions         wp.array2d(float32)      [W, A]    the actions just applied
    lift_index      int                                column of a_z in actions (2)
    lift            wp.array(float32)        [W]       object lift above the table (``object_lift``)
    body_q          wp.array(wp.transform)   [n_bodies] Newton's state.body_q
    object_body     wp.array(int32)          [W]       index in body_q of each world's object
    goal            wp.array(wp.vec3)        [W]       goal position per world [m]
    w_d, w_o, w_l, w_g, goal_offset, w_s, contact_threshold, success_threshold, lift_gate, lift_cap: float
outputs:
    reward          wp.array(float32)        [W]
    terms           wp.array2d(float32)      [W, 6]    TERM_NAMES
    success         wp.array(int32)          [W]       sticky: set to 1 when ||x_obj - x_goal|| <
                                                       success_threshold, never cleared here (the env
                                                       zeroes it on reset)

``compute_rewards(params, mean_dist, joint_q, finger_q_start, finger_q_offset, q_open, actions, body_q,
object_body, goal, success, lift, reward=None, terms=None, lift_index=2, world_mask=None) -> (reward, terms)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import warp as wp

from ugt.kernels.mask import world_mask_or_all, world_skipped

TERM_NAMES = ("R_d", "f_c", "R_o", "R_l", "R_g", "R_s")

Q_OPEN = (
    0.1, 0.0, 0.6, 0.0,  # FF J3..J0
    0.0, 0.0, 0.6, 0.0,  # MF
    -0.1, 0.0, 0.6, 0.0,  # RF
    0.0, -0.2, 0.0, 0.6, 0.0,  # LF J4..J0
    0.0, 1.2, 0.0, -0.2, 0.0,  # TH J4..J0
)  # fmt: skip
"""Opening pose q_open of reference.md (22 finger joints, order FF3..0, MF3..0, RF3..0, LF4..0, TH4..0)."""


@dataclass(frozen=True)
class RewardParams:
    """Weights and thresholds of eq. (1); defaults are the paper's appendix values, plus the authors' goal offset."""

    w_d: float = 1.0
    w_o: float = 0.1
    w_l: float = 0.1
    w_g: float = 2.0
    goal_offset: float = 0.9  # g_0 of R_g (authors' code; 0 = the paper's written form): see the module docstring
    w_s: float = 1.0
    contact_threshold: float = 0.06
    success_threshold: float = 0.05
    lift_gate: float | None = 0.01  # R_l pays once the object is this far up [m] (authors' code); None = ungated
    lift_cap: float | None = 0.2  # from this lift [m] R_l is the constant 2 w_l (authors' code); None = no cap

    def __post_init__(self):
        # Thresholds are distances: a non-positive one would make f_c or R_s constant.
        for name in ("contact_threshold", "success_threshold"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.lift_gate is not None and not self.lift_gate >= 0:
            raise ValueError(f"lift_gate must be >= 0 [m] or null (ungated), got {self.lift_gate}")
        if self.lift_cap is not None and not self.lift_cap > (self.lift_gate or 0.0):
            raise ValueError(f"lift_cap must be above lift_gate ({self.lift_gate}) [m] or null (no cap), "
                             f"got {self.lift_cap}")

    @property
    def lift_gate_value(self) -> float:
        """The gate as the kernel takes it: ungated is -inf, which every finite lift exceeds."""
        return -math.inf if self.lift_gate is None else float(self.lift_gate)

    @property
    def lift_cap_value(self) -> float:
        """The cap as the kernel takes it: no cap is +inf, which no finite lift reaches."""
        return math.inf if self.lift_cap is None else float(self.lift_cap)


LIFT_SPLIT = 8
"""Threads per world in ``object_low_kernel``."""


@wp.kernel
def object_low_kernel(
    world_mask: wp.array(dtype=wp.int32),
    clouds: wp.array2d(dtype=wp.vec3),
    world_object: wp.array(dtype=wp.int32),
    body_q: wp.array(dtype=wp.transform),
    object_body: wp.array(dtype=wp.int32),
    low: wp.array2d(dtype=wp.float32),
):
    w, s = wp.tid()
    if world_skipped(world_mask, w):
        return
    x = body_q[object_body[w]]
    rz = wp.quat_to_matrix(wp.transform_get_rotation(x))[2]  # the rotation's third row: world z = rz . p
    z0 = wp.transform_get_translation(x)[2]
    row = world_object[w]
    best = float(3.4e38)
    for i in range(s, clouds.shape[1], low.shape[1]):
        best = wp.min(best, wp.dot(rz, clouds[row, i]))
    low[w, s] = z0 + best


@wp.kernel
def object_lift_kernel(
    world_mask: wp.array(dtype=wp.int32),
    low: wp.array2d(dtype=wp.float32),
    table_top: float,
    lift: wp.array(dtype=wp.float32),
):
    w = wp.tid()
    if world_skipped(world_mask, w):
        return
    best = float(3.4e38)
    for s in range(low.shape[1]):
        best = wp.min(best, low[w, s])
    lift[w] = best - table_top


@wp.kernel
def reward_kernel(
    world_mask: wp.array(dtype=wp.int32),
    mean_dist: wp.array(dtype=wp.float32),
    joint_q: wp.array(dtype=wp.float32),
    finger_q_start: wp.array(dtype=wp.int32),
    finger_q_offset: wp.array(dtype=wp.int32),
    q_open: wp.array(dtype=wp.float32),
    actions: wp.array2d(dtype=wp.float32),
    lift_index: int,
    lift: wp.array(dtype=wp.float32),
    body_q: wp.array(dtype=wp.transform),
    object_body: wp.array(dtype=wp.int32),
    goal: wp.array(dtype=wp.vec3),
    w_d: float,
    w_o: float,
    w_l: float,
    w_g: float,
    goal_offset: float,
    w_s: float,
    contact_threshold: float,
    success_threshold: float,
    lift_gate: float,
    lift_cap: float,
    reward: wp.array(dtype=wp.float32),
    terms: wp.array2d(dtype=wp.float32),
    success: wp.array(dtype=wp.int32),
):
    w = wp.tid()
    if world_skipped(world_mask, w):
        return
    md = mean_dist[w]
    r_d = -w_d * md
    f_c = float(0.0)
    if md < contact_threshold:
        f_c = 1.0

    q0 = finger_q_start[w]
    s = float(0.0)
    for j in range(q_open.shape[0]):
        e = joint_q[q0 + finger_q_offset[j]] - q_open[j]
        s += e * e
    r_o = -w_o * wp.sqrt(s)

    r_l = float(0.0)
    if lift[w] >= lift_cap:
        r_l = 2.0 * w_l
    elif lift[w] > lift_gate:
        r_l = w_l * (1.0 + actions[w, lift_index])

    gd = wp.length(wp.transform_get_translation(body_q[object_body[w]]) - goal[w])
    r_g = goal_offset - w_g * gd
    r_s = float(0.0)
    if gd < success_threshold:
        r_s = w_s
        success[w] = 1

    reward[w] = r_d + (1.0 - f_c) * r_o + f_c * (r_l + r_g + r_s)
    terms[w, 0] = r_d
    terms[w, 1] = f_c
    terms[w, 2] = r_o
    terms[w, 3] = r_l
    terms[w, 4] = r_g
    terms[w, 5] = r_s


def compute_rewards(
    params: RewardParams,
    mean_dist: wp.array,
    joint_q: wp.array,
    finger_q_start: wp.array,
    finger_q_offset: wp.array,
    q_open: wp.array,
    actions: wp.array,
    body_q: wp.array,
    object_body: wp.array,
    goal: wp.array,
    success: wp.array,
    lift: wp.array,
    reward: wp.array | None = None,
    terms: wp.array | None = None,
    lift_index: int = 2,
    world_mask: wp.array | None = None,
):
    """Reward [W] and its terms [W, 6]; updates the sticky ``success`` flags in place (with ``world_mask``,
    int32 [W], only in the worlds whose entry is non-zero). ``lift`` [W]: ``object_lift``'s output."""
    n_worlds = mean_dist.shape[0]
    dev = mean_dist.device
    if finger_q_offset.shape[0] != q_open.shape[0]:
        raise ValueError(f"finger_q_offset has {finger_q_offset.shape[0]} joints, q_open {q_open.shape[0]}")
    if not 0 <= lift_index < actions.shape[1]:
        raise ValueError(f"lift_index {lift_index} outside the {actions.shape[1]} action columns")
    if lift.shape != (n_worlds,):
        raise ValueError(f"lift has shape {lift.shape}, expected ({n_worlds},)")
    if reward is None:
        reward = wp.empty(n_worlds, dtype=wp.float32, device=dev)
    if terms is None:
        terms = wp.empty((n_worlds, len(TERM_NAMES)), dtype=wp.float32, device=dev)
    p = params
    wp.launch(
        reward_kernel,
        dim=n_worlds,
        inputs=[
            world_mask_or_all(world_mask, n_worlds, dev), mean_dist, joint_q, finger_q_start, finger_q_offset, q_open, actions, int(lift_index),
            lift, body_q, object_body, goal,
            float(p.w_d), float(p.w_o), float(p.w_l), float(p.w_g), float(p.goal_offset), float(p.w_s),
            float(p.contact_threshold), float(p.success_threshold), p.lift_gate_value, p.lift_cap_value,
        ],
        outputs=[reward, terms, success],
        device=dev,
    )  # fmt: skip
    return reward, terms


def object_lift(
    clouds: wp.array,
    world_object: wp.array,
    body_q: wp.array,
    object_body: wp.array,
    table_top: float,
    lift: wp.array | None = None,
    world_mask: wp.array | None = None,
    low: wp.array | None = None,
):
    """Height [W] of each world's lowest object-cloud point above ``table_top`` (with ``world_mask``, int32 [W],
    only the worlds whose entry is non-zero are written). ``low``: float32 [W, LIFT_SPLIT] scratch."""
    n_worlds = world_object.shape[0]
    dev = world_object.device
    if lift is None:
        lift = wp.empty(n_worlds, dtype=wp.float32, device=dev)
    if low is None:
        low = wp.empty((n_worlds, LIFT_SPLIT), dtype=wp.float32, device=dev)
    mask = world_mask_or_all(world_mask, n_worlds, dev)
    wp.launch(object_low_kernel, dim=low.shape, inputs=[mask, clouds, world_object, body_q, object_body],
              outputs=[low], device=dev)
    wp.launch(object_lift_kernel, dim=n_worlds, inputs=[mask, low, float(table_top)], outputs=[lift], device=dev)
    return lift

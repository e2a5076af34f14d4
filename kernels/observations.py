"""Teacher observation assembly (the paper's Table 1, 272-d) and the 29-d time group.

Everything is written into one float32 [W, D] buffer at fixed column offsets, each value clamped to
[-clip, clip] (clip = 5 by default), so the env can hand out torch views per group (``TEACHER_LAYOUT``).

Newton conventions used here (read in newton/_src/sim/state.py of 1.8, unchanged in 1.9):
  * ``body_q`` [n_bodies] wp.transform: body-origin position and quaternion x, y, z, w, world frame.
  * ``body_qd`` [n_bodies] wp.spatial_vector: first three = linear velocity of the body's centre of mass
    (COM, not the body origin), last three = angular velocity, both in the world frame.
  * wrenches (e.g. ``body_f``/``body_parent_f``): first three = force, last three = torque, world frame.
  * worlds made by ``replicate`` (default spacing 0) share the origin: no per-world offset is subtracted.

Column layout (absolute columns of the default 272-d buffer)
------------------------------------------------------------
proprioception (0, 167):
  wrist_pos 0:3         palm body origin [m]
  wrist_rot 3:6         palm orientation as Euler angles x, y, z [rad] with R = Rz(z) Ry(y) Rx(x)
                        (scipy's "xyz"), x and z in (-pi, pi], y in [-pi/2, pi/2]. Isaac Gym's get_euler_xyz
                        has the same angles but wrapped to [0, 2 pi).
  joint_pos 6:28        22 finger angles scaled to [-1, 1] by their limits: (2q - hi - lo) / (hi - lo)
  joint_vel 28:50       22 finger velocities x joint_vel_scale (0.2)
  joint_force 50:72     22 finger joint forces x joint_force_scale (10), from an env-filled dof array
  fingertip_pos 72:87   5 x 3, body origin, fingertip-major (tip 0 xyz, tip 1 xyz, ...)
  fingertip_quat 87:107 5 x 4 (x, y, z, w)
  fingertip_linvel 107:122  5 x 3 (COM velocity, Newton's convention)
  fingertip_angvel 122:137  5 x 3
  fingertip_force 137:152   5 x 3 x wrench_scale (10)
  fingertip_torque 152:167  5 x 3 x wrench_scale (10)
previous_action (167, 24)
object_state (191, 16): object_pos 191:194 (body origin), object_quat 194:198, object_linvel 198:201 (COM),
  object_angvel 201:204 (x obj_angvel_scale 0.2), object_to_goal 204:207 (goal - object_pos)
hand_object_distance (207, 36)
time (243, 29): t * time_scale, then sin(t div_0), cos(t div_0), ..., sin(t div_13), cos(t div_13),
  div_i = exp(2i * -ln(10000) / 28), with t the raw step count (``progress``). NOTE: reference.md gives
  the first entry as the raw step t; with the [-5, 5] clamp a raw t saturates at 5 after five steps,
  so pass time_scale = 1 / T to keep it informative (a config choice; the default 1.0 is the literal one).

Public API
----------
``TEACHER_LAYOUT``: group -> (start, size); ``TEACHER_DIM = 272``; ``SUB_LAYOUT``: the finer
  (start, size) table above (absolute columns); ``TIME_DIM = 29``.
``ObsScales``: dataclass of joint_vel_scale, joint_force_scale, wrench_scale, obj_angvel_scale,
  time_scale, clip.
``obs_kernel(...)``, ``dim=(W, OBS_PARTS)``: thread (w, part) writes one part of row w (palm and joints;
fingertips 0-2; fingertips 3-4 and the previous action; object and time; distances): one thread a row
left a 16,384-world launch with 16,384 threads, each writing 272 values one after another (run 8's
profile: 0.16 ms a step). Inputs:
    world_mask      wp.array(int32)   [W] or [0]  worlds to write (0 = skip); [0] = every world
    body_q          wp.array(wp.transform)       [n_bodies]  Newton's state.body_q
    body_qd         wp.array(wp.spatial_vector)  [n_bodies]  Newton's state.body_qd
    hand_body_start wp.array(int32)   [W]   global index of each world's first hand body
    palm_body       int                     palm's index within one hand
    fingertip_body  wp.array(int32)   [5]   fingertip indices within one hand (FF, MF, RF, LF, TH)
    joint_q         wp.array(float32) [n_coords]  Newton's state.joint_q
    joint_qd        wp.array(float32) [n_dofs]    Newton's state.joint_qd
    joint_force     wp.array(float32) [n_dofs]    per-dof joint force (dof-indexed like joint_qd)
    has_joint_force int                     0: write zeros instead (joint_force may be a 1-element dummy)
    finger_q_start  wp.array(int32)   [W]   index in joint_q of each world's first finger coordinate
    finger_q_offset wp.array(int32)   [J]   coordinate offsets from it, in observation order
    finger_qd_start wp.array(int32)   [W]   index in joint_qd of each world's first finger dof
    finger_qd_offset wp.array(int32)  [J]   dof offsets from it (joint_force uses the same indices)
    q_lower, q_upper wp.array(float32) [J]  finger limits, observation order
    body_wrench     wp.array(wp.spatial_vector) [n_bodies] fingertip sensor wrench (force, torque),
                                            body-indexed like body_q
    has_wrench      int                     0: write zeros (body_wrench may be a 1-element dummy)
    actions         wp.array2d(float32) [W, 24]  previous action
    object_body     wp.array(int32)   [W]   index in body_q of each world's object
    goal            wp.array(wp.vec3) [W]   goal position [m]
    dist            wp.array2d(float32) [W, 36]  keypoint distances (distance.py)
    progress        wp.array(int32)   [W]   step count t of each world
    joint_vel_scale, joint_force_scale, wrench_scale, obj_angvel_scale, time_scale, clip: float
    col_prop, col_act, col_obj, col_dist, col_time: int   group start columns; < 0 skips the group
  output: obs wp.array2d(float32) [W, D], D >= the last written column.
``assemble_teacher_obs(obs, *, body_q, body_qd, hand_body_start, palm_body, fingertip_body, joint_q,
  joint_qd, finger_q_start, finger_q_offset, finger_qd_start, finger_qd_offset, q_lower, q_upper, actions,
  object_body, goal, dist, progress, joint_force=None, body_wrench=None, scales=ObsScales(),
  layout=TEACHER_LAYOUT, world_mask=None)``: launches obs_kernel (groups missing from ``layout`` are skipped).
``time_embedding_kernel(progress, time_scale, clip, out [W, 29])`` and ``time_embedding(progress,
  out=None, time_scale=1.0, clip=5.0)``: the time group alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import warp as wp

from ugt.kernels.mask import world_mask_or_all, world_skipped

N_FINGERTIPS = 5
N_FINGER_JOINTS = 22
TIME_DIM = 29

TEACHER_LAYOUT: dict[str, tuple[int, int]] = {
    "proprioception": (0, 167),
    "previous_action": (167, 24),
    "object_state": (191, 16),
    "hand_object_distance": (207, 36),
    "time": (243, TIME_DIM),
}
TEACHER_DIM = 272

SUB_LAYOUT: dict[str, tuple[int, int]] = {
    "wrist_pos": (0, 3),
    "wrist_rot": (3, 3),
    "joint_pos": (6, 22),
    "joint_vel": (28, 22),
    "joint_force": (50, 22),
    "fingertip_pos": (72, 15),
    "fingertip_quat": (87, 20),
    "fingertip_linvel": (107, 15),
    "fingertip_angvel": (122, 15),
    "fingertip_force": (137, 15),
    "fingertip_torque": (152, 15),
    "object_pos": (191, 3),
    "object_quat": (194, 4),
    "object_linvel": (198, 3),
    "object_angvel": (201, 3),
    "object_to_goal": (204, 3),
}

# Offsets inside the proprioception group (relative to col_prop); they follow SUB_LAYOUT.
_P_JPOS, _P_JVEL, _P_JF = 6, 28, 50
_P_FPOS, _P_FQUAT, _P_FLIN, _P_FANG, _P_FF, _P_FT = 72, 87, 107, 122, 137, 152

_NEG_LOG_1E4_OVER_28 = -math.log(10000.0) / 28.0


@dataclass(frozen=True)
class ObsScales:
    """Observation scales of the reference implementation (reference.md) and the clamp."""

    joint_vel_scale: float = 0.2
    joint_force_scale: float = 10.0
    wrench_scale: float = 10.0
    obj_angvel_scale: float = 0.2
    time_scale: float = 1.0
    clip: float = 5.0


@wp.func
def quat_to_euler_xyz(q: wp.quat) -> wp.vec3:
    """Euler angles (x, y, z) with R = Rz(z) Ry(y) Rx(x), for a unit quaternion stored x, y, z, w."""
    x = q[0]
    y = q[1]
    z = q[2]
    w = q[3]
    roll = wp.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = wp.asin(wp.clamp(2.0 * (w * y - z * x), -1.0, 1.0))  # clamp: rounding may exceed 1
    yaw = wp.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return wp.vec3(roll, pitch, yaw)


@wp.func
def put(obs: wp.array2d(dtype=wp.float32), w: int, col: int, v: float, clip: float):
    obs[w, col] = wp.clamp(v, -clip, clip)


@wp.func
def put3(obs: wp.array2d(dtype=wp.float32), w: int, col: int, v: wp.vec3, clip: float):
    for i in range(3):
        obs[w, col + i] = wp.clamp(v[i], -clip, clip)


@wp.func
def put_time(obs: wp.array2d(dtype=wp.float32), w: int, col: int, step: int, time_scale: float, clip: float):
    t = float(step)
    put(obs, w, col, t * time_scale, clip)
    for i in range(14):
        div = wp.exp(float(2 * i) * _NEG_LOG_1E4_OVER_28)
        put(obs, w, col + 1 + 2 * i, wp.sin(t * div), clip)
        put(obs, w, col + 2 + 2 * i, wp.cos(t * div), clip)


@wp.kernel
def time_embedding_kernel(
    progress: wp.array(dtype=wp.int32),
    time_scale: float,
    clip: float,
    out: wp.array2d(dtype=wp.float32),
):
    w = wp.tid()
    put_time(out, w, 0, progress[w], time_scale, clip)


OBS_PARTS = 5
"""Threads per world in ``obs_kernel`` (the parts above)."""


@wp.kernel
def obs_kernel(
    world_mask: wp.array(dtype=wp.int32),
    body_q: wp.array(dtype=wp.transform),
    body_qd: wp.array(dtype=wp.spatial_vector),
    hand_body_start: wp.array(dtype=wp.int32),
    palm_body: int,
    fingertip_body: wp.array(dtype=wp.int32),
    joint_q: wp.array(dtype=wp.float32),
    joint_qd: wp.array(dtype=wp.float32),
    joint_force: wp.array(dtype=wp.float32),
    has_joint_force: int,
    finger_q_start: wp.array(dtype=wp.int32),
    finger_q_offset: wp.array(dtype=wp.int32),
    finger_qd_start: wp.array(dtype=wp.int32),
    finger_qd_offset: wp.array(dtype=wp.int32),
    q_lower: wp.array(dtype=wp.float32),
    q_upper: wp.array(dtype=wp.float32),
    body_wrench: wp.array(dtype=wp.spatial_vector),
    has_wrench: int,
    actions: wp.array2d(dtype=wp.float32),
    object_body: wp.array(dtype=wp.int32),
    goal: wp.array(dtype=wp.vec3),
    dist: wp.array2d(dtype=wp.float32),
    progress: wp.array(dtype=wp.int32),
    joint_vel_scale: float,
    joint_force_scale: float,
    wrench_scale: float,
    obj_angvel_scale: float,
    time_scale: float,
    clip: float,
    col_prop: int,
    col_act: int,
    col_obj: int,
    col_dist: int,
    col_time: int,
    obs: wp.array2d(dtype=wp.float32),
):
    w, part = wp.tid()
    if world_skipped(world_mask, w):
        return
    hb = hand_body_start[w]
    c = col_prop
    n_tips = fingertip_body.shape[0]
    tip_split = (n_tips + 1) // 2

    if part == 0 and col_prop >= 0:
        palm = body_q[hb + palm_body]
        put3(obs, w, c, wp.transform_get_translation(palm), clip)
        put3(obs, w, c + 3, quat_to_euler_xyz(wp.transform_get_rotation(palm)), clip)

        q0 = finger_q_start[w]
        d0 = finger_qd_start[w]
        for j in range(finger_q_offset.shape[0]):
            lo = q_lower[j]
            hi = q_upper[j]
            span = hi - lo
            qs = float(0.0)
            if span > 0.0:  # a locked joint (hi == lo) reads 0 instead of dividing by zero
                qs = (2.0 * joint_q[q0 + finger_q_offset[j]] - hi - lo) / span
            put(obs, w, c + _P_JPOS + j, qs, clip)
            di = d0 + finger_qd_offset[j]
            put(obs, w, c + _P_JVEL + j, joint_qd[di] * joint_vel_scale, clip)
            f = float(0.0)
            if has_joint_force != 0:
                f = joint_force[di] * joint_force_scale
            put(obs, w, c + _P_JF + j, f, clip)

    if (part == 1 or part == 2) and col_prop >= 0:
        tip_lo = 0
        tip_hi = tip_split
        if part == 2:
            tip_lo = tip_split
            tip_hi = n_tips
        for i in range(tip_lo, tip_hi):
            b = hb + fingertip_body[i]
            x = body_q[b]
            v = body_qd[b]
            put3(obs, w, c + _P_FPOS + 3 * i, wp.transform_get_translation(x), clip)
            rq = wp.transform_get_rotation(x)
            for k in range(4):
                put(obs, w, c + _P_FQUAT + 4 * i + k, rq[k], clip)
            put3(obs, w, c + _P_FLIN + 3 * i, wp.spatial_top(v), clip)
            put3(obs, w, c + _P_FANG + 3 * i, wp.spatial_bottom(v), clip)
            fw = wp.spatial_vector()
            if has_wrench != 0:
                fw = body_wrench[b] * wrench_scale
            put3(obs, w, c + _P_FF + 3 * i, wp.spatial_top(fw), clip)
            put3(obs, w, c + _P_FT + 3 * i, wp.spatial_bottom(fw), clip)

    if part == 2 and col_act >= 0:
        for j in range(actions.shape[1]):
            put(obs, w, col_act + j, actions[w, j], clip)

    if part == 3 and col_obj >= 0:
        ob = object_body[w]
        xo = body_q[ob]
        vo = body_qd[ob]
        po = wp.transform_get_translation(xo)
        ro = wp.transform_get_rotation(xo)
        put3(obs, w, col_obj, po, clip)
        for k in range(4):
            put(obs, w, col_obj + 3 + k, ro[k], clip)
        put3(obs, w, col_obj + 7, wp.spatial_top(vo), clip)
        put3(obs, w, col_obj + 10, wp.spatial_bottom(vo) * obj_angvel_scale, clip)
        put3(obs, w, col_obj + 13, goal[w] - po, clip)

    if part == 4 and col_dist >= 0:
        for k in range(dist.shape[1]):
            put(obs, w, col_dist + k, dist[w, k], clip)

    if part == 3 and col_time >= 0:
        put_time(obs, w, col_time, progress[w], time_scale, clip)


def _col(layout: dict[str, tuple[int, int]], name: str) -> int:
    return layout[name][0] if name in layout else -1


def assemble_teacher_obs(
    obs: wp.array,
    *,
    body_q: wp.array,
    body_qd: wp.array,
    hand_body_start: wp.array,
    palm_body: int,
    fingertip_body: wp.array,
    joint_q: wp.array,
    joint_qd: wp.array,
    finger_q_start: wp.array,
    finger_q_offset: wp.array,
    finger_qd_start: wp.array,
    finger_qd_offset: wp.array,
    q_lower: wp.array,
    q_upper: wp.array,
    actions: wp.array,
    object_body: wp.array,
    goal: wp.array,
    dist: wp.array,
    progress: wp.array,
    joint_force: wp.array | None = None,
    body_wrench: wp.array | None = None,
    scales: ObsScales = ObsScales(),
    layout: dict[str, tuple[int, int]] = TEACHER_LAYOUT,
    world_mask: wp.array | None = None,
) -> wp.array:
    """Fill ``obs`` [W, D] with the groups named in ``layout`` (with ``world_mask``, int32 [W], only the
    rows of the worlds whose entry is non-zero); see the module docstring."""
    dev = obs.device
    n_worlds = obs.shape[0]
    n_j = finger_q_offset.shape[0]
    for name, arr in (("finger_qd_offset", finger_qd_offset), ("q_lower", q_lower), ("q_upper", q_upper)):
        if arr.shape[0] != n_j:
            raise ValueError(f"{name} has {arr.shape[0]} entries, finger_q_offset {n_j}")
    # Each group must fit its declared width, or it would spill into the next one.
    widths = {
        "proprioception": _P_FT + 3 * fingertip_body.shape[0],
        "previous_action": actions.shape[1],
        "object_state": 16,
        "hand_object_distance": dist.shape[1],
        "time": TIME_DIM,
    }
    for name, (start, size) in layout.items():
        if name not in widths:
            raise ValueError(f"unknown observation group '{name}' (known: {', '.join(widths)})")
        if widths[name] != size:
            raise ValueError(f"group '{name}' writes {widths[name]} columns but the layout gives {size}")
        if start + size > obs.shape[1]:
            raise ValueError(f"group '{name}' ends at column {start + size}, obs has {obs.shape[1]}")
    if fingertip_body.shape[0] != N_FINGERTIPS or n_j != N_FINGER_JOINTS:
        # The proprioception offsets (SUB_LAYOUT) assume 5 fingertips and 22 joints.
        if "proprioception" in layout:
            raise ValueError(f"proprioception needs {N_FINGERTIPS} fingertips and {N_FINGER_JOINTS} joints")
    dummy_f = wp.zeros(1, dtype=wp.float32, device=dev) if joint_force is None else joint_force
    dummy_w = wp.zeros(1, dtype=wp.spatial_vector, device=dev) if body_wrench is None else body_wrench
    s = scales
    wp.launch(
        obs_kernel,
        dim=(n_worlds, OBS_PARTS),
        inputs=[
            world_mask_or_all(world_mask, n_worlds, dev), body_q, body_qd, hand_body_start, int(palm_body), fingertip_body,
            joint_q, joint_qd, dummy_f, int(joint_force is not None),
            finger_q_start, finger_q_offset, finger_qd_start, finger_qd_offset, q_lower, q_upper,
            dummy_w, int(body_wrench is not None),
            actions, object_body, goal, dist, progress,
            float(s.joint_vel_scale), float(s.joint_force_scale), float(s.wrench_scale),
            float(s.obj_angvel_scale), float(s.time_scale), float(s.clip),
            _col(layout, "proprioception"), _col(layout, "previous_action"), _col(layout, "object_state"),
            _col(layout, "hand_object_distance"), _col(layout, "time"),
        ],
        outputs=[obs],
        device=dev,
    )  # fmt: skip
    return obs


def time_embedding(
    progress: wp.array, out: wp.array | None = None, time_scale: float = 1.0, clip: float = 5.0
) -> wp.array:
    """The 29-d time group [W, 29] for step counts ``progress`` [W] (int32)."""
    if out is None:
        out = wp.empty((progress.shape[0], TIME_DIM), dtype=wp.float32, device=progress.device)
    wp.launch(
        time_embedding_kernel,
        dim=progress.shape[0],
        inputs=[progress, float(time_scale), float(clip)],
        outputs=[out],
        device=progress.device,
    )
    return out

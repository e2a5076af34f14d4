"""Warp kernels of the grasp physics: action sanitising, wrist wrench + finger targets, NaN guard, reset.

All kernels run one thread per world and work on flat Newton arrays through per-world index tables
built once by :mod:`ugt.sim.scene` (palm/object body, coordinate starts, actuated-joint coordinates),
so they are the same on CPU and CUDA and can be captured in a CUDA graph.
"""

from __future__ import annotations

import warp as wp

# Guard flag bits (Scene.flags): why a world must be reset.
FLAG_NONFINITE = 1  # a body pose or velocity is NaN/inf
FLAG_SPEED = 2  # palm or object faster than the bound (an explosion in progress)
FLAG_FAR = 4  # palm or object left the workspace box


@wp.kernel
def sanitize_actions(
    actions_in: wp.array2d[wp.float32],
    actions_out: wp.array2d[wp.float32],
    bad_count: wp.array[wp.int32],
):
    """NaN/inf -> 0, clamp to [-1, 1]; count the non-finite or out-of-range entries of each world."""
    w = wp.tid()
    n = int(0)
    for i in range(actions_in.shape[1]):
        a = actions_in[w, i]
        if not wp.isfinite(a):
            a = 0.0
            n += 1
        elif a > 1.0 or a < -1.0:
            a = wp.clamp(a, -1.0, 1.0)
            n += 1
        actions_out[w, i] = a
    bad_count[w] = n


@wp.kernel
def apply_actions(
    actions: wp.array2d[wp.float32],
    palm_body: wp.array[wp.int32],
    target_coord: wp.array2d[wp.int32],
    target_lo: wp.array[wp.float32],
    target_hi: wp.array[wp.float32],
    force_scale: float,
    torque_scale: float,
    body_f_a: wp.array[wp.spatial_vector],
    body_f_b: wp.array[wp.spatial_vector],
    joint_target_q: wp.array[wp.float32],
):
    """a[0:3] -> palm force, a[3:6] -> palm torque (world frame, at the palm COM); a[6:] -> finger targets.

    The wrench goes into both states' body_f because the substep loop swaps states: whichever is the
    input of a substep carries the same wrench (a zero-order hold over the control step).
    """
    w = wp.tid()
    f = wp.vec3(actions[w, 0], actions[w, 1], actions[w, 2]) * force_scale
    t = wp.vec3(actions[w, 3], actions[w, 4], actions[w, 5]) * torque_scale
    wrench = wp.spatial_vector(f, t)
    b = palm_body[w]
    body_f_a[b] = wrench
    body_f_b[b] = wrench
    for k in range(target_coord.shape[1]):
        lo = target_lo[k]
        hi = target_hi[k]
        q = lo + (actions[w, 6 + k] + 1.0) * 0.5 * (hi - lo)
        joint_target_q[target_coord[w, k]] = wp.clamp(q, lo, hi)


@wp.kernel
def guard_worlds(
    body_q: wp.array[wp.transform],
    body_qd: wp.array[wp.spatial_vector],
    first_body: wp.array[wp.int32],
    bodies_per_world: int,
    palm_body: wp.array[wp.int32],
    obj_body: wp.array[wp.int32],
    max_palm_speed: float,
    max_obj_speed: float,
    max_dist: float,
    flags: wp.array[wp.int32],
):
    """OR this control step's findings into flags[w] (the caller clears flags after resetting)."""
    w = wp.tid()
    f = int(0)
    b0 = first_body[w]
    for i in range(bodies_per_world):
        x = body_q[b0 + i]
        v = body_qd[b0 + i]
        p = wp.transform_get_translation(x)
        r = wp.transform_get_rotation(x)
        ok = wp.isfinite(p) and wp.isfinite(r[0]) and wp.isfinite(r[1]) and wp.isfinite(r[2]) and wp.isfinite(r[3])
        if not (ok and wp.isfinite(wp.spatial_top(v)) and wp.isfinite(wp.spatial_bottom(v))):
            f = f | 1
    if f == 0:
        vp = wp.length(wp.spatial_top(body_qd[palm_body[w]]))
        vo = wp.length(wp.spatial_top(body_qd[obj_body[w]]))
        if vp > max_palm_speed or vo > max_obj_speed:
            f = f | 2
        pp = wp.transform_get_translation(body_q[palm_body[w]])
        po = wp.transform_get_translation(body_q[obj_body[w]])
        # Workspace: a box of half-size max_dist around the table centre (x, y) and z in [0, 0.6 + 2*max_dist]
        if wp.max(wp.abs(pp[0]), wp.abs(pp[1])) > max_dist or wp.max(wp.abs(po[0]), wp.abs(po[1])) > max_dist:
            f = f | 4
        if pp[2] < 0.0 or po[2] < 0.0 or pp[2] > 0.6 + 2.0 * max_dist or po[2] > 0.6 + 2.0 * max_dist:
            f = f | 4
    flags[w] = flags[w] | f


@wp.kernel
def reset_worlds(
    mask: wp.array[wp.int32],
    hand_coord_start: wp.array[wp.int32],
    hand_dof_start: wp.array[wp.int32],
    obj_coord_start: wp.array[wp.int32],
    obj_dof_start: wp.array[wp.int32],
    hand_q: wp.array[wp.float32],
    hand_dofs: int,
    obj_pose: wp.array2d[wp.float32],
    target_coord: wp.array2d[wp.int32],
    target_start: wp.array2d[wp.float32],
    palm_body: wp.array[wp.int32],
    joint_q: wp.array[wp.float32],
    joint_qd: wp.array[wp.float32],
    joint_target_q: wp.array[wp.float32],
    body_f_a: wp.array[wp.spatial_vector],
    body_f_b: wp.array[wp.spatial_vector],
    flags: wp.array[wp.int32],
):
    """For worlds with mask[w] != 0: hand to its start coordinates, object to obj_pose[w], zero velocities."""
    w = wp.tid()
    if mask[w] == 0:
        return
    hc = hand_coord_start[w]
    for i in range(hand_q.shape[0]):
        joint_q[hc + i] = hand_q[i]
    hd = hand_dof_start[w]
    for i in range(hand_dofs):
        joint_qd[hd + i] = 0.0
    oc = obj_coord_start[w]
    for i in range(7):
        joint_q[oc + i] = obj_pose[w, i]
    od = obj_dof_start[w]
    for i in range(6):
        joint_qd[od + i] = 0.0
    for k in range(target_coord.shape[1]):
        joint_target_q[target_coord[w, k]] = target_start[w, k]
    zero = wp.spatial_vector()
    body_f_a[palm_body[w]] = zero
    body_f_b[palm_body[w]] = zero
    flags[w] = 0


@wp.kernel
def world_mask_to_articulations(
    world_mask: wp.array[wp.int32],
    articulation_world: wp.array[wp.int32],
    out: wp.array[wp.bool],
):
    """Articulation mask for eval_fk from a per-world mask."""
    a = wp.tid()
    w = articulation_world[a]
    out[a] = w >= 0 and world_mask[w] != 0

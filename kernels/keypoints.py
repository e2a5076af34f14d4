"""Hand keypoints in the world frame.

Conventions (Newton 1.8, unchanged in 1.9): ``state.body_q`` is a flat ``wp.array(dtype=wp.transform)`` over the bodies of all
worlds; a transform is (p, q) with the quaternion stored x, y, z, w. Worlds built with
``ModelBuilder.replicate`` (default spacing 0) all sit at the origin, so world-frame positions need no
per-world offset.

Public API
----------
``keypoints_kernel(world_mask, body_q, kp_body, kp_offset, hand_body_start, out)``, launched with ``dim=(W, K)``:
    world_mask      wp.array(dtype=wp.int32)      [W] or [0]  worlds to write (0 = skip); [0] = every world
    body_q          wp.array(dtype=wp.transform)  [n_bodies]  all worlds' body poses (Newton's state.body_q)
    kp_body         wp.array(dtype=wp.int32)      [K]         body index *within one hand* of each keypoint
    kp_offset       wp.array(dtype=wp.vec3)       [K]         keypoint position in that body's frame [m]
    hand_body_start wp.array(dtype=wp.int32)      [W]         global index of each world's first hand body
    out             wp.array2d(dtype=wp.vec3)     [W, K]      keypoints in the world frame [m]

``compute_keypoints(body_q, kp_body, kp_offset, hand_body_start, out=None, world_mask=None) -> [W, K] vec3``
    launches it on ``body_q.device``; allocates ``out`` when not given.
K is 36 for the paper's hand points but nothing here depends on it.
"""

from __future__ import annotations

import warp as wp

from ugt.kernels.mask import world_mask_or_all, world_skipped


@wp.kernel
def keypoints_kernel(
    world_mask: wp.array(dtype=wp.int32),
    body_q: wp.array(dtype=wp.transform),
    kp_body: wp.array(dtype=wp.int32),
    kp_offset: wp.array(dtype=wp.vec3),
    hand_body_start: wp.array(dtype=wp.int32),
    out: wp.array2d(dtype=wp.vec3),
):
    w, k = wp.tid()
    if world_skipped(world_mask, w):
        return
    b = hand_body_start[w] + kp_body[k]
    out[w, k] = wp.transform_point(body_q[b], kp_offset[k])


def compute_keypoints(
    body_q: wp.array,
    kp_body: wp.array,
    kp_offset: wp.array,
    hand_body_start: wp.array,
    out: wp.array | None = None,
    world_mask: wp.array | None = None,
) -> wp.array:
    """World-frame keypoints [W, K] (vec3) of every world's hand; see the module docstring."""
    n_worlds = hand_body_start.shape[0]
    n_kp = kp_body.shape[0]
    if kp_offset.shape[0] != n_kp:
        raise ValueError(f"kp_body has {n_kp} entries but kp_offset has {kp_offset.shape[0]}")
    if out is None:
        out = wp.empty((n_worlds, n_kp), dtype=wp.vec3, device=body_q.device)
    elif out.shape != (n_worlds, n_kp):
        raise ValueError(f"out must have shape {(n_worlds, n_kp)}, got {out.shape}")
    wp.launch(
        keypoints_kernel,
        dim=(n_worlds, n_kp),
        inputs=[world_mask_or_all(world_mask, n_worlds, body_q.device), body_q, kp_body, kp_offset, hand_body_start],
        outputs=[out],
        device=body_q.device,
    )
    return out

"""Distance from each hand keypoint to the nearest point of the object's point cloud.

Two settings share one kernel core (``nearest_sq`` / ``nearest_sq4``, a brute-force loop over the cloud):

* state (teachers): one canonical cloud per object, in the object's body frame, shared by every world that
  uses that object. Each keypoint is moved into the object frame once (inverse pose) rather than moving
  all P cloud points into the world frame.
* vision (students): one partial cloud per world, already in the world frame, of which only the first
  ``n_valid[w]`` points are meaningful (the rest is never read, so it may hold garbage). A world with
  ``n_valid = 0`` gets ``empty_value`` (default ``EMPTY_DISTANCE`` = 10 m: finite, far beyond the 1 m
  table, and it saturates the [-5, 5] observation clamp), never inf or NaN.

Two thread layouts, both benchmarked (``tools/bench_kernels.py``, docs/results/bench_kernels.json; H100,
16,384 worlds x 36 keypoints x 1,024 points, one object; torch cdist + min took 8.3 ms):
  ``"simple"``   one thread per (world, keypoint), ``dim=(W, K)``: 0.36 ms (23x); partial clouds 0.53 ms.
  ``"blocked"``  (default) one thread per (world, 4 keypoints), ``dim=(W, ceil(K/4))``: each cloud point is
                 loaded once for four distances (a quarter of the loads per distance):
                 0.27 ms (31x); partial clouds 0.36 ms.
Times include the per-world mean and the host launch (~0.02 ms; GPU-only events: 0.24 / 0.33 ms).
Neighbouring threads are the same world's keypoints, so a warp reads the same cloud point at the same time
(a broadcast load that stays in L1); no shared-memory tiling was needed to meet the 0.4 ms target.

Public API
----------
``object_distance_kernel(world_mask, keypoints, clouds, world_object, body_q, object_body, dist)``, ``dim=(W, K)``:
    world_mask   wp.array(dtype=wp.int32)      [W] or [0]    worlds to write (0 = skip); [0] = every world
                                                             (kernels/mask.py)
    keypoints    wp.array2d(dtype=wp.vec3)     [W, K]        world frame [m]
    clouds       wp.array2d(dtype=wp.vec3)     [n_obj, P]    canonical clouds in the object body frame [m]
    world_object wp.array(dtype=wp.int32)      [W]           row of ``clouds`` used by each world
    body_q       wp.array(dtype=wp.transform)  [n_bodies]    body poses (Newton's state.body_q), or any
                                                             [W] array of object poses
    object_body  wp.array(dtype=wp.int32)      [W]           index into body_q of each world's object
                                                             (pass arange(W) with a [W] pose array)
    dist         wp.array2d(dtype=wp.float32)  [W, K]        out: nearest-point distance [m]

``partial_distance_kernel(keypoints, clouds, n_valid, empty_value, dist)``, ``dim=(W, K)``:
    clouds       wp.array2d(dtype=wp.vec3)     [W, P]        world-frame partial clouds [m]
    n_valid      wp.array(dtype=wp.int32)      [W]           valid points per world (clamped to [0, P])
    empty_value  float                                       distance written when n_valid <= 0

``object_distance4_kernel`` / ``partial_distance4_kernel``: the same arguments, ``dim=(W, ceil(K/4))``.

``row_mean_kernel(world_mask, dist, mean)``, ``dim=W``: mean over the K columns, float32 [W].

Wrappers (launch on the keypoints' device, allocate outputs when not given, return ``(dist, mean)``;
``mean`` is None when ``with_mean=False``; ``variant`` is "blocked" or "simple"):
    ``object_distance(keypoints, clouds, world_object, body_q, object_body, dist=None, mean=None,
                      with_mean=True, variant="blocked", world_mask=None)``
    ``partial_distance(keypoints, clouds, n_valid, empty_value=EMPTY_DISTANCE, dist=None, mean=None,
                       with_mean=True, variant="blocked")``
Precision: float32 throughout; against a float64 reference the error was <= 2e-7 m on the GPU benchmark.
"""

from __future__ import annotations

import warp as wp

from ugt.kernels.mask import world_mask_or_all, world_skipped

EMPTY_DISTANCE = 10.0
"""Distance [m] reported for a partial cloud with no valid point (see the module docstring)."""


@wp.func
def nearest_sq(cloud: wp.array2d(dtype=wp.vec3), row: int, n: int, p: wp.vec3) -> float:
    """Squared distance from p to the nearest of cloud[row, 0:n]; 3.4e38 when n <= 0."""
    best = float(3.4e38)
    for i in range(n):
        d = cloud[row, i] - p
        best = wp.min(best, wp.dot(d, d))
    return best


@wp.func
def nearest_sq4(
    cloud: wp.array2d(dtype=wp.vec3), row: int, n: int, p0: wp.vec3, p1: wp.vec3, p2: wp.vec3, p3: wp.vec3
) -> wp.vec4:
    """nearest_sq for four query points at once: each cloud point is loaded once for four distances."""
    b0 = float(3.4e38)
    b1 = float(3.4e38)
    b2 = float(3.4e38)
    b3 = float(3.4e38)
    for i in range(n):
        c = cloud[row, i]
        d0 = c - p0
        d1 = c - p1
        d2 = c - p2
        d3 = c - p3
        b0 = wp.min(b0, wp.dot(d0, d0))
        b1 = wp.min(b1, wp.dot(d1, d1))
        b2 = wp.min(b2, wp.dot(d2, d2))
        b3 = wp.min(b3, wp.dot(d3, d3))
    return wp.vec4(b0, b1, b2, b3)


@wp.kernel
def object_distance4_kernel(
    world_mask: wp.array(dtype=wp.int32),
    keypoints: wp.array2d(dtype=wp.vec3),
    clouds: wp.array2d(dtype=wp.vec3),
    world_object: wp.array(dtype=wp.int32),
    body_q: wp.array(dtype=wp.transform),
    object_body: wp.array(dtype=wp.int32),
    dist: wp.array2d(dtype=wp.float32),
):
    # dim=(W, ceil(K/4)): thread g owns keypoints 4g..4g+3 (the last group repeats K-1 where K % 4 != 0).
    w, g = wp.tid()
    if world_skipped(world_mask, w):
        return
    kmax = keypoints.shape[1] - 1
    x_inv = wp.transform_inverse(body_q[object_body[w]])
    k0 = 4 * g
    p0 = wp.transform_point(x_inv, keypoints[w, wp.min(k0, kmax)])
    p1 = wp.transform_point(x_inv, keypoints[w, wp.min(k0 + 1, kmax)])
    p2 = wp.transform_point(x_inv, keypoints[w, wp.min(k0 + 2, kmax)])
    p3 = wp.transform_point(x_inv, keypoints[w, wp.min(k0 + 3, kmax)])
    b = nearest_sq4(clouds, world_object[w], clouds.shape[1], p0, p1, p2, p3)
    for j in range(4):
        if k0 + j <= kmax:
            dist[w, k0 + j] = wp.sqrt(b[j])


@wp.kernel
def object_distance_kernel(
    world_mask: wp.array(dtype=wp.int32),
    keypoints: wp.array2d(dtype=wp.vec3),
    clouds: wp.array2d(dtype=wp.vec3),
    world_object: wp.array(dtype=wp.int32),
    body_q: wp.array(dtype=wp.transform),
    object_body: wp.array(dtype=wp.int32),
    dist: wp.array2d(dtype=wp.float32),
):
    w, k = wp.tid()
    if world_skipped(world_mask, w):
        return
    # One inverse transform per keypoint instead of P forward transforms of the cloud.
    x_inv = wp.transform_inverse(body_q[object_body[w]])
    p = wp.transform_point(x_inv, keypoints[w, k])
    dist[w, k] = wp.sqrt(nearest_sq(clouds, world_object[w], clouds.shape[1], p))


@wp.kernel
def partial_distance_kernel(
    keypoints: wp.array2d(dtype=wp.vec3),
    clouds: wp.array2d(dtype=wp.vec3),
    n_valid: wp.array(dtype=wp.int32),
    empty_value: float,
    dist: wp.array2d(dtype=wp.float32),
):
    w, k = wp.tid()
    n = wp.min(n_valid[w], clouds.shape[1])  # a count above P must not read past the row
    if n <= 0:
        dist[w, k] = empty_value
    else:
        dist[w, k] = wp.sqrt(nearest_sq(clouds, w, n, keypoints[w, k]))


@wp.kernel
def partial_distance4_kernel(
    keypoints: wp.array2d(dtype=wp.vec3),
    clouds: wp.array2d(dtype=wp.vec3),
    n_valid: wp.array(dtype=wp.int32),
    empty_value: float,
    dist: wp.array2d(dtype=wp.float32),
):
    # dim=(W, ceil(K/4)), as object_distance4_kernel.
    w, g = wp.tid()
    kmax = keypoints.shape[1] - 1
    n = wp.min(n_valid[w], clouds.shape[1])
    k0 = 4 * g
    b = wp.vec4(0.0)
    if n > 0:
        b = nearest_sq4(
            clouds,
            w,
            n,
            keypoints[w, wp.min(k0, kmax)],
            keypoints[w, wp.min(k0 + 1, kmax)],
            keypoints[w, wp.min(k0 + 2, kmax)],
            keypoints[w, wp.min(k0 + 3, kmax)],
        )
    for j in range(4):
        if k0 + j <= kmax:
            if n > 0:
                dist[w, k0 + j] = wp.sqrt(b[j])
            else:
                dist[w, k0 + j] = empty_value


@wp.kernel
def row_mean_kernel(
    world_mask: wp.array(dtype=wp.int32), dist: wp.array2d(dtype=wp.float32), mean: wp.array(dtype=wp.float32)
):
    # A second small launch instead of atomics: deterministic, and no zeroing pass needed.
    w = wp.tid()
    if world_skipped(world_mask, w):
        return
    s = float(0.0)
    for k in range(dist.shape[1]):
        s += dist[w, k]
    mean[w] = s / float(dist.shape[1])


def _outputs(keypoints: wp.array, dist, mean, with_mean: bool):
    n_worlds, n_kp = keypoints.shape
    dev = keypoints.device
    if dist is None:
        dist = wp.empty((n_worlds, n_kp), dtype=wp.float32, device=dev)
    elif dist.shape != (n_worlds, n_kp):
        raise ValueError(f"dist must have shape {(n_worlds, n_kp)}, got {dist.shape}")
    if with_mean and mean is None:
        mean = wp.empty(n_worlds, dtype=wp.float32, device=dev)
    return dist, mean


def _pick(variant: str, keypoints: wp.array, simple, blocked):
    n_worlds, n_kp = keypoints.shape
    if variant == "simple":
        return simple, (n_worlds, n_kp)
    if variant == "blocked":
        return blocked, (n_worlds, (n_kp + 3) // 4)
    raise ValueError(f"unknown distance variant '{variant}' (choose simple or blocked)")


def _launch_mean(dist: wp.array, mean, world_mask: wp.array):
    if mean is not None:
        wp.launch(row_mean_kernel, dim=dist.shape[0], inputs=[world_mask, dist], outputs=[mean], device=dist.device)


def object_distance(
    keypoints: wp.array,
    clouds: wp.array,
    world_object: wp.array,
    body_q: wp.array,
    object_body: wp.array,
    dist: wp.array | None = None,
    mean: wp.array | None = None,
    with_mean: bool = True,
    variant: str = "blocked",
    world_mask: wp.array | None = None,
):
    """Nearest-point distances [W, K] to each world's canonical object cloud, and their mean [W]; with
    ``world_mask`` (int32 [W]) only the worlds whose entry is non-zero are written."""
    dist, mean = _outputs(keypoints, dist, mean, with_mean)
    world_mask = world_mask_or_all(world_mask, keypoints.shape[0], keypoints.device)
    kernel, dim = _pick(variant, keypoints, object_distance_kernel, object_distance4_kernel)
    wp.launch(
        kernel,
        dim=dim,
        inputs=[world_mask, keypoints, clouds, world_object, body_q, object_body],
        outputs=[dist],
        device=keypoints.device,
    )
    _launch_mean(dist, mean, world_mask)
    return dist, mean


def partial_distance(
    keypoints: wp.array,
    clouds: wp.array,
    n_valid: wp.array,
    empty_value: float = EMPTY_DISTANCE,
    dist: wp.array | None = None,
    mean: wp.array | None = None,
    with_mean: bool = True,
    variant: str = "blocked",
):
    """Nearest-point distances [W, K] to each world's partial world-frame cloud, and their mean [W]."""
    if clouds.shape[0] != keypoints.shape[0]:
        raise ValueError(f"partial clouds need one row per world: {clouds.shape[0]} rows, {keypoints.shape[0]} worlds")
    dist, mean = _outputs(keypoints, dist, mean, with_mean)
    kernel, dim = _pick(variant, keypoints, partial_distance_kernel, partial_distance4_kernel)
    wp.launch(
        kernel,
        dim=dim,
        inputs=[keypoints, clouds, n_valid, float(empty_value)],
        outputs=[dist],
        device=keypoints.device,
    )
    _launch_mean(dist, mean, world_mask_or_all(None, keypoints.shape[0], keypoints.device))
    return dist, mean

"""Partial object point clouds from rendered depth + shape-index images (the vision setting).

Input: for W worlds x V cameras, a planar depth image (Newton's ``forward_depth``: distance along the
camera's forward axis [m], <= 0 where no hit) and a shape-index image (``uint32``, the model's global shape
index, 0xFFFFFFFF where no hit), shape [W*V, H, Wd], view ``w*V + c`` = world w seen by camera c.

Camera model (matches ``SensorCamera.compute_camera_rays_pinhole``): pinhole, camera looks along its local
-Z with +Y up and +X right (USD/OpenGL); pixel (x, y) has its centre at (x + 0.5, y + 0.5), row 0 at the
top, so the camera-frame point of depth z is
    ((x + 0.5 - cx) / fx * z, -(y + 0.5 - cy) / fy * z, -z),  fx = Wd / (2 tan(fov_x / 2)), cx = Wd / 2
and ``cam_xform[c]`` (camera-to-world) moves it into the world frame.

A pixel is kept when its shape belongs to *that world's* object (``shape_owner[s] == w``: the hand, the
table, other worlds' shapes and misses are dropped; the hand still occludes, since it was rendered) and the
world point lies strictly inside the crop box (lo, hi).

Reduction to exactly P points per world, deterministic (no atomics; pixel order = view, row, column):
  * the ``count[w]`` kept pixels are ranked 0..n-1 in pixel order (per-row counts, then a per-world scan);
  * n >= P: strided pick - output k is the pixel of rank floor(k * n / P) (an evenly spaced subsample of
    the image-order list; chosen over farthest-point sampling because it is O(pixels) with no per-world
    serial loop, see the report);
  * 0 < n < P: cyclic fill - output k is the pixel of rank k mod n, so points[w, :n] are the n distinct
    points and the rest repeats them in order;
  * n == 0: every point is (0, 0, 0) (``EMPTY_FILL``); consumers must mask on count == 0.
``count[w]`` is the true number of kept pixels (it may exceed P); use ``min(count, P)`` as the number of
distinct points (``kernels.distance.partial_distance`` clamps it itself).

Vision object state (12-d per world, ``cloud_state_kernel``): over the m = min(count, P) distinct points,
centre c (3) then the three PCA axes e1, e2, e3 (unit rows, decreasing variance) of the covariance
(1/m) sum (p - c)(p - c)^T, from ``wp.eig3`` (Jacobi). Sign convention: e1 and e2 are each flipped so
that their largest-magnitude component is positive; e3 = e1 x e2 (a right-handed frame, i.e. a rotation
matrix with rows e1, e2, e3). count == 0 gives 12 zeros. The variances (eigenvalues, decreasing) are
written to ``variances``.

Public API (all launched on the images' device)
----------
``backproject_count_kernel``  dim = W_b*V*H (one thread per image row): kept pixels per row.
``world_scan_kernel``         dim = W_b: per-world exclusive scan of the row counts -> row_offset, count;
                              zero-fills worlds with count 0.
``backproject_write_kernel``  dim = W_b*V*H: writes each kept pixel's point to its output slot(s).
``cloud_state_kernel``        dim = W: centre + PCA axes + variances.
``partial_cloud(depth, shape_index, shape_owner, cam_xform, intrinsics, crop_lo, crop_hi, points, count,
                world_offset=0, row_count=None, row_offset=None)``: the three passes for a batch of
                W_b = depth.shape[0] // V worlds starting at world ``world_offset`` of ``points``/``count``.
``cloud_state(points, count, state=None, variances=None) -> (state [W,12], variances [W] vec3)``.
"""

from __future__ import annotations

import warp as wp

EMPTY_FILL = 0.0
"""Value of every coordinate of a world's cloud (and of its 12-d state) when no pixel was kept."""


@wp.func
def _kept_point(
    depth: wp.array3d(dtype=wp.float32),
    shape_index: wp.array3d(dtype=wp.uint32),
    shape_owner: wp.array(dtype=wp.int32),
    v: int,
    y: int,
    x: int,
    w: int,
    cam: wp.transformf,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    crop_lo: wp.vec3,
    crop_hi: wp.vec3,
):
    """(kept, world point) of pixel (v, y, x) of world w."""
    s = shape_index[v, y, x]
    z = depth[v, y, x]
    p = wp.vec3(0.0)
    # shape ids >= shape_count are the renderer's no-hit / particle / triangle sentinels
    if s >= wp.uint32(shape_owner.shape[0]) or z <= 0.0:
        return False, p
    if shape_owner[int(s)] != w:
        return False, p
    pc = wp.vec3((float(x) + 0.5 - cx) / fx * z, -(float(y) + 0.5 - cy) / fy * z, -z)
    p = wp.transform_point(cam, pc)
    inside = (
        p[0] > crop_lo[0] and p[0] < crop_hi[0] and p[1] > crop_lo[1] and p[1] < crop_hi[1]
        and p[2] > crop_lo[2] and p[2] < crop_hi[2]
    )
    return inside, p


@wp.kernel
def backproject_count_kernel(
    depth: wp.array3d(dtype=wp.float32),
    shape_index: wp.array3d(dtype=wp.uint32),
    shape_owner: wp.array(dtype=wp.int32),
    cam_xform: wp.array(dtype=wp.transformf),
    intr: wp.vec4,
    crop_lo: wp.vec3,
    crop_hi: wp.vec3,
    world_offset: int,
    row_count: wp.array(dtype=wp.int32),
):
    row = wp.tid()
    H = depth.shape[1]
    V = cam_xform.shape[0]
    v = row // H
    y = row - v * H
    w = world_offset + v // V
    cam = cam_xform[v % V]
    n = int(0)
    for x in range(depth.shape[2]):
        ok, p = _kept_point(depth, shape_index, shape_owner, v, y, x, w, cam, intr[0], intr[1], intr[2], intr[3],
                            crop_lo, crop_hi)
        if ok:
            n += 1
    row_count[row] = n


@wp.kernel
def world_scan_kernel(
    row_count: wp.array(dtype=wp.int32),
    rows_per_world: int,
    world_offset: int,
    row_offset: wp.array(dtype=wp.int32),
    count: wp.array(dtype=wp.int32),
    points: wp.array2d(dtype=wp.vec3),
):
    # One serial scan per world: V*H rows (1,280 at 5 x 256) is short next to the rendering.
    wl = wp.tid()
    base = wl * rows_per_world
    acc = int(0)
    for i in range(rows_per_world):
        row_offset[base + i] = acc
        acc += row_count[base + i]
    w = world_offset + wl
    count[w] = acc
    if acc == 0:
        for k in range(points.shape[1]):
            points[w, k] = wp.vec3(EMPTY_FILL)


@wp.kernel
def backproject_write_kernel(
    depth: wp.array3d(dtype=wp.float32),
    shape_index: wp.array3d(dtype=wp.uint32),
    shape_owner: wp.array(dtype=wp.int32),
    cam_xform: wp.array(dtype=wp.transformf),
    intr: wp.vec4,
    crop_lo: wp.vec3,
    crop_hi: wp.vec3,
    world_offset: int,
    row_offset: wp.array(dtype=wp.int32),
    count: wp.array(dtype=wp.int32),
    points: wp.array2d(dtype=wp.vec3),
):
    row = wp.tid()
    H = depth.shape[1]
    V = cam_xform.shape[0]
    v = row // H
    y = row - v * H
    w = world_offset + v // V
    cam = cam_xform[v % V]
    n = count[w]
    P = points.shape[1]
    r = row_offset[row]
    for x in range(depth.shape[2]):
        ok, p = _kept_point(depth, shape_index, shape_owner, v, y, x, w, cam, intr[0], intr[1], intr[2], intr[3],
                            crop_lo, crop_hi)
        if ok:
            if n >= P:
                # rank r is output k iff floor(k n / P) == r; k = ceil(r P / n) is the only candidate
                r64 = wp.int64(r)
                n64 = wp.int64(n)
                P64 = wp.int64(P)
                k64 = (r64 * P64 + n64 - wp.int64(1)) // n64
                if k64 < P64:
                    if (k64 * n64) // P64 == r64:
                        points[w, int(k64)] = p
            else:
                k = r
                while k < P:
                    points[w, k] = p
                    k += n
            r += 1


@wp.func
def _sign_largest_positive(e: wp.vec3) -> wp.vec3:
    a = wp.abs(e)
    c = e[0]
    if a[1] > a[0] and a[1] >= a[2]:
        c = e[1]
    elif a[2] > a[0] and a[2] > a[1]:
        c = e[2]
    if c < 0.0:
        return -e
    return e


@wp.kernel
def cloud_state_kernel(
    points: wp.array2d(dtype=wp.vec3),
    count: wp.array(dtype=wp.int32),
    state: wp.array2d(dtype=wp.float32),
    variances: wp.array(dtype=wp.vec3),
):
    w = wp.tid()
    m = wp.min(count[w], points.shape[1])
    if m <= 0:
        for j in range(12):
            state[w, j] = EMPTY_FILL
        variances[w] = wp.vec3(0.0)
        return
    c = wp.vec3(0.0)
    for i in range(m):
        c += points[w, i]
    c = c / float(m)
    # second pass about the centre: no cancellation of the ~0.7 m world offset in float32
    cov = wp.mat33(0.0)
    for i in range(m):
        d = points[w, i] - c
        cov += wp.outer(d, d)
    cov = cov / float(m)
    Q, lam = wp.eig3(cov)
    # sort the three (eigenvalue, column) pairs by decreasing eigenvalue
    i0 = int(0)
    i1 = int(1)
    i2 = int(2)
    if lam[i1] > lam[i0]:
        t = i0
        i0 = i1
        i1 = t
    if lam[i2] > lam[i1]:
        t = i1
        i1 = i2
        i2 = t
    if lam[i1] > lam[i0]:
        t = i0
        i0 = i1
        i1 = t
    e1 = _sign_largest_positive(wp.normalize(wp.vec3(Q[0, i0], Q[1, i0], Q[2, i0])))
    e2 = wp.vec3(Q[0, i1], Q[1, i1], Q[2, i1])
    e2 = _sign_largest_positive(wp.normalize(e2 - wp.dot(e2, e1) * e1))
    e3 = wp.cross(e1, e2)
    for j in range(3):
        state[w, j] = c[j]
        state[w, 3 + j] = e1[j]
        state[w, 6 + j] = e2[j]
        state[w, 9 + j] = e3[j]
    variances[w] = wp.vec3(wp.max(lam[i0], 0.0), wp.max(lam[i1], 0.0), wp.max(lam[i2], 0.0))


def partial_cloud(depth, shape_index, shape_owner, cam_xform, intrinsics, crop_lo, crop_hi, points, count,
                  world_offset: int = 0, row_count=None, row_offset=None):
    """Back-project, filter, crop and reduce one batch of worlds (see the module docstring).

    ``depth``/``shape_index``: [W_b*V, H, Wd]; ``cam_xform``: [V] camera-to-world transforms;
    ``intrinsics``: (fx, fy, cx, cy) [px]; ``points``: [W, P] vec3 and ``count``: [W] int32 outputs, rows
    ``world_offset .. world_offset + W_b`` written. ``row_count``/``row_offset``: optional int32 scratch of
    W_b*V*H (allocated when not given). Returns (points, count).
    """
    dev = depth.device
    V = cam_xform.shape[0]
    nviews, H, _ = depth.shape
    if nviews % V:
        raise ValueError(f"depth has {nviews} views, not a multiple of {V} cameras")
    Wb = nviews // V
    rows = nviews * H
    if row_count is None:
        row_count = wp.empty(rows, dtype=wp.int32, device=dev)
    if row_offset is None:
        row_offset = wp.empty(rows, dtype=wp.int32, device=dev)
    intr = wp.vec4(*(float(v) for v in intrinsics))
    lo, hi = wp.vec3(*crop_lo), wp.vec3(*crop_hi)
    wp.launch(backproject_count_kernel, dim=rows,
              inputs=[depth, shape_index, shape_owner, cam_xform, intr, lo, hi, int(world_offset)],
              outputs=[row_count], device=dev)
    wp.launch(world_scan_kernel, dim=Wb, inputs=[row_count, V * H, int(world_offset)],
              outputs=[row_offset, count, points], device=dev)
    wp.launch(backproject_write_kernel, dim=rows,
              inputs=[depth, shape_index, shape_owner, cam_xform, intr, lo, hi, int(world_offset), row_offset,
                      count],
              outputs=[points], device=dev)
    return points, count


def cloud_state(points, count, state=None, variances=None):
    """12-d vision state [W, 12] float32 (centre, e1, e2, e3) and variances [W] vec3 of each cloud."""
    W = points.shape[0]
    dev = points.device
    if state is None:
        state = wp.empty((W, 12), dtype=wp.float32, device=dev)
    if variances is None:
        variances = wp.empty(W, dtype=wp.vec3, device=dev)
    wp.launch(cloud_state_kernel, dim=W, inputs=[points, count], outputs=[state, variances], device=dev)
    return state, variances

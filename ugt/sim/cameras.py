"""Five ray-traced depth cameras and the partial object point cloud of every world (the vision setting).

Public API
----------
* :class:`CameraConfig` - camera placement, field of view, resolution, crop box, points per cloud.
* :func:`camera_transforms` ``(cfg, table_top) -> [V, 7]`` camera-to-world poses (pos, quat xyzw).
* :func:`intrinsics` ``(cfg) -> (fx, fy, cx, cy)`` [px] of the pinhole model the renderer uses.
* :class:`PartialCloudSensor` ``(scene, cfg=None)``: ``update(state=None, timings=None)`` renders all worlds x
  cameras and fills ``points`` [W, P, 3] float32 (world frame), ``count`` [W] int32 (kept pixels, may
  exceed P) and ``vision_state`` [W, 12] float32 (centre + PCA axes). Those three are torch views
  (``wp.to_torch``, no copy) of the Warp arrays ``points_wp``/``count_wp``/``vision_state_wp``.
  Filling rules (subsample, cyclic fill, empty = zeros) and the PCA sign convention: ``kernels/pointcloud.py``.

Settings (reference.md "Scene"; the paper's "Camera Setup")
-----------------------------------------------------------
* Eyes relative to the table centre (0, 0, table_top): (0,0,0.55), (+-0.5,0,0.15), (0,+-0.5,0.15), all looking
  at (0, 0, 0.15) relative; 90 deg field of view, square images. The four side cameras look horizontally;
  the top one looks straight down with image-up = world +y (the reference's choice there is not recorded;
  it only permutes pixels).
* Rendering: Newton's ``newton.sensors.SensorCamera`` (1.8 and 1.9) (``SensorTiledCamera`` is deprecated since 1.7),
  one view per (world, camera) through ``world_indices``, planar depth (``forward_depth_image``, what a
  depth camera measures) and ``shape_index_image``. It ray-traces Newton's shape BVH, on the CPU too.
  Everything visible is rendered (hand, table, object), so the hand occludes; pixels are then kept only
  for the world's own object shapes.
* Crop (reference): x, y in (-1, 1), z in (0.61, 1.3) [m, world frame; table top 0.6, centre at x=y=0]. With
  segmentation the z > 0.61 bound no longer removes the table; it still drops the object's lowest 1 cm, as
  the reference did.
* Resolution: default 256 x 256 (the reference's). Measured object pixels at the start pose (hand above the
  object; 5 cameras, CPU render, cube resting on the table), all object pixels / after the crop:
  4 cm cube: 128 px 148 / -, 160 px 193 / -, 256 px 526 / 406, 384 px 1,236 / 980;
  6.9 cm cube (the smallest cube of the dataset's 0.06 scale): 440 / 360, 668 / -, 1,609 / 1,393,
  3,764 / 3,316; 11.6 cm cube: 1,191, 1,793, 4,836, 10,889 (uncropped).
  128 or 160 leave even a 7 cm object far below 1,024 points, and a 4 cm object needs > 384 px (> 2.25x the
  reference's rays) once the crop drops its lowest centimetre. 256 keeps the smallest dataset objects
  above 1,024 when unoccluded and matches the reference; raise ``resolution`` for smaller objects
  (tools/bench_camera.py gives the cost).
* ``max_worlds_per_render`` bounds the image memory (8 bytes per pixel: 10.7 GB for 4,096 worlds at 256 px):
  worlds are rendered and reduced in batches of that many (default 1,024: 2.7 GB at 256 px).
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
from pydantic import Field

from ugt.config import StrictModel

Vec3 = tuple[float, float, float]

REFERENCE_EYES: tuple[Vec3, ...] = ((0.0, 0.0, 0.55), (0.5, 0.0, 0.15), (-0.5, 0.0, 0.15), (0.0, 0.5, 0.15),
                                    (0.0, -0.5, 0.15))


class CameraConfig(StrictModel):
    """Vision-setting cameras; positions are relative to the table centre (0, 0, table_top)."""

    eyes: tuple[Vec3, ...] = Field(REFERENCE_EYES, min_length=1)
    target: Vec3 = (0.0, 0.0, 0.15)
    fov_deg: float = Field(90.0, gt=0, lt=180)
    resolution: int = Field(256, ge=8, le=2048)  # square images, pixels per side
    crop_lo: Vec3 = (-1.0, -1.0, 0.61)  # world frame [m]
    crop_hi: Vec3 = (1.0, 1.0, 1.3)
    num_points: int = Field(1024, ge=1)
    max_worlds_per_render: int = Field(1024, ge=1)


def _look_at_quat(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Quaternion (xyzw) of a camera at eye looking at target along its local -Z, +Y as image up."""
    f = target - eye
    f = f / np.linalg.norm(f)
    up = np.array([0.0, 0.0, 1.0])
    if abs(f @ up) > 0.999:  # looking straight down/up: world +y is image up
        up = np.array([0.0, 1.0, 0.0])
    x = np.cross(f, up)
    x /= np.linalg.norm(x)
    y = np.cross(x, f)
    R = np.stack([x, y, -f], axis=1)
    return _mat_to_quat(R)


def _mat_to_quat(R: np.ndarray) -> np.ndarray:
    tr = np.trace(R)
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = [(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, 0.25 * s]
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(1.0 + R[i, i] - R[j, j] - R[k, k])
        q = [0.0] * 4
        q[i] = 0.25 * s
        q[j] = (R[j, i] + R[i, j]) / s
        q[k] = (R[k, i] + R[i, k]) / s
        q[3] = (R[k, j] - R[j, k]) / s
    q = np.asarray(q)
    return q / np.linalg.norm(q)


def camera_transforms(cfg: CameraConfig, table_top: float = 0.6) -> np.ndarray:
    """Camera-to-world poses [V, 7] (position, quaternion xyzw) of the configured cameras."""
    centre = np.array([0.0, 0.0, table_top])
    target = centre + np.asarray(cfg.target)
    out = []
    for e in cfg.eyes:
        eye = centre + np.asarray(e, float)
        out.append(np.concatenate([eye, _look_at_quat(eye, target)]))
    return np.asarray(out, np.float32)


def intrinsics(cfg: CameraConfig) -> tuple[float, float, float, float]:
    """(fx, fy, cx, cy) [px]; Newton's pinhole rays use the vertical fov, square pixels."""
    n = cfg.resolution
    f = n / (2.0 * math.tan(math.radians(cfg.fov_deg) / 2.0))
    return f, f, n / 2.0, n / 2.0


class PartialCloudSensor:
    """Renders the cameras of every world of ``scene`` and reduces them to partial object clouds."""

    def __init__(self, scene, cfg: CameraConfig | None = None):
        import warp as wp
        from newton.sensors import SensorCamera

        from ugt.kernels import pointcloud as K

        self._K = K
        self.scene = scene
        self.cfg = cfg = cfg or CameraConfig()
        model = scene.model
        self.device = dev = model.device
        W = self.num_worlds = scene.num_worlds
        V = self.num_cameras = len(cfg.eyes)
        n = cfg.resolution
        P = cfg.num_points
        self.camera = SensorCamera(model, load_textures=False)
        self.poses = camera_transforms(cfg, scene.cfg.table_top)
        self.intrinsics = intrinsics(cfg)
        self.rays = SensorCamera.compute_camera_rays_pinhole(n, n, camera_fov=math.radians(cfg.fov_deg), device=dev)
        self.cam_xform = wp.array(self.poses, dtype=wp.transformf, device=dev)

        # shape -> the world whose object it is (-1: hand, table, ...); object body per world from the scene
        shape_body = model.shape_body.numpy()
        obj_body = scene.obj_body.numpy()
        owner = np.full(model.shape_count, -1, np.int32)
        body_world = np.full(model.body_count, -1, np.int32)
        body_world[obj_body] = np.arange(W, dtype=np.int32)
        has_body = shape_body >= 0
        owner[has_body] = body_world[shape_body[has_body]]
        self.shape_owner = wp.array(owner, dtype=wp.int32, device=dev)

        self.batch = Wb = min(W, cfg.max_worlds_per_render)
        self._batches = [(w0, min(Wb, W - w0)) for w0 in range(0, W, Wb)]
        self.depth = self.camera.allocate_image_depth_forward(Wb * V, n, n)
        self.shape_index = self.camera.allocate_image_shape_index(Wb * V, n, n)
        self._view_xform = wp.array(np.tile(self.poses, (Wb, 1)), dtype=wp.transformf, device=dev)
        self._world_idx = [self._world_indices(w0, nb) for w0, nb in self._batches]
        self._row_count = wp.empty(Wb * V * n, dtype=wp.int32, device=dev)
        self._row_offset = wp.empty(Wb * V * n, dtype=wp.int32, device=dev)
        self.points_wp = wp.zeros((W, P), dtype=wp.vec3, device=dev)
        self.count_wp = wp.zeros(W, dtype=wp.int32, device=dev)
        self.vision_state_wp = wp.zeros((W, 12), dtype=wp.float32, device=dev)
        self.variances_wp = wp.zeros(W, dtype=wp.vec3, device=dev)
        self._torch: dict[str, Any] = {}

    # ---- torch views (lazy: the sensor itself needs no torch)

    def _view(self, name: str, arr):
        if name not in self._torch:
            import warp as wp

            self._torch[name] = wp.to_torch(arr)
        return self._torch[name]

    @property
    def points(self):
        """[W, P, 3] float32 world-frame partial clouds (torch view)."""
        return self._view("points", self.points_wp)

    @property
    def count(self):
        """[W] int32 kept object pixels per world (0: no point; the cloud is zeros, mask it)."""
        return self._view("count", self.count_wp)

    @property
    def vision_state(self):
        """[W, 12] float32: partial-cloud centre (3) + PCA axes e1, e2, e3 (3 x 3, decreasing variance)."""
        return self._view("vision_state", self.vision_state_wp)

    # ---- rendering

    def _world_indices(self, w0: int, nb: int):
        import warp as wp

        V = self.num_cameras
        idx = np.repeat(np.arange(w0, w0 + nb, dtype=np.int32), V)
        return wp.array(idx, dtype=wp.int32, device=self.device)

    def update(self, state=None, timings: dict | None = None) -> None:
        """Render every world's cameras for ``state`` (default ``scene.state_0``) and refill the outputs.

        ``timings``: when given, the stages are synchronised and their seconds accumulated under
        ``render`` (BVH refit + ray tracing), ``backproject`` (per-row back-projection/filter/crop count +
        per-world scan) and ``reduce`` (subsample/fill writes + centre/PCA).
        """
        import warp as wp

        K = self._K
        state = state if state is not None else self.scene.state_0
        model = self.scene.model
        V = self.num_cameras
        n = self.cfg.resolution
        lo, hi = self.cfg.crop_lo, self.cfg.crop_hi
        intr = wp.vec4(*self.intrinsics)
        t = time.perf_counter()

        def lap(key):
            nonlocal t
            if timings is not None:
                wp.synchronize_device(self.device)
                now = time.perf_counter()
                timings[key] = timings.get(key, 0.0) + now - t
                t = now

        model.bvh_refit_shapes(state)
        lap("render")
        for (w0, nb), world_idx in zip(self._batches, self._world_idx):
            views = nb * V
            depth, shape_index = self.depth, self.shape_index
            xf = self._view_xform
            if views != depth.shape[0]:  # last, smaller batch: views into the first rows
                depth, shape_index, xf = depth[:views], shape_index[:views], xf[:views]
            self.camera.update(state, xf, self.rays, forward_depth_image=depth, shape_index_image=shape_index,
                               world_indices=world_idx)
            lap("render")
            rows = views * n
            rc, ro = self._row_count[:rows], self._row_offset[:rows]
            wp.launch(K.backproject_count_kernel, dim=rows,
                      inputs=[depth, shape_index, self.shape_owner, self.cam_xform, intr, wp.vec3(*lo), wp.vec3(*hi),
                              w0], outputs=[rc], device=self.device)
            wp.launch(K.world_scan_kernel, dim=nb, inputs=[rc, V * n, w0],
                      outputs=[ro, self.count_wp, self.points_wp], device=self.device)
            lap("backproject")
            wp.launch(K.backproject_write_kernel, dim=rows,
                      inputs=[depth, shape_index, self.shape_owner, self.cam_xform, intr, wp.vec3(*lo), wp.vec3(*hi),
                              w0, ro, self.count_wp], outputs=[self.points_wp], device=self.device)
            lap("reduce")
        K.cloud_state(self.points_wp, self.count_wp, self.vision_state_wp, self.variances_wp)
        lap("reduce")

    def images(self) -> tuple[np.ndarray, np.ndarray]:
        """Copies of the last batch's (forward depth, shape index) images, numpy [W_b, V, H, Wd] (tests/debugging)."""
        V, n = self.num_cameras, self.cfg.resolution
        # copies: on the CPU .numpy() would alias the buffers the next update overwrites
        return (self.depth.numpy().reshape(-1, V, n, n).copy(), self.shape_index.numpy().reshape(-1, V, n, n).copy())

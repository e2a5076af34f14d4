"""The student's 128-d object feature, computed on the fly from the object's current pose.

    feature = S-Encoder(prepare(R(q) @ canonical + p))

``canonical`` is the object's cloud in its own frame (origin at the COM, the frame of the stored
``object_pose`` and of ``env.scene.object_pose()``), ``q`` (x, y, z, w) and ``p`` come from the 7-d pose
(x, y, z, qx, qy, qz, qw), and ``prepare`` is the encoder checkpoint's own input preparation (centring,
or centring + unit scale; ``ugt.encoders.encode_clouds``). The same function serves distillation (stored
poses of each batch) and evaluation (the env's object poses each step), so the feature the student
learns on is the feature it is fed.

Cost per sample, P = 1024 points, the paper's encoder (3 -> 64 -> 128 -> 128 -> 256 -> 128 per point):
posing ~21 P FLOPs and centring ~6 P, negligible; the per-point MLP is 90,304 multiply-adds per point,
so ~1.85e8 FLOPs per sample (plus BatchNorm/ReLU, elementwise) and a [P, 256] activation that is the
memory-traffic term. The student's own forward is ~2.0e8 FLOPs per sample (training step ~6e8), so the
feature adds ~30% to a distillation step and about doubles the per-step policy cost in evaluation. It runs
without grad in ``chunk``-sample pieces (activation memory ~ chunk x P x 256 x 4 bytes = 1 GiB at 1024).
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from ugt import UgtError

# Multiply-adds per point of the encoder's shared MLP (widths of ugt.encoders.model), for the docstring's sum.
POINT_MACS = 3 * 64 + 64 * 128 + 128 * 128 + 128 * 256 + 256 * 128


def quat_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """Rotation matrices [B, 3, 3] of quaternions [B, 4] (x, y, z, w; normalised here)."""
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    x, y, z, w = q.unbind(-1)
    return torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
        2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
        2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y),
    ], -1).view(*q.shape[:-1], 3, 3)


def posed_clouds(clouds: torch.Tensor, object_index: torch.Tensor, object_pose: torch.Tensor) -> torch.Tensor:
    """World-frame clouds [B, P, 3]: R(q) canonical + p for each sample's object and pose."""
    R = quat_to_matrix(object_pose[:, 3:7].float())
    c = clouds[object_index.long()]
    return c @ R.transpose(1, 2) + object_pose[:, None, :3].float()


def stack_clouds(clouds: Sequence[np.ndarray], points: int | None = None) -> torch.Tensor:
    """[n_objects, P, 3] float32 from per-object clouds; P = ``points`` or the largest count. A short cloud is
    filled cyclically (np.resize, as GraspEnv does), the max-pool ignores the duplicates (the centroid shifts slightly)."""
    if not len(clouds):
        raise UgtError("no object clouds given: the feature needs each object's canonical cloud")
    P = int(points or max(len(c) for c in clouds))
    return torch.from_numpy(np.stack([np.resize(np.asarray(c, np.float32), (P, 3)) for c in clouds]))


def load_encoder_of_kind(path: str | Path, device="cpu", kind: str = "s"):
    """(model, checkpoint dict) of an encoder checkpoint that must be of ``kind`` ("s" or "v")."""
    from ugt.encoders import load_encoder

    model, ckpt = load_encoder(path, device)
    if ckpt.get("kind") != kind:
        want = {"s": "an S-Encoder (`ugt encoder train --kind s`)", "v": "a V-Encoder (`--kind v`)"}[kind]
        raise UgtError(f"{path} is a {ckpt.get('kind')!r}-encoder checkpoint; pass {want}")
    return model, ckpt


class ObjectFeaturizer:
    """Batched, no-grad object features on the encoder's device: ``f(object_index [B], object_pose [B, 7])``."""

    def __init__(self, encoder, ckpt: dict, clouds: torch.Tensor, chunk: int = 1024):
        self.encoder, self.ckpt, self.chunk = encoder.eval(), ckpt, int(chunk)
        self.device = next(encoder.parameters()).device
        self.clouds = torch.as_tensor(clouds, dtype=torch.float32).to(self.device)
        if self.clouds.dim() != 3 or self.clouds.shape[-1] != 3:
            raise UgtError(f"canonical clouds must be [n_objects, P, 3], got {tuple(self.clouds.shape)}")
        self.feature_dim = int(encoder.feature_dim)

    @classmethod
    def from_checkpoint(cls, path: str | Path, clouds: torch.Tensor, device="cpu", kind: str = "s",
                        chunk: int = 1024) -> "ObjectFeaturizer":
        return cls(*load_encoder_of_kind(path, device, kind), clouds, chunk)

    def __call__(self, object_index: torch.Tensor, object_pose: torch.Tensor) -> torch.Tensor:
        from ugt.encoders import encode_clouds

        idx = object_index.to(self.device, non_blocking=True)
        pose = object_pose.to(self.device, non_blocking=True)
        out = torch.empty(len(idx), self.feature_dim, device=self.device)
        with torch.no_grad():
            for i in range(0, len(idx), self.chunk):  # bounds the [chunk, P, 256] activation
                pts = posed_clouds(self.clouds, idx[i:i + self.chunk], pose[i:i + self.chunk])
                out[i:i + self.chunk] = encode_clouds(self.encoder, self.ckpt, pts, batch_size=self.chunk)
        return out


def object_features(encoder, ckpt: dict, clouds: torch.Tensor, object_index: torch.Tensor,
                    object_pose: torch.Tensor, chunk: int = 1024) -> torch.Tensor:
    """Functional form of ``ObjectFeaturizer``: features [B, feature_dim] on the encoder's device."""
    return ObjectFeaturizer(encoder, ckpt, clouds, chunk)(object_index, object_pose)


def prepare_partial(partial_cloud: torch.Tensor, partial_count: torch.Tensor | None = None) -> torch.Tensor:
    """The vision setting's partial clouds [B, P, 3] as the V-Encoder sees them, identically in distillation
    (clouds read from the store) and evaluation (the env's sensor each step):

    * float16 round trip: the store keeps ``partial_cloud`` as float16 (``ugt.teachers.rollout``), so the
      sensor's float32 points are rounded the same way (a no-op on stored clouds);
    * ``partial_count == 0`` (no object pixel kept): the cloud is all zeros (the sensor's ``EMPTY_FILL``,
      enforced here so the rule does not depend on the fill value); ``partial_features`` gives such a
      world a zero feature.
    Centring / scaling is the encoder checkpoint's own (``encode_clouds``)."""
    pts = partial_cloud.to(torch.float16).float()
    if partial_count is not None:
        empty = partial_count.reshape(-1).to(pts.device) <= 0
        pts = torch.where(empty[:, None, None], torch.zeros((), device=pts.device), pts)
    return pts


def partial_features(encoder, ckpt: dict, partial_cloud: torch.Tensor, partial_count: torch.Tensor | None = None,
                     chunk: int = 1024) -> torch.Tensor:
    """Vision setting: V-Encoder features [B, feature_dim] of partial clouds [B, P, 3] (world frame, filled to
    P points by the camera kernels), prepared by ``prepare_partial`` and then the checkpoint's way. A world
    whose ``partial_count`` is 0 gets the zero feature (nothing seen: no shape to describe), the same
    convention as its 12-d vision state (all zeros). Distillation and ``StudentPolicy`` both call this."""
    from ugt.encoders import encode_clouds

    dev = next(encoder.parameters()).device
    pts = prepare_partial(partial_cloud.to(dev, non_blocking=True), partial_count)
    out = encode_clouds(encoder, ckpt, pts, batch_size=chunk)
    if partial_count is not None:
        empty = partial_count.reshape(-1).to(out.device) <= 0
        out = out.masked_fill(empty[:, None], 0.0)
    return out


__all__ = ["ObjectFeaturizer", "env_featurizer", "load_encoder_of_kind", "object_features", "partial_features",
           "prepare_partial", "posed_clouds", "quat_to_matrix", "stack_clouds", "POINT_MACS"]


def env_featurizer(env, encoder, ckpt):
    """``f(env) -> [W, feature_dim]``: the feature of every world's posed canonical cloud, by a loaded
    S-Encoder (``load_encoder_of_kind``) on the env's device."""
    feat = ObjectFeaturizer(encoder, ckpt, stack_clouds([o.cloud for o in env.objects]))
    world_object = torch.as_tensor(np.asarray(env.world_objects), dtype=torch.long, device=env.torch_device)
    return lambda e: feat(world_object, e.object_pose_t())

"""PointNet-style point-cloud autoencoder: the S-Encoder and the V-Encoder (same architecture).

Encoder: a shared per-point MLP (Conv1d, kernel 1) 3 -> 64 -> 128 -> 128 -> 256 -> feature_dim, with
BatchNorm + ReLU after every layer but the last, then a max-pool over points -> a feature_dim (128) vector.
The last layer is linear so that the feature can take either sign. Any number of input points works
(max-pool); the decoder always gives ``points`` points.
Decoder: an MLP feature_dim -> 256 -> 512 -> points * 3 (ReLU between), reshaped to [B, points, 3].

Inputs are [B, N, 3] clouds prepared by ``prepare``: centred (the paper), and with ``normalize="unit"``
also scaled so the farthest point is at distance 1 (what the authors' released encoder expects, per a
third-party note; it drops the object's size from the feature). BatchNorm after the first layer makes
the encoder insensitive to the overall scale; the decoder learns the scale of its targets.
"""

from __future__ import annotations

import torch
from torch import nn

ENCODER_WIDTHS = (64, 128, 128, 256)
DECODER_WIDTHS = (256, 512)


NORMALIZE = ("centre", "unit")


def centre(points: torch.Tensor) -> torch.Tensor:
    """Subtract each cloud's centroid: [B, N, 3] -> [B, N, 3]."""
    return points - points.mean(dim=1, keepdim=True)


def prepare(points: torch.Tensor, normalize: str = "centre") -> torch.Tensor:
    """Encoder input of clouds [B, N, 3]: centred; ``"unit"`` also scales each to a farthest point at 1."""
    if normalize not in NORMALIZE:
        raise ValueError(f"normalize must be one of {NORMALIZE}, got {normalize!r}")
    c = centre(points)
    if normalize == "unit":
        c = c / c.norm(dim=-1).amax(dim=1).clamp_min(1e-9)[:, None, None]
    return c


class PointCloudAutoencoder(nn.Module):
    """``encode(points [B,N,3]) -> z [B,feature_dim]``; ``forward(points) -> (z, recon [B,points,3])``."""

    def __init__(self, feature_dim: int = 128, points: int = 1024):
        super().__init__()
        self.feature_dim = int(feature_dim)
        self.points = int(points)
        layers: list[nn.Module] = []
        c_in = 3
        for c in ENCODER_WIDTHS:
            layers += [nn.Conv1d(c_in, c, 1), nn.BatchNorm1d(c), nn.ReLU(inplace=True)]
            c_in = c
        layers.append(nn.Conv1d(c_in, self.feature_dim, 1))
        self.point_mlp = nn.Sequential(*layers)
        dec: list[nn.Module] = []
        c_in = self.feature_dim
        for c in DECODER_WIDTHS:
            dec += [nn.Linear(c_in, c), nn.ReLU(inplace=True)]
            c_in = c
        dec.append(nn.Linear(c_in, self.points * 3))
        self.decoder = nn.Sequential(*dec)

    def encode(self, points: torch.Tensor) -> torch.Tensor:
        if points.dim() != 3 or points.shape[-1] != 3:
            raise ValueError(f"encode wants [B, N, 3] clouds, got {tuple(points.shape)}")
        return self.point_mlp(points.transpose(1, 2)).amax(dim=2)

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        return self.decoder(z).view(z.shape[0], self.points, 3)

    def forward(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        z = self.encode(points)
        return z, self.decode(z)

    def model_args(self) -> dict[str, int]:
        return {"feature_dim": self.feature_dim, "points": self.points}


class SEncoder(PointCloudAutoencoder):
    """The state-based encoder: trained on centred, randomly rotated complete canonical clouds."""


class VEncoder(PointCloudAutoencoder):
    """The vision-based encoder: trained on centred partial clouds, distilled towards the frozen S-Encoder."""


def make_model(kind: str, feature_dim: int = 128, points: int = 1024) -> PointCloudAutoencoder:
    return {"s": SEncoder, "v": VEncoder}[kind](feature_dim=feature_dim, points=points)

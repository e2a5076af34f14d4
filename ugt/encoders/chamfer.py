"""Chamfer distance between batches of point clouds, the one used everywhere in ugt.

Definition (per cloud pair; symmetric):

    CD(A, B) = mean_{a in A} min_{b in B} ||a - b||^2  +  mean_{b in B} min_{a in A} ||a - b||^2

i.e. the sum of the two directions' means of *squared* Euclidean nearest distances, in the clouds' units
squared (m^2 for object clouds). ``chamfer_distance`` returns it per pair ([B]) or its batch mean.

Memory: the nearest neighbours are found without autograd, in chunks of at most ``budget`` distance-matrix
entries (default 2^25, 128 MiB in float32); only the squared distances to the chosen neighbours are
recomputed with autograd, so backward keeps O(B * (N + M)) values instead of the B x N x M matrix. The
gradient equals that of ``min`` (the nearest neighbour's, ties broken by the lowest index).
"""

from __future__ import annotations

import torch

from ugt.devices import matmul_precision

DEFAULT_BUDGET = 1 << 25


def _check(a: torch.Tensor, b: torch.Tensor) -> None:
    if a.dim() != 3 or b.dim() != 3 or a.shape[-1] != 3 or b.shape[-1] != 3 or a.shape[0] != b.shape[0]:
        raise ValueError(f"chamfer_distance wants [B,N,3] and [B,M,3] clouds, got {tuple(a.shape)} and {tuple(b.shape)}")
    if a.shape[1] == 0 or b.shape[1] == 0:
        raise ValueError("chamfer_distance: a cloud has no points")


@torch.no_grad()
def nearest_index(a: torch.Tensor, b: torch.Tensor, budget: int = DEFAULT_BUDGET) -> torch.Tensor:
    """For every point of ``a`` [B,N,3], the index [B,N] of its nearest point in ``b`` [B,M,3]."""
    # bf16 autocast inputs would round distances of nearby points together: float32 at least.
    dt = torch.float64 if torch.float64 in (a.dtype, b.dtype) else torch.float32
    a = a.detach().to(dt)
    b = b.detach().to(dt)
    B, N, _ = a.shape
    M = b.shape[1]
    rows = max(1, min(N, budget // M))
    per = max(1, min(B, budget // (rows * M)))
    b2 = (b * b).sum(-1)  # ||a||^2 is constant along a row, so argmin needs only ||b||^2 - 2 a.b
    out = torch.empty(B, N, dtype=torch.long, device=a.device)
    # and IEEE fp32 matmuls: TF32 (an earlier stage's choice, e.g. teach.tf32) errs by about 1e-3 of a.b, as
    # much as the squared spacing of a 1,024-point cloud, and would pick wrong neighbours
    with torch.autocast(device_type=a.device.type, enabled=False), matmul_precision("highest"):
        for i in range(0, B, per):
            bt = b[i:i + per].transpose(1, 2)
            for j in range(0, N, rows):
                d = torch.baddbmm(b2[i:i + per, None, :], a[i:i + per, j:j + rows], bt, alpha=-2.0)
                out[i:i + per, j:j + rows] = d.argmin(-1)
    return out


def _gather(points: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    return torch.gather(points, 1, idx.unsqueeze(-1).expand(-1, -1, points.shape[-1]))


def chamfer_distance(a: torch.Tensor, b: torch.Tensor, reduction: str = "mean",
                     budget: int = DEFAULT_BUDGET) -> torch.Tensor:
    """Symmetric Chamfer distance (squared nearest distances, mean each way, summed) of [B,N,3] vs [B,M,3].

    ``reduction``: "mean" (a scalar: the batch mean) or "none" ([B], one value per pair). Differentiable in
    both inputs; computed in float32 at least (float64 stays float64).
    """
    _check(a, b)
    if reduction not in ("mean", "none"):
        raise ValueError(f"reduction must be 'mean' or 'none', got {reduction!r}")
    dtype = torch.float64 if torch.float64 in (a.dtype, b.dtype) else torch.float32
    with torch.autocast(device_type=a.device.type, enabled=False):
        a = a.to(dtype)
        b = b.to(dtype)
        ab = ((a - _gather(b, nearest_index(a, b, budget))) ** 2).sum(-1).mean(1)
        ba = ((b - _gather(a, nearest_index(b, a, budget))) ** 2).sum(-1).mean(1)
        cd = ab + ba
    return cd.mean() if reduction == "mean" else cd

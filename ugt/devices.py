"""Device rules for every stage: the ``device`` setting and torch's float32 matmul precision.

``device`` is ``cpu``, ``cuda``, ``cuda:N`` or ``auto``.

``auto`` and a bare ``cuda`` mean this process's GPU: ``cuda:$LOCAL_RANK`` under torchrun (one process per
GPU), ``cuda:0`` otherwise; ``auto`` falls back to the CPU where no GPU is visible. Asking for CUDA where
there is none is a one-line error, not a silent CPU run.
"""

from __future__ import annotations

import contextlib
import os

from ugt import UgtError


def resolve_device(name: str) -> str:
    import torch

    gpus = torch.cuda.device_count()
    local = int(os.environ.get("LOCAL_RANK", "0"))
    if name == "auto":
        return f"cuda:{local}" if gpus > 0 else "cpu"
    if name == "cpu":
        return name
    if not name.startswith("cuda"):
        raise UgtError(f"unknown device '{name}': use cpu, cuda, cuda:N or auto")
    if gpus == 0:
        raise UgtError(f"device '{name}' asked for but no CUDA device is visible here; use --device cpu (or auto)")
    return f"cuda:{local}" if name == "cuda" else name


@contextlib.contextmanager
def matmul_precision(level: str):
    """torch's process-wide float32 matmul precision (``highest`` = IEEE fp32, ``high`` = TF32 on Ampere or
    newer) inside the block, the caller's after it: one stage's choice must not leak into the next stage of
    the same process (``ugt pipeline`` runs them all in one)."""
    import torch

    before = torch.get_float32_matmul_precision()
    torch.set_float32_matmul_precision(level)
    try:
        yield
    finally:
        torch.set_float32_matmul_precision(before)

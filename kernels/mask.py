"""World masks: let a kernel pass touch only some worlds (the env's second pass after a reset).

``world_mask`` is an int32 [W] array (0 = leave this world's outputs as they are) or a zero-length array,
meaning every world. Every masked kernel takes it as its first input and calls ``world_skipped`` first, so
a world it skips keeps every output value from the previous launch.
"""

from __future__ import annotations

import warp as wp

_ALL: dict[str, wp.array] = {}


@wp.func
def world_skipped(world_mask: wp.array(dtype=wp.int32), w: int) -> bool:
    if world_mask.shape[0] == 0:
        return False
    return world_mask[w] == 0


def world_mask_or_all(world_mask: wp.array | None, n_worlds: int, device) -> wp.array:
    """``world_mask`` checked against the world count, or the cached zero-length 'every world' array."""
    if world_mask is None:
        key = str(device)
        if key not in _ALL:
            _ALL[key] = wp.zeros(0, dtype=wp.int32, device=device)
        return _ALL[key]
    if world_mask.dtype != wp.int32 or world_mask.shape != (n_worlds,):
        raise ValueError(f"world_mask must be int32 [{n_worlds}], got {world_mask.dtype.__name__} {world_mask.shape}")
    return world_mask

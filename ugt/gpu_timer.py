"""Seconds spent in a repeated GPU call (env.step, a policy's forward), summed without a host wait per call."""

from __future__ import annotations

import time


class StepTimer:
    """Seconds spent in one repeated call (env.step, a policy's forward), summed: on CUDA from event pairs on
    torch's stream (the env's Warp stream
    is a blocking stream, so an event there waits for the Warp work queued before it), read once per
    iteration and without making the host wait per step; on the CPU from the host clock."""

    def __init__(self, device):
        import torch

        self.device = torch.device(device)
        self.cuda = self.device.type == "cuda"
        self.pairs, self.total = [], 0.0

    def _event(self):
        import torch

        e = torch.cuda.Event(enable_timing=True)
        e.record(torch.cuda.current_stream(self.device))  # the env's GPU (torchrun: cuda:LOCAL_RANK), not cuda:0
        return e

    def start(self):
        if self.cuda:
            return self._event()
        return time.perf_counter()

    def stop(self, begin) -> None:
        if self.cuda:
            self.pairs.append((begin, self._event()))
        else:
            self.total += time.perf_counter() - begin

    def read(self) -> float:
        """The total so far (waits for the recorded events)."""
        for a, b in self.pairs:
            b.synchronize()
            self.total += a.elapsed_time(b) / 1000.0
        self.pairs.clear()
        return self.total

"""A clean stop for the teachers' (and DAgger's) training loops on SIGTERM or SIGINT.

Batch schedulers, torchrun and ``timeout`` end a job with SIGTERM, and a user with Ctrl-C. Without a handler the
process dies where it is, and a teacher loses every iteration since its last periodic checkpoint (500 at the
paper's sizes). Inside ``GracefulStop`` the first signal only sets ``requested``: the loop finishes its
iteration, saves a checkpoint of every teacher still training and raises ``TeachingStopped``, so the same
command resumes from that iteration. A second signal stops at once (KeyboardInterrupt). Outside the main thread
(where Python cannot install handlers) nothing changes.
"""

from __future__ import annotations

import signal
import threading

from ugt import UgtError


class TeachingStopped(UgtError):
    """Raised once the loop has checkpointed after a stop signal; the message says how to resume."""


class GracefulStop:
    """Context manager: SIGTERM / SIGINT set ``requested`` (and ``name``) instead of ending the process."""

    SIGNALS = (signal.SIGTERM, signal.SIGINT)

    def __init__(self):
        self.signum: int | None = None
        self._previous: dict = {}

    def __enter__(self) -> GracefulStop:
        if threading.current_thread() is threading.main_thread():
            for s in self.SIGNALS:
                self._previous[s] = signal.signal(s, self._note)
        return self

    def __exit__(self, *exc) -> None:
        for s, handler in self._previous.items():
            signal.signal(s, handler)
        self._previous.clear()

    def _note(self, signum, frame) -> None:
        if self.signum is not None:  # asked twice: do not wait for the iteration to end
            raise KeyboardInterrupt
        self.signum = signum

    @property
    def requested(self) -> bool:
        return self.signum is not None

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name if self.signum is not None else ""

    def stopped(self, where: str, command: str = "teach") -> TeachingStopped:
        """The error to raise after checkpointing: ``where`` names the runs and their iterations."""
        return TeachingStopped(f"{command}: stopped by {self.name} with {where}; the checkpoints are saved: "
                               "re-run the same command to resume")

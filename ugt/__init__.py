"""ugt: UniGraspTransformer on NVIDIA Newton.

Data flow: assets -> sim -> teachers -> trajectories -> encoders -> student -> evaluation.
"""

__version__ = "0.1.0"


class UgtError(Exception):
    """A user-facing error: one line that names the bad input and the fix. The CLI prints it without a traceback."""

"""Trajectory data: the append-only chunked store (``store``) and its torch readers (``reader``)."""

from ugt.data.store import EpisodeRef, TrajectoryStore, TrajectoryWriter, open_store, store_bytes

__all__ = ["EpisodeRef", "TrajectoryStore", "TrajectoryWriter", "open_store", "store_bytes",
           "TrajectoryDataset", "EpisodeDataset", "ResidentSteps", "make_loader"]


def __getattr__(name):
    # The readers import torch; load them only when asked so writer-only code stays light.
    if name in ("TrajectoryDataset", "EpisodeDataset", "ResidentSteps", "make_loader"):
        from ugt.data import reader

        return getattr(reader, name)
    raise AttributeError(name)

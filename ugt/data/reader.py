"""Readers of a trajectory store: shuffled step batches for the student, whole episodes for evaluation.

``TrajectoryDataset`` is an ``IterableDataset`` that yields ready batches (``dict[name -> Tensor]``),
so use it with ``batch_size=None`` (``make_loader`` does). Per epoch it permutes the chunks (the same
permutation on every rank and worker, from ``seed`` and the pass's epoch), deals them round-robin to the
``world_size * num_workers`` shards, and each shard loads ``buffer_chunks`` chunks at a time, permutes
their steps and gathers whole batches with one ``np.take`` per group (no per-sample Python). Steps left
over from one buffer are carried into the next, so every batch but a shard's last is full; they are not copied, and the buffer is never
concatenated (a sorted batch index splits into one contiguous run per chunk).

Epochs: pass k over the dataset (``iter``) after ``set_epoch(e)`` shuffles as epoch ``e + k``, counted on
the object that iterates: the dataset itself without workers, each worker's copy with them. So calling
``set_epoch(e)`` before every pass reads epoch e, and a persistent-worker loader whose dataset got
``set_epoch(e)`` before its first pass reads epochs e, e+1, ... pass after pass (see ``make_loader``).

Shuffle quality: a batch mixes the steps of ``buffer_chunks`` random chunks. Rollout writes one object
after another, so a chunk holds few objects; raise ``buffer_chunks`` (memory: buffer_chunks x chunk
bytes) or lower the writer's ``chunk_steps`` for wider mixing.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, IterableDataset, get_worker_info

from ugt import UgtError
from ugt.data.store import META_KEYS, TrajectoryStore, open_store


def _as_stores(stores) -> list[TrajectoryStore]:
    if isinstance(stores, (TrajectoryStore, str, Path)):
        stores = [stores]
    out = [s if isinstance(s, TrajectoryStore) else open_store(s) for s in stores]
    if not out:
        raise UgtError("no trajectory stores given; pass a store or its folder")
    return out


def _resolve_groups(stores: list[TrajectoryStore], groups) -> tuple[list[str], list[str]]:
    """(all requested keys in order, those read from files); every store must agree on each group."""
    first = stores[0]
    names = list(first.groups) if groups is None else list(groups)
    for s in stores:
        for g in names:
            if g in META_KEYS:
                continue
            if g not in s.groups:
                raise UgtError(f"group {g!r} is not in the store at {s.root}; choose from "
                               f"{sorted(s.groups)} or {list(META_KEYS)}")
            if g in first.groups and s.groups[g] != first.groups[g]:
                raise UgtError(f"group {g!r} differs between {first.root} and {s.root}; read them separately")
    return names, [g for g in names if g not in META_KEYS]


def _resolve_objects(stores: list[TrajectoryStore], objects) -> list[str]:
    have = sorted({o for s in stores for o in s.objects})
    if objects is None:
        return have
    objects = list(objects)
    missing = [o for o in objects if o not in set(have)]
    if missing:
        raise UgtError(f"objects {missing[:5]} have no trajectories in the given stores; pass stored object ids")
    return objects


class TrajectoryDataset(IterableDataset):
    """Shuffled batches of steps across objects (see the module doc).

    groups: observation groups to read (default all) plus optional ``object_index`` (index into
    ``self.objects``, int64) and ``pose_index`` (int64). objects: restrict to these ids (default all).
    rank / world_size: this process's shard (default: torch.distributed if initialised, else 0 / 1).
    even_shards (default: world_size > 1): every shard yields the same number of full batches, so
    distributed ranks stay in step; the few steps beyond that are dropped for this epoch.
    ``epoch`` is the base set by ``set_epoch``; ``next_epoch`` the one this object's next pass shuffles as.
    """

    def __init__(self, stores, groups=None, objects=None, batch_size: int = 32768, buffer_chunks: int = 8,
                 shuffle: bool = True, seed: int = 0, drop_last: bool = False, rank: int | None = None,
                 world_size: int | None = None, even_shards: bool | None = None):
        super().__init__()
        self.stores = _as_stores(stores)
        self.keys, self._file_groups = _resolve_groups(self.stores, groups)
        self.objects = _resolve_objects(self.stores, objects)
        if int(batch_size) < 1 or int(buffer_chunks) < 1:
            raise UgtError(f"batch_size={batch_size} and buffer_chunks={buffer_chunks} must be >= 1")
        self.batch_size, self.buffer_chunks = int(batch_size), int(buffer_chunks)
        self.shuffle, self.seed, self.drop_last = shuffle, int(seed), drop_last
        if rank is None or world_size is None:
            dist = torch.distributed
            on = dist.is_available() and dist.is_initialized()
            rank = dist.get_rank() if on and rank is None else (rank or 0)
            world_size = dist.get_world_size() if on and world_size is None else (world_size or 1)
        if not 0 <= rank < world_size:
            raise UgtError(f"rank {rank} must be in [0, world_size={world_size})")
        self.rank, self.world_size = int(rank), int(world_size)
        self.even_shards = self.world_size > 1 if even_shards is None else bool(even_shards)
        self.epoch, self._passes = 0, 0  # a pass shuffles as epoch + passes before it (set_epoch resets)
        self._specs = {g: self.stores[0].groups[g] for g in self._file_groups}
        self._specs.update({k: ((), np.dtype(np.int64)) for k in self.keys if k in META_KEYS})
        # Units of work: (store, chunk name, selected steps, episode table [object_index, pose, start, length]).
        index = {o: i for i, o in enumerate(self.objects)}
        self._units = []
        for si, s in enumerate(self.stores):
            for c in s.chunks:
                rows = [(index[c["objects"][oi]], pose, start, length) for oi, pose, start, length, _ in c["episodes"]
                        if c["objects"][oi] in index]
                if rows:
                    eps = np.asarray(rows, dtype=np.int64)
                    self._units.append((si, c["name"], int(eps[:, 3].sum()), eps, len(rows) == len(c["episodes"])))
        self.steps = sum(u[2] for u in self._units)
        if not self._units:
            raise UgtError("the selected objects have no stored steps; check objects= and the store")

    def set_epoch(self, epoch: int) -> None:
        """Make the next pass shuffle as ``epoch`` (and later passes as epoch + 1, + 2, ...). Call it on
        every rank, as with DistributedSampler: before each pass, or once before a persistent-worker
        loader's first pass (the workers' copies count their own passes)."""
        self.epoch, self._passes = int(epoch), 0

    @property
    def next_epoch(self) -> int:
        """The epoch this object's next pass shuffles as. With workers the passes happen on the workers'
        copies, which this one does not see: there, name the epoch (``batches_per_shard(shards, epoch)``)."""
        return self.epoch + self._passes

    def _shard(self) -> tuple[int, int]:
        info = get_worker_info()
        workers, wid = (info.num_workers, info.id) if info is not None else (1, 0)
        return self.rank * workers + wid, self.world_size * workers

    def _order(self, epoch: int) -> np.ndarray:
        n = len(self._units)
        return np.random.default_rng([self.seed, epoch]).permutation(n) if self.shuffle else np.arange(n)

    def batches_per_shard(self, shards: int, epoch: int | None = None) -> list[int]:
        """Full batches each of ``shards`` shards yields in ``epoch`` (default ``next_epoch``), before any
        partial last batch."""
        order = self._order(self.next_epoch if epoch is None else int(epoch))
        return [sum(self._units[u][2] for u in order[s::shards]) // self.batch_size for s in range(shards)]

    def _load(self, unit) -> dict[str, np.ndarray]:
        si, name, steps, eps, whole = unit
        data = self.stores[si].read_chunk(name, self._file_groups) if self._file_groups else {}
        if not whole:  # keep only the selected objects' rows
            rows = np.concatenate([np.arange(s, s + n) for s, n in eps[:, 2:4]])
            data = {k: v[rows] for k, v in data.items()}
        if "object_index" in self._specs:
            data["object_index"] = np.repeat(eps[:, 0], eps[:, 3])
        if "pose_index" in self._specs:
            data["pose_index"] = np.repeat(eps[:, 1], eps[:, 3])
        return data

    def _emit(self, sources: list[dict], offs: np.ndarray, idx: np.ndarray, shared: bool) -> dict[str, torch.Tensor]:
        """Gather rows ``idx`` (indices into the sources laid end to end) into one batch.

        Sorting makes each source's rows one contiguous run of ``idx``, so the buffer is never
        concatenated: one ``np.take`` per (source, group) writes straight into the output."""
        idx = np.sort(idx)  # order inside a batch is irrelevant to the loss
        cuts = np.searchsorted(idx, offs)
        out = {}
        for k in self.keys:
            shape, dtype = self._specs[k]
            t = torch.empty((len(idx), *shape), dtype=torch.from_numpy(np.empty(0, dtype)).dtype)
            if shared:  # gather straight into shared memory: saves the copy the worker queue would make
                t.share_memory_()
            o = t.numpy()
            for j, src in enumerate(sources):
                a, b = cuts[j], cuts[j + 1]
                if b > a:
                    np.take(src[k], idx[a:b] - offs[j], axis=0, out=o[a:b], mode="clip")
            out[k] = t
        return out

    def __iter__(self):
        # Not a generator itself: the pass is counted when iter() is called (a worker calls it at the start
        # of each of the loader's epochs), not when the first batch is asked for.
        epoch = self.next_epoch
        self._passes += 1
        return self._batches(epoch)

    def _batches(self, epoch: int):
        shard, shards = self._shard()
        shared = get_worker_info() is not None
        order = self._order(epoch)
        mine = [self._units[u] for u in order[shard::shards]]
        limit = None
        if self.even_shards:
            limit = min(self.batches_per_shard(shards, epoch))
            if limit == 0:
                raise UgtError(f"{self.steps} steps over {shards} shards give no full batch of {self.batch_size}; "
                               "lower batch_size or use fewer workers/ranks")
        rng = np.random.default_rng([self.seed, epoch, shard, 1])
        B, done = self.batch_size, 0
        sources: list[dict] = []
        offs = np.zeros(1, np.int64)
        left = np.zeros(0, np.int64)  # rows not yet emitted, as indices into ``sources``
        for i in range(0, len(mine), self.buffer_chunks):
            new = [self._load(u) for u in mine[i:i + self.buffer_chunks]]
            # Keep only the old sources that still hold unsent rows (leftovers ride into the next buffer
            # without being copied), re-index those rows, then add every row of the new chunks.
            src_of = np.searchsorted(offs, left, side="right") - 1
            keep = np.unique(src_of)
            kept_len = np.array([offs[j + 1] - offs[j] for j in keep], np.int64)
            new_base = np.concatenate([[0], np.cumsum(kept_len)])
            left = left - offs[src_of] + new_base[np.searchsorted(keep, src_of)]
            sources = [sources[j] for j in keep] + new
            lens = [len(s[self.keys[0]]) for s in sources]
            offs = np.concatenate([[0], np.cumsum(lens)]).astype(np.int64)
            pool = np.concatenate([left, np.arange(new_base[-1], offs[-1], dtype=np.int64)])
            perm = pool[rng.permutation(len(pool))] if self.shuffle else pool
            full = len(perm) // B
            for b in range(full):
                if limit is not None and done >= limit:
                    return
                yield self._emit(sources, offs, perm[b * B:(b + 1) * B], shared)
                done += 1
            left = perm[full * B:]
        if len(left) and not self.drop_last and limit is None:
            yield self._emit(sources, offs, left, shared)


class EpisodeDataset(Dataset):
    """Whole trajectories, map-style: item i is ``{group: Tensor [L, ...], object_id, pose_index, teacher_hash}``.

    Use with ``DataLoader(ds, batch_size=None)`` (lengths differ). For a full pass prefer
    ``TrajectoryStore.iter_episodes``, which decodes each chunk once.
    """

    def __init__(self, stores, groups=None, objects=None):
        self.stores = _as_stores(stores)
        self.keys, self._file_groups = _resolve_groups(self.stores, groups)
        want = set(_resolve_objects(self.stores, objects))
        self.refs = [(si, r) for si, s in enumerate(self.stores) for r in s.episodes() if r.object_id in want]

    def __len__(self) -> int:
        return len(self.refs)

    def __getitem__(self, i: int) -> dict:
        si, ref = self.refs[i]
        arrays = self.stores[si].read_episode(ref, self._file_groups)
        out: dict = {k: torch.from_numpy(v) for k, v in arrays.items()}
        out.update(object_id=ref.object_id, pose_index=ref.pose_index, teacher_hash=ref.teacher_hash)
        return out


class ResidentSteps:
    """Every step a ``TrajectoryDataset`` selects, held in memory as tensors, served as shuffled full batches.

    ``prepare(rows) -> dict[name -> Tensor]`` turns ``chunk`` stored rows at a time (the dataset's keys, CPU
    tensors) into what the consumer wants, on its device; it runs once per row, at construction (distillation
    moves the groups to the GPU and computes the object feature there). After that a batch is one
    ``index_select`` per tensor: no chunk decoding, no host copies, no per-batch feature.

    Epoch e is one permutation of all N steps (from ``seed`` and e: a full shuffle, where the streaming
    reader mixes ``buffer_chunks`` chunks); rank r of ``world_size`` takes every world_size-th of it, starting
    at r, and yields ``batches_per_epoch = N // (batch_size * world_size)`` full batches, the same on every
    rank. ``batches(start)`` yields from global step ``start`` on, epoch after epoch, for a resume.
    For stores that fit in memory (demo_lease's 246,456 steps become 0.4 GiB of float32 student inputs)."""

    def __init__(self, ds: TrajectoryDataset, prepare, batch_size: int, seed: int = 0, rank: int = 0,
                 world_size: int = 1, chunk: int = 65536):
        if not 0 <= rank < world_size:
            raise UgtError(f"rank {rank} must be in [0, world_size={world_size})")
        self.batch_size, self.seed, self.rank, self.world_size = int(batch_size), int(seed), int(rank), int(world_size)
        parts: dict[str, list] = {}
        rows: dict[str, list] = {k: [] for k in ds.keys}
        held = 0

        def flush():
            nonlocal rows, held
            if held:
                out = prepare({k: torch.from_numpy(np.concatenate(v)) for k, v in rows.items()})
                for k, t in out.items():
                    parts.setdefault(k, []).append(t)
            rows, held = {k: [] for k in ds.keys}, 0

        for unit in ds._units:  # chunk by chunk, so that the raw rows in memory stay under ``chunk`` + one chunk
            data = ds._load(unit)
            for k in ds.keys:
                rows[k].append(data[k])
            held += len(data[ds.keys[0]])
            if held >= chunk:
                flush()
        flush()
        self.tensors = {k: torch.cat(v) for k, v in parts.items()}
        self.steps = len(next(iter(self.tensors.values())))
        self.device = next(iter(self.tensors.values())).device
        self.batches_per_epoch = self.steps // (self.batch_size * self.world_size)

    def nbytes(self) -> int:
        return sum(t.element_size() * t.numel() for t in self.tensors.values())

    def _order(self, epoch: int) -> torch.Tensor:
        perm = np.random.default_rng([self.seed, epoch, 2]).permutation(self.steps)
        return torch.from_numpy(perm[self.rank::self.world_size]).to(self.device)

    def batches(self, start: int = 0):
        if self.batches_per_epoch == 0:
            raise UgtError(f"{self.steps} steps over {self.world_size} rank(s) give no full batch of "
                           f"{self.batch_size}; lower student.batch_size")
        epoch, skip = divmod(int(start), self.batches_per_epoch)
        B = self.batch_size
        while True:
            mine = self._order(epoch)
            for b in range(skip, self.batches_per_epoch):
                idx = mine[b * B:(b + 1) * B]
                yield {k: t.index_select(0, idx) for k, t in self.tensors.items()}
            skip, epoch = 0, epoch + 1


def make_loader(dataset: TrajectoryDataset, num_workers: int = 0, pin_memory: bool = False,
                persistent_workers: bool = False, prefetch_factor: int = 2) -> DataLoader:
    """A DataLoader over ready batches (``batch_size=None``).

    Each pass over the loader is the dataset's next epoch. Without persistent workers, call
    ``dataset.set_epoch(e)`` before each pass (each new set of workers copies the dataset as it is then).
    With ``persistent_workers=True``, call ``dataset.set_epoch(e)`` once, before the loader's first pass
    (its workers copy the dataset then): they keep their copies and count passes themselves, so pass k
    reads epoch e + k; a later ``set_epoch`` on the main process's dataset does not reach them (build a
    new loader to jump epochs)."""
    kw = {"prefetch_factor": prefetch_factor, "persistent_workers": persistent_workers} if num_workers > 0 else {}
    return DataLoader(dataset, batch_size=None, num_workers=num_workers, pin_memory=pin_memory, **kw)


__all__ = ["TrajectoryDataset", "EpisodeDataset", "ResidentSteps", "make_loader"]

"""The trajectory store: append-only, chunked, compressed per-step arrays with a JSON manifest.

Layout of a store folder::

    manifest.json          source of truth: config, groups, codec, per-object counts and teacher hashes,
                           and per chunk its steps, episodes and the sha256 of every array's raw bytes
    .lock                  flock'ed by the one writer (released by the kernel when the writer dies)
    chunks/000000/         one zarr v3 group per chunk: one array per observation group, [steps, ...],
                           blosc-lz4 + byte shuffle; the group's attribute ``ugt_chunk`` repeats the
                           chunk's manifest record so a chunk describes itself
    chunks/.tmp-000001/    the chunk being written (never read)

A chunk holds whole episodes (an episode never spans chunks). The writer buffers a chunk in memory,
writes it into ``chunks/.tmp-NNNNNN``, fsyncs it, ``os.replace``s it to ``chunks/NNNNNN`` and then
rewrites the manifest (tmp + fsync + ``os.replace``). A killed writer therefore loses at most the chunk
in progress. On resume the writer deletes ``.tmp-*`` folders and *adopts* a chunk folder missing from
the manifest (killed between rename and manifest write) when its arrays match the sha256 in its own
record; otherwise it deletes it. Readers ignore such folders until a writer has adopted them.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import re
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np

from ugt import UgtError
from ugt.io import atomic_write_text, error_detail, fsync_path, os_error_fix, read_json, require_keys

FORMAT = "ugt.trajectories/1"
MANIFEST = "manifest.json"
CHUNKS = "chunks"
# Per-step keys the reader derives from the episode table; no observation group may use these names.
META_KEYS = ("object_index", "pose_index")
# blosc-lz4 with byte shuffle: about 2x faster to decode than zarr's default zstd on float data.
CODEC = {"name": "blosc", "cname": "lz4", "clevel": 5, "shuffle": "shuffle"}
# zarr chunk (block) size inside a store chunk: small enough that reading one episode decodes little.
BLOCK_BYTES = 4 << 20
_CHUNK_NAME = re.compile(r"^\d{6}$")


@dataclass(frozen=True)
class EpisodeRef:
    """Where one stored trajectory lives: rows ``start:start+length`` of chunk ``chunk``."""

    object_id: str
    pose_index: int
    length: int
    teacher_hash: str
    chunk: str
    start: int


# ----------------------------------------------------------------------------------------------- helpers

def _normalise_groups(groups: dict) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
    if not isinstance(groups, dict) or not groups:
        raise UgtError("groups must be a non-empty dict name -> (shape, dtype), e.g. {'action': ((24,), 'float32')}")
    out = {}
    for name, spec in groups.items():
        if not isinstance(name, str) or not re.match(r"^[A-Za-z_][A-Za-z0-9_]*$", name) or name in META_KEYS:
            raise UgtError(f"group name {name!r} is invalid; use letters, digits and _ (not {', '.join(META_KEYS)})")
        try:
            shape, dtype = spec
            shape = tuple(int(s) for s in (shape if isinstance(shape, (tuple, list)) else (shape,)))
            dtype = np.dtype(dtype)
        except (TypeError, ValueError) as exc:
            raise UgtError(f"group {name!r}: spec {spec!r} is not (shape, dtype): {exc}") from None
        if any(s <= 0 for s in shape) or dtype.kind not in "fiub":
            raise UgtError(f"group {name!r}: shape {shape} / dtype {dtype} invalid; use positive dims and a numeric dtype")
        out[name] = (shape, dtype)
    return out


def _groups_json(groups: dict) -> dict:
    return {n: {"shape": list(s), "dtype": d.name} for n, (s, d) in groups.items()}


def _groups_from_json(data: dict) -> dict:
    return {n: (tuple(g["shape"]), np.dtype(g["dtype"])) for n, g in data.items()}


def _sha256(a: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(a).view(np.uint8).data).hexdigest()


def _fsync_tree(root: Path) -> None:
    for dirpath, _, files in os.walk(root):
        for f in files:
            fsync_path(Path(dirpath) / f)
        fsync_path(Path(dirpath))


def _codec(compress: bool):
    from zarr.codecs import BloscCodec

    return [BloscCodec(cname=CODEC["cname"], clevel=CODEC["clevel"], shuffle=CODEC["shuffle"])] if compress else None


def _write_array(group, name: str, data: np.ndarray, compress: bool = True) -> None:
    """One array of a chunk (module level so tests can inject write errors)."""
    row = max(1, data[0].nbytes) if len(data) else 1
    block = max(1, min(len(data), BLOCK_BYTES // row))
    arr = group.create_array(name, shape=data.shape, dtype=data.dtype, chunks=(block, *data.shape[1:]),
                             compressors=_codec(compress), fill_value=0)
    arr[...] = data


def _open_chunk_group(path: Path):
    import zarr

    return zarr.open_group(str(path), mode="r")


def _read_arrays(path: Path, names, rows: slice | None = None) -> dict[str, np.ndarray]:
    g = _open_chunk_group(path)
    sel = slice(None) if rows is None else rows
    return {n: np.asarray(g[n][sel]) for n in names}


def _write_json_atomic(path: Path, text: str, durable: bool) -> None:
    """The manifest write (module level so tests can inject write errors)."""
    atomic_write_text(path, text, durable)


def _summarise(chunks: list[dict], objects: dict[str, dict] | None = None) -> dict[str, dict]:
    """Per-object trajectories, steps and teacher hashes from chunk records (added into ``objects``)."""
    objects = {} if objects is None else objects
    for c in chunks:
        for oi, _pose, _start, length, ti in c["episodes"]:
            o = objects.setdefault(c["objects"][oi], {"trajectories": 0, "steps": 0, "teachers": []})
            o["trajectories"] += 1
            o["steps"] += int(length)
            h = c["teachers"][ti]
            if h not in o["teachers"]:
                o["teachers"].append(h)
    return objects


def _verify_chunk(path: Path, record: dict, groups) -> None:
    """Raise UgtError naming the chunk when a file is missing, undecodable, or its bytes differ."""
    if not path.is_dir():
        raise UgtError(f"chunk {path} is listed in the manifest but missing; restore it or rebuild the store")
    for name in groups:
        try:
            a = _read_arrays(path, [name])[name]
        except Exception as exc:  # zarr/blosc raise assorted types for damaged files
            raise UgtError(f"chunk {path}: array {name!r} cannot be read ({type(exc).__name__}: {exc}); "
                           "the chunk is damaged: delete the store's copy and re-run rollout") from None
        if a.shape[0] != record["steps"] or _sha256(a) != record["sha256"].get(name):
            raise UgtError(f"chunk {path}: array {name!r} does not match its sha256 in the manifest; "
                           "the chunk is damaged: delete the store's copy and re-run rollout")


def _manifest_text(header: dict, chunk_texts: list[str]) -> str:
    # Chunk records are serialised once and cached, so a commit costs a join, not a full dump.
    head = json.dumps(header, indent=1)
    return head[:-2] + ',\n "chunks": [\n' + ",\n".join(chunk_texts) + "\n ]\n}\n"


# What to do about a manifest.json that is there but not a store's (a foreign or truncated file).
NOT_A_STORE_FIX = ("this folder is not a complete trajectory store: point --store at one written by `ugt rollout`, "
                   "or delete it and re-run the rollout")
_MANIFEST_KEYS = ("config", "groups", "objects", "trajectories", "steps", "chunks")
_CHUNK_KEYS = ("name", "steps", "objects", "teachers", "episodes", "sha256")


def _load_manifest(root: Path) -> dict:
    path = root / MANIFEST
    if not path.is_file():
        raise UgtError(f"no trajectory store at {root} ({MANIFEST} missing); pass the folder rollout wrote")
    what = "trajectory store manifest"
    m = read_json(path, what, NOT_A_STORE_FIX)
    if m.get("format") != FORMAT:
        raise UgtError(f"{path} has format {m.get('format')!r}, expected {FORMAT!r}; use a store written by this ugt")
    require_keys(m, _MANIFEST_KEYS, path, what, NOT_A_STORE_FIX)

    def bad(detail: str) -> UgtError:
        return UgtError(f"{path}: {detail}; {NOT_A_STORE_FIX}")

    try:
        _groups_from_json(m["groups"])
    except (TypeError, KeyError, ValueError, AttributeError):
        raise bad("'groups' is not a map of name -> {shape, dtype}") from None
    if not isinstance(m["objects"], dict) or not all(
            isinstance(v, dict) and {"trajectories", "steps", "teachers"} <= set(v) for v in m["objects"].values()):
        raise bad("'objects' is not a map of object id -> {trajectories, steps, teachers}")
    if not all(isinstance(m[k], int) for k in ("steps", "trajectories")):
        raise bad("'steps' and 'trajectories' must be integers")
    if not isinstance(m["chunks"], list):
        raise bad(f"'chunks' must be a list, not {type(m['chunks']).__name__}")
    for i, c in enumerate(m["chunks"]):
        if not isinstance(c, dict):
            raise bad(f"chunk record {i} is a {type(c).__name__}, not a JSON object")
        require_keys(c, _CHUNK_KEYS, path, f"{what}'s chunk record {i}", NOT_A_STORE_FIX)
    return m


# ------------------------------------------------------------------------------------------------ writer

class TrajectoryWriter:
    """Append whole episodes to a store; resumes an existing one (same config and groups).

    ``with TrajectoryWriter(root, config, groups) as w: w.add_episode(...)``. Only one writer per store
    (an flock on ``.lock``). ``stored()`` / ``has()`` tell rollout which (object, pose) pairs to skip.
    """

    def __init__(self, root, config: dict, groups: dict, chunk_steps: int = 8192, durable: bool = True,
                 compress: bool = True):
        self.root = Path(root)
        self.compress = bool(compress)  # off: bigger files, about 2x faster to read; chunks may mix both
        self.groups = _normalise_groups(groups)
        if int(chunk_steps) < 1:
            raise UgtError(f"chunk_steps={chunk_steps} must be >= 1 (default 8192)")
        self.chunk_steps = int(chunk_steps)
        self.durable = durable
        try:
            self.config = json.loads(json.dumps(config))
        except (TypeError, ValueError) as exc:
            raise UgtError(f"config is not JSON-serialisable ({exc}); pass plain dicts/lists/numbers/strings") from None
        self._check_folder()
        try:
            (self.root / CHUNKS).mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UgtError(f"cannot create the store folder {self.root}: {exc.strerror}; choose a writable path") from None
        self._lock = open(self.root / ".lock", "a")
        try:
            fcntl.flock(self._lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self._lock.close()
            raise UgtError(f"another writer holds {self.root / '.lock'}; wait for it or write to another folder") from None
        self._closed = False
        try:
            self._open_manifest()
            self.recovered = self._recover()
        except BaseException:
            self._release()
            raise
        self._buf = {n: np.empty((self.chunk_steps, *s), d) for n, (s, d) in self.groups.items()}
        self._fill = 0
        self._pending: list[tuple[str, int, int, int, str]] = []  # object, pose, start, length, teacher

    # -- setup
    def _check_folder(self) -> None:
        """Refuse a path that is a file, or a non-empty folder that is not a store (e.g. a library), before
        anything is written into it. Allowed without a manifest: what a writer killed before its first
        manifest write leaves (``chunks/``, ``.lock``, a manifest temporary file)."""
        root = self.root
        if root.exists() and not root.is_dir():
            raise UgtError(f"store path {root} is a file, not a folder; pass a new or empty folder, or an existing store")
        if not root.is_dir():
            return
        if (root / MANIFEST).exists():  # checked again under the lock; here so a mismatch writes nothing
            self._check_manifest(_load_manifest(root))
            return
        try:
            names = sorted(p.name for p in root.iterdir())
        except OSError as exc:
            raise UgtError(f"cannot list the store folder {root}: {exc.strerror}; choose a readable path") from None
        foreign = [n for n in names if n not in (CHUNKS, ".lock") and not n.startswith(f".{MANIFEST}.")]
        if foreign:
            shown = ", ".join(foreign[:3]) + (", ..." if len(foreign) > 3 else "")
            raise UgtError(f"{root} is not a trajectory store (no {MANIFEST}) and is not empty (holds {shown}); "
                           "pass a new or empty folder for the store, or an existing store")

    def _groups_mismatch(self, path: Path, stored: dict) -> str:
        """One short line on why the store's groups differ from the writer's."""
        vision = "partial_cloud"  # the camera group a vision rollout adds (ugt.teachers.rollout)
        if (vision in stored) != (vision in self.groups):
            if vision in stored:
                have, want, fix = "vision", "state", "add --vision (rollout.vision: true)"
            else:
                have, want, fix = "state", "vision", "drop --vision (rollout.vision: false)"
            return (f"{self.root} holds {have} trajectories but this run writes {want} ones (other observation "
                    f"groups); pass another --store for them, or {fix} to extend this store")
        missing = sorted(set(stored) - set(self.groups))
        extra = sorted(set(self.groups) - set(stored))
        if missing or extra:
            diff = "; ".join(x for x in (f"only the store has {missing}" if missing else "",
                                         f"only this run has {extra}" if extra else "") if x)
        else:
            n = next(k for k in stored if stored[k] != self.groups[k])
            (s1, d1), (s2, d2) = stored[n], self.groups[n]
            diff = f"group {n!r} is {list(s1)} {d1} in the store, {list(s2)} {d2} in this run"
        return (f"{path}: the store's observation groups differ from this run's ({diff}); write to another "
                "folder or use the same settings")

    def _check_manifest(self, m: dict) -> None:
        """Raise UgtError unless the store of manifest ``m`` can take this writer's episodes."""
        path = self.root / MANIFEST
        stored = _groups_from_json(m["groups"])
        if stored != self.groups:
            raise UgtError(self._groups_mismatch(path, stored))
        if m["config"] != self.config:
            raise UgtError(f"{path} was written with a different config; write to a new folder or resume "
                           "with the same config")

    def _open_manifest(self) -> None:
        path = self.root / MANIFEST
        if path.exists():
            m = _load_manifest(self.root)
            self._check_manifest(m)
            self._chunks = m["chunks"]
        else:
            self._chunks = []
        self._chunk_texts = [json.dumps(c, separators=(",", ":")) for c in self._chunks]
        self._rebuild_index()
        self._write_manifest()

    def _rebuild_index(self) -> None:
        self._stored: dict[str, set[int]] = {}
        self._steps = self._trajectories = 0
        self._summary: dict[str, dict] = {}
        for c in self._chunks:
            self._note_stored(c)

    def _note_stored(self, rec: dict) -> None:
        # Kept incrementally so a commit costs O(chunk), not O(store).
        self._steps += rec["steps"]
        self._trajectories += len(rec["episodes"])
        _summarise([rec], self._summary)
        for oi, pose, *_ in rec["episodes"]:
            self._stored.setdefault(rec["objects"][oi], set()).add(int(pose))

    def _recover(self) -> dict[str, list[str]]:
        """Delete half-written chunks; adopt complete ones the manifest missed (see module doc)."""
        chunks_dir = self.root / CHUNKS
        known = {c["name"] for c in self._chunks}
        out = {"removed_tmp": [], "adopted": [], "discarded": []}
        for d in sorted(chunks_dir.iterdir()):
            if d.name.startswith(".tmp-"):
                shutil.rmtree(d, ignore_errors=True)
                out["removed_tmp"].append(d.name)
            elif _CHUNK_NAME.match(d.name) and d.name not in known:
                try:
                    rec = dict(_open_chunk_group(d).attrs["ugt_chunk"])
                    if rec.get("name") != d.name:
                        raise UgtError("record names another chunk")
                    _verify_chunk(d, rec, self.groups)
                except Exception:
                    shutil.rmtree(d, ignore_errors=True)
                    out["discarded"].append(d.name)
                    continue
                self._append_record(rec)
                out["adopted"].append(d.name)
        if out["adopted"]:
            self._write_manifest()
        numbers = [int(c["name"]) for c in self._chunks]
        self._next = max(numbers) + 1 if numbers else 0
        return out

    def _append_record(self, rec: dict) -> None:
        self._chunks.append(rec)
        self._chunk_texts.append(json.dumps(rec, separators=(",", ":")))
        self._note_stored(rec)

    def _write_manifest(self) -> None:
        header = {"format": FORMAT, "config": self.config, "groups": _groups_json(self.groups),
                  "codec": CODEC if self.compress else {"name": "none"},
                  "trajectories": self._trajectories, "steps": self._steps,
                  "objects": dict(sorted(self._summary.items()))}
        _write_json_atomic(self.root / MANIFEST, _manifest_text(header, self._chunk_texts), self.durable)

    # -- public
    def stored(self) -> dict[str, set[int]]:
        """Pose indices already stored per object (committed chunks plus the chunk in memory)."""
        out = {k: set(v) for k, v in self._stored.items()}
        for obj, pose, *_ in self._pending:
            out.setdefault(obj, set()).add(pose)
        return out

    def has(self, object_id: str, pose_index: int) -> bool:
        return int(pose_index) in self._stored.get(object_id, ()) or any(
            o == object_id and p == int(pose_index) for o, p, *_ in self._pending)

    def add_episode(self, object_id: str, pose_index: int, arrays: dict, teacher_hash: str) -> None:
        """Buffer one trajectory (``arrays[name]`` is ``[L, *shape]`` for every group); commits full chunks."""
        if self._closed:
            raise UgtError(f"writer for {self.root} is closed; open a new TrajectoryWriter to append")
        if not isinstance(object_id, str) or not object_id:
            raise UgtError(f"object_id {object_id!r} must be a non-empty string (the library id)")
        if not isinstance(teacher_hash, str):
            raise UgtError(f"teacher_hash for {object_id} must be a string (the checkpoint's hash), got {teacher_hash!r}")
        where = f"episode ({object_id}, pose {pose_index})"
        missing, extra = set(self.groups) - set(arrays), set(arrays) - set(self.groups)
        if missing or extra:
            raise UgtError(f"{where}: groups missing {sorted(missing)} / unexpected {sorted(extra)}; "
                           f"pass exactly {sorted(self.groups)}")
        length = None
        clean = {}
        for name, (shape, dtype) in self.groups.items():
            a = np.asarray(arrays[name])
            if a.ndim != 1 + len(shape) or tuple(a.shape[1:]) != shape or (length is not None and len(a) != length):
                raise UgtError(f"{where}: group {name!r} has shape {a.shape}, expected [{length or 'L'}, "
                               f"{', '.join(map(str, shape))}] with one length L for all groups")
            length = len(a)
            if not np.can_cast(a.dtype, dtype, casting="same_kind"):
                raise UgtError(f"{where}: group {name!r} is {a.dtype}, cannot store as {dtype}; convert it first")
            if a.dtype.kind == "f" and not np.isfinite(a).all():
                raise UgtError(f"{where}: group {name!r} holds NaN/inf; drop the episode or fix the rollout")
            clean[name] = a
        if not 1 <= length <= self.chunk_steps:
            raise UgtError(f"{where}: length {length} must be in [1, chunk_steps={self.chunk_steps}]; "
                           "raise chunk_steps")
        if self._fill + length > self.chunk_steps:
            self.flush()
        s = self._fill
        for name, a in clean.items():
            self._buf[name][s:s + length] = a
        self._pending.append((object_id, int(pose_index), s, length, teacher_hash))
        self._fill += length
        if self._fill == self.chunk_steps:
            self.flush()

    def flush(self) -> None:
        """Commit the buffered episodes as one chunk (also done when a chunk fills and on close)."""
        if self._fill == 0:
            return
        import zarr

        name = f"{self._next:06d}"
        tmp, final = self.root / CHUNKS / f".tmp-{name}", self.root / CHUNKS / name
        objects = list(dict.fromkeys(p[0] for p in self._pending))
        teachers = list(dict.fromkeys(p[4] for p in self._pending))
        rec = {"name": name, "steps": self._fill, "objects": objects, "teachers": teachers,
               "episodes": [[objects.index(o), p, s, n, teachers.index(t)] for o, p, s, n, t in self._pending],
               "sha256": {}}
        data = {n: b[:self._fill] for n, b in self._buf.items()}
        # The buffer is dropped whatever happens: on failure the chunk's episodes are lost, as on a kill.
        self._fill, self._pending = 0, []
        renamed = False
        try:
            shutil.rmtree(tmp, ignore_errors=True)
            group = zarr.open_group(str(tmp), mode="w")
            for n, a in data.items():
                _write_array(group, n, a, self.compress)
                rec["sha256"][n] = _sha256(a)
            group.attrs["ugt_chunk"] = rec
            if self.durable:
                _fsync_tree(tmp)
            os.replace(tmp, final)
            renamed = True
            self._append_record(rec)
            self._write_manifest()
        except OSError as exc:
            if renamed:  # undo so the manifest and the folders agree
                self._chunks.pop()
                self._chunk_texts.pop()
                self._rebuild_index()
            shutil.rmtree(tmp, ignore_errors=True)
            shutil.rmtree(final, ignore_errors=True)
            why = os.strerror(exc.errno) if exc.errno else str(exc)
            raise UgtError(f"writing chunk {tmp} failed: {why}; its {len(rec['episodes'])} episodes were dropped; "
                           f"{os_error_fix(exc)}") from None
        self._next += 1

    def close(self) -> None:
        if self._closed:
            return
        try:
            self.flush()
        finally:
            self._release()

    def _release(self) -> None:
        self._closed = True
        try:
            fcntl.flock(self._lock, fcntl.LOCK_UN)
        finally:
            self._lock.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# ------------------------------------------------------------------------------------------------ reader

class TrajectoryStore:
    """A read-only view of a store as of its manifest when opened (see ``open_store``)."""

    def __init__(self, root):
        self.root = Path(root)
        self.manifest = _load_manifest(self.root)
        self.config: dict = self.manifest["config"]
        self.groups = _groups_from_json(self.manifest["groups"])
        self.chunks: list[dict] = self.manifest["chunks"]
        self._chunk_by_name = {c["name"]: c for c in self.chunks}
        summary = self.manifest["objects"]
        self.objects: list[str] = list(summary)
        self.teachers: dict[str, list[str]] = {o: list(v["teachers"]) for o, v in summary.items()}
        self.steps: int = int(self.manifest["steps"])
        self.trajectories: int = int(self.manifest["trajectories"])
        d = self.root / CHUNKS
        # Folders a reader skips: half-written or not (yet) adopted into the manifest.
        self.orphans = sorted(p.name for p in d.iterdir() if p.name not in self._chunk_by_name) if d.is_dir() else []

    def __repr__(self) -> str:
        return (f"TrajectoryStore({str(self.root)!r}: {len(self.objects)} objects, {self.trajectories} "
                f"trajectories, {self.steps} steps, {len(self.chunks)} chunks)")

    def counts(self) -> dict[str, dict[str, int]]:
        """``{object_id: {"trajectories": n, "steps": s}}``."""
        return {o: {"trajectories": v["trajectories"], "steps": v["steps"]} for o, v in self.manifest["objects"].items()}

    def stored(self) -> dict[str, set[int]]:
        out: dict[str, set[int]] = {}
        for c in self.chunks:
            for oi, pose, *_ in c["episodes"]:
                out.setdefault(c["objects"][oi], set()).add(int(pose))
        return out

    def chunk_path(self, name: str) -> Path:
        return self.root / CHUNKS / name

    def _check_groups(self, groups) -> list[str]:
        names = list(self.groups) if groups is None else list(groups)
        bad = [g for g in names if g not in self.groups]
        if bad:
            raise UgtError(f"groups {bad} are not in the store at {self.root}; choose from {sorted(self.groups)}")
        return names

    def episodes(self, object_id: str | None = None) -> list[EpisodeRef]:
        """Every stored trajectory (of one object, or all), in write order."""
        if object_id is not None and object_id not in self.manifest["objects"]:
            raise UgtError(f"object {object_id!r} has no trajectories in {self.root}; choose from its objects "
                           f"({', '.join(self.objects[:5])}{', ...' if len(self.objects) > 5 else ''})")
        out = []
        for c in self.chunks:
            for oi, pose, start, length, ti in c["episodes"]:
                if object_id is None or c["objects"][oi] == object_id:
                    out.append(EpisodeRef(c["objects"][oi], int(pose), int(length), c["teachers"][ti], c["name"], int(start)))
        return out

    def read_episode(self, ref: EpisodeRef, groups=None) -> dict[str, np.ndarray]:
        """The arrays ``[length, ...]`` of one trajectory (decodes only the blocks it spans)."""
        names = self._check_groups(groups)
        if ref.chunk not in self._chunk_by_name:
            raise UgtError(f"episode {ref} names chunk {ref.chunk}, which {self.root} does not hold")
        return _read_arrays(self.chunk_path(ref.chunk), names, slice(ref.start, ref.start + ref.length))

    def read_chunk(self, name: str, groups=None) -> dict[str, np.ndarray]:
        """Whole arrays ``[steps, ...]`` of one chunk."""
        names = self._check_groups(groups)
        rec = self._chunk_by_name.get(name)
        if rec is None:
            raise UgtError(f"chunk {name!r} is not in {self.root / MANIFEST}; choose one of store.chunks")
        try:
            out = _read_arrays(self.chunk_path(name), names)
        except UgtError:
            raise
        except Exception as exc:
            raise UgtError(f"chunk {self.chunk_path(name)} cannot be read ({type(exc).__name__}: {error_detail(exc)}); "
                           f"run `ugt trajectories verify {self.root}` and re-run rollout for a damaged chunk") from None
        for n, a in out.items():
            if a.shape[0] != rec["steps"]:
                raise UgtError(f"chunk {self.chunk_path(name)}: {n!r} has {a.shape[0]} rows, manifest says "
                               f"{rec['steps']}; the chunk is damaged")
        return out

    def iter_episodes(self, objects=None, groups=None) -> Iterator[tuple[EpisodeRef, dict[str, np.ndarray]]]:
        """All trajectories (optionally of some objects), one chunk read at a time; for evaluation/diversity."""
        want = None if objects is None else set(objects)
        for c in self.chunks:
            eps = [e for e in c["episodes"] if want is None or c["objects"][e[0]] in want]
            if not eps:
                continue
            data = self.read_chunk(c["name"], groups)
            for oi, pose, start, length, ti in eps:
                ref = EpisodeRef(c["objects"][oi], int(pose), int(length), c["teachers"][ti], c["name"], int(start))
                yield ref, {n: a[start:start + length] for n, a in data.items()}

    def verify(self) -> int:
        """Re-hash every array of every chunk against the manifest; raise UgtError naming a bad chunk.

        Returns the number of chunks checked."""
        for c in self.chunks:
            _verify_chunk(self.chunk_path(c["name"]), c, self.groups)
            total = sum(e[3] for e in c["episodes"])
            if total != c["steps"]:
                raise UgtError(f"chunk {self.chunk_path(c['name'])}: episodes cover {total} steps of "
                               f"{c['steps']}; the manifest is damaged")
        return len(self.chunks)


def open_store(root) -> TrajectoryStore:
    """Open a store read-only (a snapshot of its manifest; chunks committed later need a new open)."""
    return TrajectoryStore(root)


def store_bytes(root) -> int:
    """Bytes on disk under a store folder."""
    return sum(p.stat().st_size for p in Path(root).rglob("*") if p.is_file())


__all__ = ["EpisodeRef", "TrajectoryStore", "TrajectoryWriter", "open_store", "store_bytes", "META_KEYS", "FORMAT"]

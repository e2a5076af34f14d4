"""Build, import, read and summarise object libraries.

A library is a folder::

    DIR/library.json           format, how it was made (preset/config or import source), seed, counts per
                               split and category, every object's meta (paths relative to DIR), failures
    DIR/objects/<id>/...       one folder per object (see ugt.assets.process for its files)

Splits are ``train``, ``test_seen_category`` (new objects of training categories) and
``test_unseen_category`` (held-out categories). Procedural ids are ``<family>_<index:03d>``; for each seen
family, indices ``0 .. train_per_family-1`` are train and the next ``test_seen_per_family`` are
test_seen_category; each unseen family has ``test_unseen_per_family`` test_unseen_category objects.

Robustness: a bad mesh becomes a failure record (name + reason) and the build goes on; objects are written
to ``objects/.tmp-<id>-<pid>/`` and moved into place in one ``os.replace``; ``library.json`` is rewritten
atomically every few seconds and at the end, so a killed build resumes: finished objects whose files are
all there and whose build key (source + settings) matches are skipped, the rest are (re)built.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import shutil
import signal
import statistics
import time
from collections import Counter, deque
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from ugt import UgtError
from ugt.io import atomic_write_json, read_json, require_keys
from ugt.assets.process import SPLITS, MeshError, ObjectJob, ProcessParams, job_key, object_complete

LIBRARY_FORMAT = 1
DEFAULT_OBJECT_TIMEOUT_S = 900  # one object's build; the slowest default-library object takes ~20 s on one core
LIBRARY_JSON = "library.json"
# what every object entry of library.json must carry to be listed (the rest is read, and checked, on use)
OBJECT_KEYS = ("id", "category", "split", "paths")
_SAVE_EVERY_S = 5.0


# ------------------------------------------------------------------------------------------------ result


@dataclass
class BuildResult:
    """What one build/import run did."""

    library_dir: Path
    built: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)  # already complete from an earlier run
    failed: list[tuple[str, str]] = field(default_factory=list)  # (name, reason)
    usable: int = 0  # objects listed in library.json after the run
    seconds: float = 0.0
    notes: list[str] = field(default_factory=list)

    def summary(self) -> str:
        lines = [f"library {self.library_dir}: {len(self.built)} built, {len(self.skipped)} skipped "
                 f"(already built), {len(self.failed)} failed; {self.usable} objects usable "
                 f"({self.seconds:.1f} s)"]
        lines += [f"  note: {n}" for n in self.notes]
        lines += [f"  failed {name}: {reason}" for name, reason in self.failed]
        return "\n".join(lines)

    def exit_code(self) -> int:
        """0 when the library holds at least one usable object, else 1."""
        return 0 if self.usable > 0 else 1


# ------------------------------------------------------------------------------------------------ worker


def _resolve_scale(mesh, job: ObjectJob) -> float:
    """The factor applied to the source mesh: given, or decided from its size by the importer's unit rule."""
    if job.scale is not None:
        return float(job.scale)
    largest = float(np.max(np.ptp(np.asarray(mesh.vertices), axis=0))) if len(mesh.vertices) else 0.0
    if not np.isfinite(largest) or largest <= 0:
        return 1.0  # let the checks report the real problem
    units = job.source.get("units")
    if units == "auto":  # folder of meshes: metres, or unit-normalised if about a unit in size
        lo, hi = job.source["unit_range"]
        return job.source["unit_target"] / largest if lo < largest <= hi else 1.0
    if units == "prescaled_or_unit":  # UniDexGrasp++: files are pre-scaled; a unit mesh gets the scale
        return float(job.source["dataset_scale"]) if largest > job.source["unit_above"] else 1.0
    return 1.0


def _build_one(job: ObjectJob, library_dir: str, params: ProcessParams, timeout_s: int = 0) -> dict[str, Any]:
    """Build one object; never raises (the result says built or failed, with the reason).

    ``timeout_s`` > 0 arms SIGALRM with its default action: a build stuck in native code (CoACD, a
    boolean) cannot be interrupted from Python, so the worker process is killed instead and the parent
    reports the object as timed out (``_run``)."""
    armed = timeout_s > 0 and hasattr(signal, "SIGALRM")
    if armed:
        signal.signal(signal.SIGALRM, signal.SIG_DFL)
        signal.alarm(int(timeout_s))
    if os.environ.get("UGT_FAULT_CRASH_OBJECT") == job.id:
        os._exit(3)  # fault injection (tests): a worker dying in native code, without a Python exception
    if os.environ.get("UGT_FAULT_HANG_OBJECT") == job.id:
        time.sleep(3600)  # fault injection (tests): a build that never returns
    try:
        return _build_one_inner(job, library_dir, params)
    finally:
        if armed:
            signal.alarm(0)


def _build_one_inner(job: ObjectJob, library_dir: str, params: ProcessParams) -> dict[str, Any]:
    from ugt.assets.process import load_mesh, process_object

    try:
        src = job.source
        pieces = cloud = None
        if src["kind"] == "procedural":
            from ugt.assets.families import generate

            mesh, shape_params = generate(src["family"], src["seed"], src["index"], src["size"])
            source = dict(src, params=shape_params)
        elif src["kind"] == "file":
            mesh = load_mesh(src["path"])
            source = dict(src)
            if src.get("pieces_from_source"):
                # The dataset's own convex decomposition: its unmerged parts, one per hull.
                parts = mesh.split(only_watertight=False) if mesh.body_count <= 512 else []
                pieces = parts if len(parts) >= 2 else None
            if src.get("cloud") and Path(src["cloud"]).is_file():
                try:
                    cloud = np.load(src["cloud"])
                except Exception:
                    cloud = None
        else:
            raise MeshError(f"unknown source kind {src['kind']!r}")
        scale = _resolve_scale(mesh, job)
        meta = process_object(mesh, obj_id=job.id, category=job.category, split=job.split, scale=scale,
                              source=source, library_dir=Path(library_dir), params=params,
                              key=job_key(job.source, job.scale, params), source_pieces=pieces,
                              source_cloud=cloud)
        return {"status": "built", "id": job.id, "meta": meta}
    except (MeshError, UgtError) as exc:
        return {"status": "failed", "id": job.id, "reason": str(exc)}
    except Exception as exc:  # a library bug or a native-code error: a failure record, not a crash
        return {"status": "failed", "id": job.id, "reason": f"{type(exc).__name__}: {exc}"}


def _failure_name(job: ObjectJob) -> str:
    path = job.source.get("path") if job.source.get("kind") == "file" else None
    return f"{job.id} ({path})" if path else job.id


# ------------------------------------------------------------------------------------------------ runner


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _clear_stale_tmp(objects: Path) -> None:
    """Remove half-written objects of killed builds (their process is gone)."""
    if not objects.is_dir():
        return
    for d in objects.glob(".tmp-*"):
        try:
            pid = int(d.name.rsplit("-", 1)[1])
        except (IndexError, ValueError):
            pid = -1
        if pid == os.getpid() or pid <= 0 or not _pid_alive(pid):
            shutil.rmtree(d, ignore_errors=True)


def _counts(objects: list[dict]) -> dict[str, Any]:
    by_split = Counter(o["split"] for o in objects)
    by_cat = Counter(o["category"] for o in objects)
    split_cat: dict[str, dict[str, int]] = {}
    for o in objects:
        split_cat.setdefault(o["split"], {}).setdefault(o["category"], 0)
        split_cat[o["split"]][o["category"]] += 1
    return {"total": len(objects), "splits": {s: by_split.get(s, 0) for s in SPLITS},
            "categories": dict(sorted(by_cat.items())),
            "split_categories": {s: dict(sorted(split_cat.get(s, {}).items())) for s in SPLITS}}


def _run(jobs: list[ObjectJob], out: Path, params: ProcessParams, workers: int, limit: int | None,
         header: dict[str, Any], notes: list[str], timeout_s: int = DEFAULT_OBJECT_TIMEOUT_S) -> BuildResult:
    from tqdm import tqdm

    t_start = time.perf_counter()
    if workers < 1:
        raise UgtError(f"--workers {workers}: give at least 1 (or leave it out for one per core)")
    if limit is not None and limit < 1:
        raise UgtError(f"--limit {limit}: give at least 1 (or leave it out for every object)")
    if timeout_s < 0:
        raise UgtError(f"--object-timeout {timeout_s}: give seconds >= 0 (0 = no limit)")
    ids = [j.id for j in jobs]
    dup = [i for i, n in Counter(ids).items() if n > 1]
    if dup:
        raise UgtError(f"duplicate object id '{dup[0]}' in the job list; rename the source so ids differ")
    out = Path(out)
    objects_dir = out / "objects"
    try:
        objects_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UgtError(f"cannot create library folder {out} ({exc.strerror}); pass a writable --out") from None
    _clear_stale_tmp(objects_dir)

    previous: dict[str, Any] = {}
    try:
        previous = json.loads((out / LIBRARY_JSON).read_text())
    except (OSError, ValueError):
        pass
    if not isinstance(previous, dict):  # a foreign or damaged index: rebuilt from what is on disk
        previous = {}
    prev_fail = {f["id"]: f for f in previous.get("failures", []) if isinstance(f, dict) and "id" in f}

    keys = {j.id: job_key(j.source, j.scale, params) for j in jobs}
    selected = jobs[:limit] if limit else jobs
    result = BuildResult(library_dir=out, notes=list(notes))
    metas: dict[str, dict] = {}
    failures: dict[str, dict] = {}
    pending: list[ObjectJob] = []
    for j in jobs:
        meta = object_complete(objects_dir / j.id, keys[j.id])
        if meta is not None:
            metas[j.id] = meta
    for j in selected:
        if j.error:
            failures[j.id] = {"id": j.id, "name": _failure_name(j), "reason": j.error}
        elif j.id in metas:
            result.skipped.append(j.id)
        else:
            pending.append(j)
    for j in jobs[len(selected):]:  # not attempted this run: keep their earlier failure, if any
        if j.id not in metas and j.id in prev_fail:
            failures[j.id] = prev_fail[j.id]
    by_id = {j.id: j for j in jobs}

    def save(final: bool) -> None:
        listed = [metas[j.id] for j in jobs if j.id in metas]
        fails = [failures[j.id] for j in jobs if j.id in failures]
        record = dict(header)
        record.update(format=LIBRARY_FORMAT, created=previous.get("created") or header["updated"],
                      updated=datetime.now(timezone.utc).isoformat(timespec="seconds"),
                      complete=final and bool(listed) and len(listed) + len(fails) == len(jobs),
                      counts=_counts(listed), n_jobs=len(jobs), objects=listed, failures=fails)
        atomic_write_json(out / LIBRARY_JSON, record)

    def on_result(res: dict[str, Any]) -> None:
        job = by_id[res["id"]]
        if res["status"] == "built":
            metas[job.id] = res["meta"]
            failures.pop(job.id, None)
            result.built.append(job.id)
        else:
            failures[job.id] = {"id": job.id, "name": _failure_name(job), "reason": res["reason"]}

    bar = tqdm(total=len(selected), initial=len(selected) - len(pending), desc="objects", unit="obj",
               disable=None, dynamic_ncols=True)
    last_save = time.monotonic()
    try:
        save(final=False)
        todo = deque(pending)
        serial = False  # after a worker crash: one job per process, so the culprit is known
        while todo:
            n = 1 if serial else min(workers, len(todo))
            # spawn, not fork: forking a parent that already runs Warp/torch threads can deadlock the child
            pool = ProcessPoolExecutor(max_workers=n, mp_context=multiprocessing.get_context("spawn"))
            try:
                futs = {}
                batch = [todo.popleft()] if serial else [todo.popleft() for _ in range(len(todo))]
                started = time.monotonic()
                for job in batch:
                    futs[pool.submit(_build_one, job, str(out), params, timeout_s)] = job
                not_done = set(futs)
                while not_done:
                    done, not_done = wait(not_done, timeout=_SAVE_EVERY_S, return_when=FIRST_COMPLETED)
                    for fut in done:
                        job = futs[fut]
                        try:
                            on_result(fut.result())
                        except BrokenProcessPool:
                            if serial:
                                took = time.monotonic() - started
                                why = (f"timed out after {int(took)} s (--object-timeout {timeout_s}); a broken "
                                       "or huge mesh stalls the decomposition: repair or simplify it, or raise "
                                       "the limit") if timeout_s and took >= timeout_s else \
                                    ("the worker process died while building it (out of memory or a fault "
                                     "in native code)")
                                on_result({"status": "failed", "id": job.id, "reason": why})
                            else:
                                todo.append(job)
                                continue
                        except Exception as exc:
                            on_result({"status": "failed", "id": job.id, "reason": f"{type(exc).__name__}: {exc}"})
                        bar.update(1)
                    if time.monotonic() - last_save > _SAVE_EVERY_S:
                        save(final=False)
                        last_save = time.monotonic()
            except BaseException:
                # Ctrl-C or a bug here: drop queued jobs instead of waiting for all of them.
                pool.shutdown(wait=False, cancel_futures=True)
                raise
            pool.shutdown(wait=True)
            # A broken pool kills every worker, including ones mid-write: clear their .tmp folders.
            _clear_stale_tmp(objects_dir)
            if todo and not serial:
                serial = True
                todo = deque(sorted(todo, key=lambda j: ids.index(j.id)))
    finally:
        bar.close()
        save(final=True)
    result.failed = [(failures[j.id]["name"], failures[j.id]["reason"]) for j in selected if j.id in failures]
    result.usable = len(metas)
    result.seconds = time.perf_counter() - t_start
    return result


# -------------------------------------------------------------------------------------------- procedural


def procedural_jobs(cfg) -> list[ObjectJob]:
    """The jobs of a procedural library config, index-major (so --limit N samples many families)."""
    from ugt.assets.families import draw_size, family_names

    known = family_names()
    for fam in list(cfg.seen_families) + list(cfg.unseen_families):
        if fam not in known:
            raise UgtError(f"unknown object family '{fam}' in the library config: choose from {', '.join(known)}")
    both = set(cfg.seen_families) & set(cfg.unseen_families)
    if both:
        raise UgtError(f"family '{sorted(both)[0]}' is both seen and unseen in the library config; keep it in one list")
    plan: list[tuple[str, int, str]] = []
    n_seen = cfg.train_per_family + cfg.test_seen_per_family
    for i in range(max(n_seen, cfg.test_unseen_per_family)):
        for fam in cfg.seen_families:
            if i < n_seen:
                plan.append((fam, i, "train" if i < cfg.train_per_family else "test_seen_category"))
        for fam in cfg.unseen_families:
            if i < cfg.test_unseen_per_family:
                plan.append((fam, i, "test_unseen_category"))
    jobs = []
    for fam, i, split in plan:
        size = draw_size(cfg.seed, fam, i, cfg.min_size, cfg.max_size)
        src = {"kind": "procedural", "family": fam, "seed": int(cfg.seed), "index": i, "size": round(size, 6)}
        jobs.append(ObjectJob(id=f"{fam}_{i:03d}", category=fam, split=split, source=src, scale=1.0))
    return jobs


def _params_from_config(cfg) -> ProcessParams:
    return ProcessParams(density=cfg.density, cloud_points=cfg.cloud_points, coacd_threshold=cfg.coacd_threshold,
                         coacd_max_hulls=cfg.coacd_max_hulls, seed=cfg.seed)


def build_library(cfg, out: Path, preset: str = "default", workers: int | None = None,
                  limit: int | None = None, timeout_s: int = DEFAULT_OBJECT_TIMEOUT_S) -> BuildResult:
    """Build (or resume) the procedural library of ``cfg`` (a LibraryConfig) into ``out``."""
    jobs = procedural_jobs(cfg)
    n_workers = workers if workers is not None else (cfg.workers or os.cpu_count() or 1)
    header = {"kind": "procedural", "preset": preset, "seed": int(cfg.seed), "config": cfg.model_dump(),
              "updated": datetime.now(timezone.utc).isoformat(timespec="seconds")}
    return _run(jobs, Path(out), _params_from_config(cfg), n_workers, limit, header, [], timeout_s)


def import_library(path: Path, out: Path, fmt: str = "auto", workers: int | None = None,
                   limit: int | None = None, timeout_s: int = DEFAULT_OBJECT_TIMEOUT_S) -> BuildResult:
    """Import a folder of meshes or a UniDexGrasp++ / DexGraspNet dataset into the library ``out``."""
    from ugt.assets.config import LibraryConfig
    from ugt.assets.importers import scan

    fmt, jobs, notes = scan(Path(path), fmt)
    if not jobs:
        raise UgtError(f"no objects found in {path} as format '{fmt}'; check the folder or pass --format")
    d = {k: f.default for k, f in LibraryConfig.model_fields.items() if not f.is_required()}
    params = ProcessParams(density=d["density"], cloud_points=d["cloud_points"],
                           coacd_threshold=d["coacd_threshold"], coacd_max_hulls=d["coacd_max_hulls"], seed=d["seed"])
    header = {"kind": "import", "source_format": fmt, "source_path": str(Path(path).resolve()), "seed": params.seed,
              "config": params.key(), "preset": None,
              "updated": datetime.now(timezone.utc).isoformat(timespec="seconds")}
    n_workers = workers if workers is not None else (os.cpu_count() or 1)
    return _run(jobs, Path(out), params, n_workers, limit, header, notes, timeout_s)


# ------------------------------------------------------------------------------------------------ reader


@dataclass(frozen=True)
class LibraryObject:
    """One object of a library; paths are absolute."""

    root: Path
    meta: dict[str, Any]

    def _field(self, key: str, paths: bool = False):
        """One field of this object's library.json entry (``paths``: of its paths record), or a UgtError naming
        the library and the fix where the entry lacks it."""
        record = self.meta["paths"] if paths else self.meta
        if key not in record:
            where = f"paths record has no {key!r}" if paths else f"entry has no {key!r}"
            raise UgtError(f"{self.root / LIBRARY_JSON}: object {self.meta['id']!r}'s {where}; rebuild the library "
                           f"with `ugt assets build --out {self.root}` (or `ugt assets import DATA --out {self.root}`)")
        return record[key]

    @property
    def id(self) -> str:
        return self.meta["id"]

    @property
    def category(self) -> str:
        return self.meta["category"]

    @property
    def split(self) -> str:
        return self.meta["split"]

    @property
    def mass(self) -> float:
        return float(self._field("mass"))

    @property
    def inertia(self) -> np.ndarray:
        return np.asarray(self._field("inertia"), dtype=np.float64)

    @property
    def max_dim(self) -> float:
        return float(self._field("max_dim"))

    @property
    def convex(self) -> bool:
        return bool(self._field("convex"))

    @property
    def dir(self) -> Path:
        return self.root / self._field("dir", paths=True)

    @property
    def mesh_path(self) -> Path:
        return self.root / self._field("mesh", paths=True)

    @property
    def usd_path(self) -> Path:
        return self.root / self._field("usd", paths=True)

    @property
    def cloud_path(self) -> Path:
        return self.root / self._field("cloud", paths=True)

    @property
    def piece_paths(self) -> list[Path]:
        return [self.root / p for p in self._field("pieces", paths=True)]

    def _rebuild_fix(self) -> str:
        folder = self.root / self.meta["paths"].get("dir", f"objects/{self.id}")
        return (f"delete {folder} and re-run the command that built the library (`ugt assets build` or "
                f"`ugt assets import`, same --out {self.root}): it rebuilds what is missing")

    def cloud(self) -> np.ndarray:
        """float32 [N, 3] surface points in the object frame."""
        from ugt.io import load_npy

        cloud = load_npy(self.cloud_path, f"point cloud of {self.id}", self._rebuild_fix())
        if cloud.ndim != 2 or cloud.shape[1] != 3 or len(cloud) == 0:
            raise UgtError(f"{self.cloud_path}: the point cloud of {self.id} has shape {cloud.shape}, not [N, 3]; "
                           + self._rebuild_fix())
        return cloud

    def _load_mesh(self, path: Path, what: str):
        import trimesh

        try:  # trimesh raises many kinds of error on a damaged file
            mesh = trimesh.load(str(path), force="mesh", process=False)
        except Exception as exc:  # noqa: BLE001
            raise UgtError(f"{path}: the {what} of {self.id} is missing or unreadable ({type(exc).__name__}); "
                           + self._rebuild_fix()) from None
        if len(getattr(mesh, "faces", ())) == 0:
            raise UgtError(f"{path}: the {what} of {self.id} is missing or unreadable (no faces in it); "
                           + self._rebuild_fix())
        return mesh

    def mesh(self):
        return self._load_mesh(self.mesh_path, "mesh")

    def pieces(self) -> list:
        if not self.piece_paths:
            raise UgtError(f"{self.dir}: {self.id} lists no collision pieces; " + self._rebuild_fix())
        return [self._load_mesh(p, "collision piece") for p in self.piece_paths]


class Library:
    """A built library: objects by id, split and category."""

    def __init__(self, root: Path, record: dict[str, Any]):
        self.root = Path(root)
        self.record = record
        self.objects: dict[str, LibraryObject] = {m["id"]: LibraryObject(self.root, m) for m in record["objects"]}

    def __len__(self) -> int:
        return len(self.objects)

    def __iter__(self) -> Iterator[LibraryObject]:
        return iter(self.objects.values())

    def __getitem__(self, obj_id: str) -> LibraryObject:
        try:
            return self.objects[obj_id]
        except KeyError:
            raise UgtError(f"no object '{obj_id}' in library {self.root}; see `ugt assets info {self.root}`") from None

    def __contains__(self, obj_id: str) -> bool:
        return obj_id in self.objects

    @property
    def failures(self) -> list[dict]:
        return list(self.record.get("failures", []))

    def split(self, name: str) -> list[LibraryObject]:
        if name not in SPLITS:
            raise UgtError(f"unknown split '{name}': choose one of {', '.join(SPLITS)}")
        return [o for o in self if o.split == name]

    def category(self, name: str) -> list[LibraryObject]:
        return [o for o in self if o.category == name]

    def categories(self, split: str | None = None) -> list[str]:
        return sorted({o.category for o in self if split is None or o.split == split})

    def ids(self, split: str | None = None, category: str | None = None) -> list[str]:
        return [o.id for o in self
                if (split is None or o.split == split) and (category is None or o.category == category)]


def load_library(path: Path | str) -> Library:
    """Read ``DIR/library.json``; UgtError naming the folder if there is none or it is unreadable."""
    root = Path(path)
    f = root / LIBRARY_JSON
    if not f.is_file():
        raise UgtError(f"no {LIBRARY_JSON} in {root}: build one with `ugt assets build --out {root}` "
                       f"or `ugt assets import DATA --out {root}`")
    fix = f"rebuild it with `ugt assets build --out {root}` (or `ugt assets import DATA --out {root}`)"
    record = read_json(f, "library index", fix)
    if record.get("format") != LIBRARY_FORMAT or not isinstance(record.get("objects"), list):
        raise UgtError(f"{f}: unsupported library format {record.get('format')!r}; rebuild it with this ugt")
    for i, meta in enumerate(record["objects"]):
        if not isinstance(meta, dict):
            raise UgtError(f"{f}: object entry {i} is not a JSON object; {fix}")
        require_keys(meta, OBJECT_KEYS, f, f"library index's object entry {meta.get('id', i)!r}", fix)
        if not isinstance(meta["paths"], dict):
            raise UgtError(f"{f}: object {meta['id']!r} has no paths record; {fix}")
    return Library(root, record)


def _stats(values: list[float]) -> dict[str, float] | None:
    if not values:
        return None
    return {"min": min(values), "median": statistics.median(values), "max": max(values)}


def library_summary(path: Path | str) -> dict[str, Any]:
    """Counts per split and category, size and mass ranges, convex vs decomposed, failures."""
    lib = load_library(path)
    objs = list(lib)
    pieces = [int(o._field("n_pieces")) for o in objs]
    return {
        "library": str(lib.root),
        "kind": lib.record.get("kind"),
        "preset": lib.record.get("preset"),
        "source_format": lib.record.get("source_format"),
        "source_path": lib.record.get("source_path"),
        "complete": lib.record.get("complete"),
        "counts": _counts([o.meta for o in objs]),
        "max_dim_m": _stats([o.max_dim for o in objs]),
        "mass_kg": _stats([o.mass for o in objs]),
        "convex": sum(o.convex for o in objs),
        "decomposed": sum(not o.convex for o in objs),
        "pieces": {"total": sum(pieces), "max": max(pieces) if pieces else 0},
        "failures": lib.failures,
    }


def library_info(path: Path | str, as_json: bool = False) -> str:
    """A human summary of a library (or JSON with ``as_json``)."""
    s = library_summary(path)
    if as_json:
        return json.dumps(s, indent=1)
    c = s["counts"]
    how = f", preset {s['preset']}" if s.get("preset") else ""
    if s.get("source_format"):
        how = f" of {s['source_format']} from {s['source_path']}"
    lines = [f"library {s['library']} ({s['kind']}{how}"
             f"{'' if s['complete'] else ', incomplete: re-run the build to finish'}): {c['total']} objects"]
    for split in SPLITS:
        cats = c["split_categories"][split]
        detail = ", ".join(f"{k} {v}" for k, v in cats.items())
        lines.append(f"  {split}: {c['splits'][split]}" + (f" ({detail})" if detail else ""))
    lines.append(f"  categories: {len(c['categories'])}")
    if s["max_dim_m"]:
        d, m = s["max_dim_m"], s["mass_kg"]
        lines.append(f"  size (largest dimension): min {d['min'] * 100:.1f} cm, median {d['median'] * 100:.1f} cm, "
                     f"max {d['max'] * 100:.1f} cm")
        lines.append(f"  mass: min {m['min'] * 1000:.1f} g, median {m['median'] * 1000:.1f} g, "
                     f"max {m['max'] * 1000:.1f} g")
    lines.append(f"  collision: {s['convex']} convex (1 piece), {s['decomposed']} decomposed "
                 f"({s['pieces']['total']} pieces in all, at most {s['pieces']['max']} per object)")
    lines.append(f"  failures: {len(s['failures'])}")
    lines += [f"    {f['name']}: {f['reason']}" for f in s["failures"]]
    return "\n".join(lines)

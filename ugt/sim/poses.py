"""Settled tabletop poses: drop each object with a random rotation onto the table and keep it once at rest.

The paper stores 12K static poses per object (10K teacher training, 1K trajectory generation, 1K
evaluation) so that every reset draws a pose that is physically at rest; we do the same, batched: one
Newton model holds ``worlds`` worlds (table + one object each, objects mixed across worlds) and every
round re-drops all of them, so one round yields up to ``worlds`` poses.

Choices and why:
- SolverMuJoCo (MuJoCo Warp) with ``enable_multiccd``: a convex-mesh object resting on the table with a
  single contact point keeps rocking (measured: 0.2 rad/s after 2 s); multi-point contacts settle it to
  ~1e-8.
- Objects are convex-hull mesh shapes in every world: SolverMuJoCo only lets mesh geoms differ in count
  between worlds, so heterogeneous worlds need every object piece to be a mesh.
- The stored pose keeps the settled height and orientation but puts the centre back at the table
  centre (x = y = 0): the paper places every object at the table centre, and the drift from the drop
  carries no information.
- A pose counts as settled when, at the end of the round, linear speed < ``rest_lin_speed``, angular
  speed < ``rest_ang_speed`` and the object is on the table top (not fallen off, not sunk).

Output per object: ``objects/<id>/poses.npy`` float32 [count, 7] = (x, y, z, qx, qy, qz, qw) in the
world frame (table top at z = 0.6), and ``DIR/poses.json`` with per-object counts and the split ranges.
Both are written atomically; a re-run skips objects that are complete (resumable per object).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydantic import Field, model_validator

from ugt import UgtError
from ugt.config import StrictModel
from ugt.devices import resolve_device
from ugt.io import atomic_save_npy, atomic_write_json, load_npy, read_json, require_keys

TABLE_TOP_Z = 0.6
TABLE_HALF = (0.5, 0.5, 0.3)  # a 1 x 1 x 0.6 m box whose top is at z = 0.6


class PosesConfig(StrictModel):
    """The ``poses`` section of a preset."""

    train: int = Field(10_000, ge=1)  # teacher training poses
    rollout: int = Field(1_000, ge=1)  # trajectory-generation poses
    eval: int = Field(1_000, ge=1)  # evaluation poses
    worlds: int = Field(4096, ge=1, le=1 << 20)  # worlds per batch (one dropped object each)
    settle_seconds: float = Field(1.5, gt=0.0, le=30.0)
    dt: float = Field(1.0 / 120.0, gt=0.0, le=0.05)
    drop_height: float = Field(0.01, ge=0.0, le=0.5)  # lowest point this far above the table at release
    rest_lin_speed: float = Field(0.02, gt=0.0)
    rest_ang_speed: float = Field(0.3, gt=0.0)
    max_rounds: int = Field(50, ge=1)
    seed: int = 0
    device: str = "auto"  # auto = cuda if available, else cpu

    @property
    def count(self) -> int:
        return self.train + self.rollout + self.eval

    @model_validator(mode="after")
    def _device_known(self):
        if self.device not in ("auto", "cpu") and not self.device.startswith("cuda"):
            raise ValueError(f"device must be auto, cpu or cuda[:N], got {self.device!r}")
        return self

    def split_ranges(self) -> dict[str, list[int]]:
        """Index ranges [start, stop) of each use inside poses.npy."""
        a, b = self.train, self.train + self.rollout
        return {"train": [0, a], "rollout": [a, b], "eval": [b, self.count]}


@dataclass
class PoseObject:
    """What settling needs of one object: its id and its convex pieces (vertices [n,3], faces [m,3]) in
    the object frame (origin at the centre of mass)."""

    id: str
    pieces: list[tuple[np.ndarray, np.ndarray]]

    @property
    def vertices(self) -> np.ndarray:
        return np.concatenate([v for v, _ in self.pieces], axis=0)


def random_quaternions(rng: np.random.Generator, n: int) -> np.ndarray:
    """Uniform random unit quaternions (x, y, z, w), by normalising 4-d Gaussians."""
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return q


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate points v [..., 3] by unit quaternions q [..., 4] (x, y, z, w)."""
    u, w = q[..., :3], q[..., 3:4]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def drop_heights(objects: list[PoseObject], world_object: np.ndarray, quats: np.ndarray, margin: float) -> np.ndarray:
    """Centre height that puts each rotated object's lowest vertex ``margin`` above the table."""
    z = np.empty(len(world_object))
    verts = [o.vertices for o in objects]
    for w, (k, q) in enumerate(zip(world_object, quats)):
        z[w] = TABLE_TOP_Z + margin - rotate(q[None], verts[k]).min(axis=0)[2]
    return z


class _DropScene:
    """A Newton model of W worlds (table + one object each) stepped by SolverMuJoCo."""

    def __init__(self, objects: list[PoseObject], world_object: np.ndarray, cfg: PosesConfig, device: str):
        import newton
        import warp as wp

        self.wp = wp
        builder = newton.ModelBuilder()
        table_cfg = newton.ModelBuilder.ShapeConfig(mu=1.0)
        obj_cfg = newton.ModelBuilder.ShapeConfig(density=500.0, mu=1.0)
        templates: dict[int, object] = {}
        # One template world per object, copied with replicate() for each run of consecutive worlds: adding
        # shapes world by world cost ~3 ms a shape in Python (200 s for 16,384 worlds of 16-piece mugs).
        world_object = np.asarray(world_object)
        runs = np.flatnonzero(np.diff(world_object)) + 1
        for seg in np.split(world_object, runs):
            k = int(seg[0])
            if k not in templates:
                t = newton.ModelBuilder()
                t.add_shape_box(-1, xform=wp.transform((0.0, 0.0, TABLE_HALF[2]), wp.quat_identity()),
                                hx=TABLE_HALF[0], hy=TABLE_HALF[1], hz=TABLE_HALF[2], cfg=table_cfg)
                body = t.add_body(xform=wp.transform((0.0, 0.0, 1.0), wp.quat_identity()))
                for v, f in objects[k].pieces:
                    t.add_shape_convex_hull(body, mesh=newton.Mesh(v.astype(np.float32), f.astype(np.int32).ravel()),
                                            cfg=obj_cfg)
                templates[k] = t
            builder.replicate(templates[k], len(seg))
        self.model = builder.finalize(device=device)
        max_pieces = max(len(o.pieces) for o in objects)
        self.solver = newton.solvers.SolverMuJoCo(
            self.model, integrator="implicitfast", cone="elliptic", enable_multiccd=True,
            njmax=64 + 16 * max_pieces, nconmax=32 + 8 * max_pieces,
        )
        self.state0, self.state1 = self.model.state(), self.model.state()
        self.control = self.model.control()

    def drop(self, pos: np.ndarray, quat: np.ndarray, steps: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Release every world's object at (pos, quat), simulate, return final body_q [W,7] and body_qd [W,6]."""
        q = np.concatenate([pos, quat], axis=1).astype(np.float32)
        self.state0.joint_q.assign(q.ravel())
        self.state0.joint_qd.zero_()
        import newton

        newton.eval_fk(self.model, self.state0.joint_q, self.state0.joint_qd, self.state0)
        for _ in range(steps):
            self.solver.step(self.state0, self.state1, self.control, None, dt)
            self.state0, self.state1 = self.state1, self.state0
        return self.state0.body_q.numpy(), self.state0.body_qd.numpy()


def settled_mask(body_q: np.ndarray, body_qd: np.ndarray, cfg: PosesConfig) -> np.ndarray:
    """Which worlds ended at rest on the table top. body_qd's first three are linear, last three angular."""
    finite = np.isfinite(body_q).all(1) & np.isfinite(body_qd).all(1)
    lin = np.linalg.norm(np.nan_to_num(body_qd[:, :3]), axis=1)
    ang = np.linalg.norm(np.nan_to_num(body_qd[:, 3:]), axis=1)
    on_table = (np.abs(body_q[:, 0]) < TABLE_HALF[0] - 0.05) & (np.abs(body_q[:, 1]) < TABLE_HALF[1] - 0.05)
    above = body_q[:, 2] > TABLE_TOP_Z
    return finite & (lin < cfg.rest_lin_speed) & (ang < cfg.rest_ang_speed) & on_table & above


def settle(objects: list[PoseObject], cfg: PosesConfig, device: str, count: int | None = None,
           progress=None) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """Settle ``count`` (default cfg.count) poses for each object; return ({id: poses [count,7]}, {id: failure})."""
    count = count or cfg.count
    rng = np.random.default_rng(cfg.seed)
    per_object = max(1, min(cfg.worlds // max(1, len(objects)), count))
    world_object = np.repeat(np.arange(len(objects)), per_object)
    scene = _DropScene(objects, world_object, cfg, device)
    steps = int(round(cfg.settle_seconds / cfg.dt))
    kept: list[list[np.ndarray]] = [[] for _ in objects]
    have = np.zeros(len(objects), dtype=np.int64)
    for _ in range(cfg.max_rounds):
        if (have >= count).all():
            break
        quat = random_quaternions(rng, len(world_object))
        pos = np.zeros((len(world_object), 3))
        pos[:, 2] = drop_heights(objects, world_object, quat, cfg.drop_height)
        body_q, body_qd = scene.drop(pos, quat, steps, cfg.dt)
        ok = settled_mask(body_q, body_qd, cfg)
        for k in range(len(objects)):
            rows = body_q[(world_object == k) & ok]
            if len(rows) and have[k] < count:
                rows = rows[: count - have[k]].copy()
                rows[:, :2] = 0.0  # back to the table centre (see the module docstring)
                kept[k].append(rows.astype(np.float32))
                have[k] += len(rows)
        if progress is not None:
            progress(int(np.minimum(have, count).sum()), count * len(objects))
    poses, failed = {}, {}
    for k, obj in enumerate(objects):
        if have[k] >= count:
            poses[obj.id] = np.concatenate(kept[k])[:count]
        else:
            failed[obj.id] = (f"only {int(have[k])} of {count} drops came to rest in {cfg.max_rounds} rounds "
                              "(object too unstable or too small; raise max_rounds or settle_seconds)")
    return poses, failed


def load_pose_objects(library_dir: Path, ids: list[str] | None = None) -> list[PoseObject]:
    """Read the convex pieces of the library's objects (all, or the given ids)."""
    from ugt.assets.library import load_library

    lib = load_library(library_dir)
    entries = list(lib) if ids is None else [lib[i] for i in ids]
    return [PoseObject(e.id, [(np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64))
                              for m in e.pieces()]) for e in entries]


def generate_poses(library_dir: Path, cfg: PosesConfig, ids: list[str] | None = None,
                   batch_objects: int | None = None) -> dict:
    """Settle and store poses for the library's objects, resuming per object. Returns the manifest."""
    from tqdm import tqdm

    library_dir = Path(library_dir)
    if not (library_dir / "library.json").is_file():
        raise UgtError(f"{library_dir}: no library.json here; build one with `ugt assets build --out {library_dir}`")
    device = resolve_device(cfg.device)
    manifest_path = library_dir / "poses.json"
    manifest = _read_manifest(library_dir) if manifest_path.is_file() else {}
    if manifest and manifest.get("count") != cfg.count:
        raise UgtError(f"{manifest_path}: poses were made with count {manifest.get('count')}, not {cfg.count}; "
                       "delete poses.json and objects/*/poses.npy to regenerate, or use the same counts")
    made_with = manifest.get("config")
    manifest.update({"version": 1, "count": cfg.count, "splits": cfg.split_ranges(),
                     "config": cfg.model_dump(), "format": "float32 [count, 7] = x, y, z, qx, qy, qz, qw (world)"})
    manifest.setdefault("objects", {})
    if not isinstance(manifest["objects"], dict):
        raise UgtError(f"{manifest_path}: its 'objects' is not a JSON object; {_regenerate(library_dir)}")
    manifest["failed"] = {}
    objects = load_pose_objects(library_dir, ids)
    todo = [o for o in objects if not _complete(library_dir, o.id, cfg.count)]
    if not todo and made_with is not None:  # nothing settled by this run: keep the config of the run that did
        manifest["config"] = made_with          # (the demo_lease poses settled at home on the CPU, then a lease)
    # A batch holds as many objects as leave each at least ``count`` worlds, so one round usually suffices.
    batch = batch_objects or max(1, cfg.worlds // cfg.count)
    bar = tqdm(total=len(todo) * cfg.count, desc="settling poses", unit="pose", disable=not todo)
    t0 = time.time()
    for start in range(0, len(todo), batch):
        chunk = todo[start:start + batch]
        base = bar.n

        def progress(done, _total, base=base):
            bar.update(base + done - bar.n)

        poses, failed = settle(chunk, cfg, device, progress=progress)
        for oid, arr in poses.items():
            atomic_save_npy(library_dir / "objects" / oid / "poses.npy", arr)
            manifest["objects"][oid] = {"path": f"objects/{oid}/poses.npy", "count": int(len(arr))}
        manifest["failed"].update(failed)
        atomic_write_json(manifest_path, manifest)
    bar.close()
    for o in objects:
        if o.id not in manifest["objects"] and _complete(library_dir, o.id, cfg.count):
            manifest["objects"][o.id] = {"path": f"objects/{o.id}/poses.npy", "count": cfg.count}
    manifest["seconds_last_run"] = round(time.time() - t0, 2)
    atomic_write_json(manifest_path, manifest)
    return manifest


def _complete(library_dir: Path, oid: str, count: int) -> bool:
    path = library_dir / "objects" / oid / "poses.npy"
    if not path.is_file():
        return False
    try:
        return np.load(path, mmap_mode="r").shape == (count, 7)
    except (ValueError, OSError):
        return False


def require_poses(library_dir: Path, ids) -> None:
    """One error for all of ``ids`` that have no stored poses, instead of one run per missing object."""
    if not (Path(library_dir) / "poses.json").is_file():
        return  # load_poses says so
    have = _read_manifest(library_dir).get("objects", {})
    missing = [oid for oid in ids if oid not in have]
    if len(missing) > 1:
        more = ", ".join(missing[1:6]) + (", ..." if len(missing) > 6 else "")
        raise UgtError(f"{library_dir}: object '{missing[0]}' has no settled poses, nor have {len(missing) - 1} more "
                       f"of the {len(ids)} asked for ({more}); run `ugt poses --library {library_dir}` to settle "
                       "them, or pass --objects with objects that have poses")


def load_poses(library_dir: Path, oid: str, use: str) -> np.ndarray:
    """The stored poses of one object for one use: 'train', 'rollout' or 'eval'."""
    manifest_path = Path(library_dir) / "poses.json"
    if not manifest_path.is_file():
        raise UgtError(f"{library_dir}: no poses.json; run `ugt poses --library {library_dir}` first")
    manifest = _read_manifest(library_dir)
    require_keys(manifest, ("objects", "splits"), manifest_path, "poses manifest", _regenerate(library_dir))
    if oid not in manifest["objects"]:
        raise UgtError(f"{library_dir}: object '{oid}' has no settled poses; run `ugt poses --library {library_dir}`")
    if use not in manifest["splits"]:
        raise UgtError(f"unknown pose use '{use}': choose one of {', '.join(manifest['splits'])}")
    a, b = manifest["splits"][use]
    path = Path(library_dir) / manifest["objects"][oid]["path"]
    poses = load_npy(path, f"poses of {oid}", f"delete it and run `ugt poses --library {library_dir}` (it settles "
                     "the missing objects again)")
    if poses.ndim != 2 or poses.shape[1] != 7 or len(poses) < b:
        raise UgtError(f"{path}: the poses of {oid} have shape {poses.shape}, not [{manifest.get('count', b)}, 7]; "
                       f"delete it and run `ugt poses --library {library_dir}`")
    return poses[a:b]


def _regenerate(library_dir: Path) -> str:
    return f"delete it and objects/*/poses.npy, then run `ugt poses --library {library_dir}` to settle them again"


def _read_manifest(library_dir: Path) -> dict:
    """poses.json, or a one-line UgtError where it is damaged or not this project's."""
    return read_json(Path(library_dir) / "poses.json", "poses manifest", _regenerate(library_dir))

"""Turn one mesh into one library object: checked, centred, decomposed, sampled, weighed, written.

Every check that rejects a mesh raises :class:`MeshError` with a one-line reason; the library build turns
it into a failure record and goes on with the other objects. An object is written into
``objects/.tmp-<id>-<pid>/`` and moved into place with one ``os.replace``, so a folder named ``<id>`` is
always complete (see :func:`object_complete`).

Object folder (``objects/<id>/``), everything in the OBJECT FRAME (origin at the centre of mass of the
solid at uniform density, axes as the source's, metres):

- ``mesh.obj``         the checked watertight mesh
- ``pieces/piece_XXX.obj``  convex collision pieces (the hull if the mesh is convex, else CoACD's)
- ``cloud.npy``        float32 [cloud_points, 3] points on the surface (farthest-point sampled)
- ``object.usda``      rigid body with authored mass properties, visual mesh, one convex collider per piece
- ``meta.json``        id, category, split, scale, source, translation, sizes, mass properties, paths
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import time
import zlib
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from ugt import UgtError
from ugt.io import atomic_save_npy, error_detail, os_error_line

META_VERSION = 1
MESH_SUFFIXES = (".obj", ".stl", ".ply", ".glb", ".gltf", ".off")


class MeshError(Exception):
    """A mesh that cannot become a library object; the message is the reason shown to the user."""


@dataclass(frozen=True)
class ProcessParams:
    """Per-object processing settings (the library config's, plus the fixed sanity limits)."""

    density: float = 500.0
    cloud_points: int = 1024
    coacd_threshold: float = 0.08
    coacd_max_hulls: int = 16
    seed: int = 0
    # Largest dimension accepted after scaling: outside this is a unit mistake, not a tabletop object.
    min_dim: float = 0.01
    max_dim: float = 0.5
    # Mean wall thickness 2 x volume / area (a plate's thickness, a rod's radius) accepted: a held object sinks
    # about 2 mm into the fingers (median deepest hand-object contact of the scripted box and cylinder holds,
    # 2.1 / 2.2 mm: tools/hold_penetration.py), so a thinner sheet or shell is pierced. Of pybullet's random
    # objects 67 of 998 are under 2 mm; the thinnest of the rest is 3.0 mm.
    min_thickness: float = 0.002
    friction: float = 1.0
    # Dense surface samples per cloud point before farthest-point sampling.
    oversample: int = 20
    # A mesh within this fraction of its hull's volume is treated as convex (one piece: the hull).
    convex_tolerance: float = 0.015

    def key(self) -> dict[str, Any]:
        return asdict(self)


SPLITS = ("train", "test_seen_category", "test_unseen_category")


@dataclass
class ObjectJob:
    """One object to build: where its mesh comes from and where it goes.

    ``source`` is JSON-able: ``{"kind": "procedural", "family", "seed", "index", "size"}`` or
    ``{"kind": "file", "path", "format", "units", ...}`` (see ugt.assets.importers). ``scale`` is the factor
    applied to the source mesh, or None to decide from the mesh (``units``). ``error`` marks an entry known
    to be unbuildable before any work (e.g. a split entry without a mesh).
    """

    id: str
    category: str
    split: str
    source: dict[str, Any]
    scale: float | None = 1.0
    error: str | None = None


# CoACD "fast settings": no manifold preprocessing (our meshes are checked watertight first), a coarse
# sampling resolution and a shallow tree search; about 2-5 s per object on one core instead of 10-30 s.
COACD_FAST = dict(preprocess_mode="off", resolution=500, mcts_nodes=10, mcts_iterations=40, mcts_max_depth=2)


def job_key(source: dict[str, Any], scale: float, params: ProcessParams) -> str:
    """A digest of everything that determines an object's files; a resumed build rebuilds on mismatch."""
    blob = json.dumps({"v": META_VERSION, "source": source, "scale": scale, "params": params.key()},
                      sort_keys=True, default=str)
    return hashlib.sha1(blob.encode()).hexdigest()[:16]


def object_seed(obj_id: str, seed: int) -> int:
    """A stable per-object seed (Python's hash() is salted per process)."""
    return (zlib.crc32(obj_id.encode()) ^ (seed * 2654435761)) & 0x7FFFFFFF


# ---------------------------------------------------------------------------------------------- loading


def load_mesh(path: str | Path) -> trimesh.Trimesh:
    """Read a mesh file (scenes are flattened with their transforms); MeshError if unreadable or empty."""
    path = Path(path)
    if not path.is_file():
        raise MeshError(f"no mesh file at {path}")
    if path.stat().st_size == 0:
        raise MeshError("empty file (0 bytes)")
    try:
        loaded = trimesh.load(str(path), force="mesh", process=False)
    except Exception as exc:  # trimesh raises many types on garbage input
        detail = error_detail(exc) or "no detail"
        raise MeshError(f"unreadable mesh file: not a valid {path.suffix or 'mesh'} file "
                        f"({type(exc).__name__}: {detail}); re-export it") from None
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.vertices) == 0 or len(loaded.faces) == 0:
        raise MeshError("the file holds no triangles (empty or not a mesh)")
    return loaded


# -------------------------------------------------------------------------------------------- checking


def _open_edges(mesh: trimesh.Trimesh) -> int:
    return len(trimesh.grouping.group_rows(mesh.edges_sorted, require_count=1))


def _clean(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    mesh = trimesh.Trimesh(vertices=np.asarray(mesh.vertices, dtype=np.float64),
                           faces=np.asarray(mesh.faces, dtype=np.int64), process=False)
    mesh.merge_vertices(merge_tex=True, merge_norm=True)
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.update_faces(mesh.unique_faces())
    mesh.remove_unreferenced_vertices()
    return mesh


def _nonmanifold_edges(mesh: trimesh.Trimesh) -> int:
    _, count = np.unique(mesh.edges_sorted, axis=0, return_counts=True)
    return int((count > 2).sum())


# MeshFix may close a shell by dropping the parts it cannot mend; it is kept only where every extent keeps this.
MESHFIX_MIN_EXTENT = 0.9


def _meshfix(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """One shell closed by MeshFix (holes of any size, non-manifold edges, self-intersections), marked in its
    metadata; MeshError if it lost more than 10% of any extent doing so."""
    import pymeshfix  # only for meshes trimesh cannot close: real scans and CAD exports with gaps

    fixer = pymeshfix.MeshFix(np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int32))
    fixer.repair()
    fixed = trimesh.Trimesh(vertices=np.asarray(fixer.points), faces=np.asarray(fixer.faces), process=False)
    if len(fixed.faces) < 4:
        raise MeshError("MeshFix could not close the mesh (nothing left); close it in a modeller")
    kept = fixed.extents / np.maximum(mesh.extents, 1e-12)
    if kept.min() < MESHFIX_MIN_EXTENT:
        raise MeshError(f"MeshFix closed the mesh only by dropping parts (extents {np.round(fixed.extents, 4).tolist()} "
                        f"of {np.round(mesh.extents, 4).tolist()} m); close the mesh in a modeller")
    fixed = _clean(fixed)
    trimesh.repair.fix_normals(fixed)
    fixed.metadata["repair"] = f"closed by MeshFix (extents kept {kept.min():.1%} or more)"
    return fixed


def _close_with_trimesh(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """Merge, drop degenerate faces, fill holes, orient; the result may still be open."""
    mesh = _clean(mesh)
    if len(mesh.faces) == 0:
        raise MeshError("no non-degenerate triangles (zero volume)")
    if not mesh.is_watertight:
        trimesh.repair.fill_holes(mesh)
    trimesh.repair.fix_normals(mesh)
    return mesh


def _close_with_meshfix(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """``mesh`` as it is if watertight, else closed by MeshFix; MeshError naming the open and non-manifold edges."""
    if mesh.is_watertight:
        return mesh
    opened, shared = _open_edges(mesh), _nonmanifold_edges(mesh)
    try:
        fixed = _meshfix(mesh)
    except MeshError as exc:
        raise MeshError(f"not watertight after repair (merge vertices, fix normals, fill holes): {opened} open "
                        f"edges and {shared} edges of more than two faces remain, and {exc}") from None
    if fixed.is_watertight:
        return fixed
    raise MeshError(f"not watertight after repair (merge vertices, fix normals, fill holes, MeshFix): {opened} "
                    f"open edges and {shared} edges of more than two faces; close the mesh in a modeller")


def _repair(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """Merge, drop degenerate faces, orient, fill holes, then MeshFix for what trimesh cannot close; MeshError
    naming the open and non-manifold edges if still not watertight."""
    return _close_with_meshfix(_close_with_trimesh(mesh))


def _fuse(bodies: list[trimesh.Trimesh]) -> trimesh.Trimesh:
    """Repair each shell and fuse them into one solid (manifold3d boolean union)."""
    repaired = [_repair(b) for b in bodies if len(b.faces) >= 4]
    if not repaired:
        raise MeshError("no closed shell in the mesh (zero volume)")
    if len(repaired) == 1:
        return repaired[0]
    try:
        fused = trimesh.boolean.union(repaired, engine="manifold")
    except Exception as exc:
        raise MeshError(f"{len(repaired)} separate shells could not be fused into one solid ({exc})") from None
    closed = _close_with_trimesh(fused)
    if closed.is_watertight or not fused.is_watertight:
        fused = _close_with_meshfix(closed)
    # else: manifold's union is watertight as it came, and merging its near-duplicate vertices opened it
    # (pybullet's self-intersecting random objects): the union is kept as manifold returned it
    notes = sorted({b.metadata["repair"] for b in repaired if "repair" in b.metadata})
    if notes and "repair" not in fused.metadata:
        fused.metadata["repair"] = f"{sum('repair' in b.metadata for b in repaired)} of {len(repaired)} shells " \
            + "; ".join(notes)
    return fused


def _solidify(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """One watertight shell from a mesh, trying: the merged mesh; its shells fused; its unmerged parts fused.

    The last covers a convex decomposition saved as one file, whose touching pieces share vertices once merged.
    """
    merged = _clean(mesh)  # merge first: STL stores every triangle's corners separately
    try:
        if merged.body_count <= 1:
            return _repair(merged)
        return _fuse(merged.split(only_watertight=False))
    except MeshError as first:
        error = first
    if mesh.body_count <= 512:  # beyond that it is triangle soup, not a handful of pieces
        parts = mesh.split(only_watertight=False)
        if len(parts) >= 2:
            try:
                return _fuse(parts)
            except MeshError:
                pass
    raise error


def check_mesh(mesh: trimesh.Trimesh, scale: float, params: ProcessParams) -> trimesh.Trimesh:
    """Scale, validate and repair into one watertight, outward-oriented solid; MeshError with a reason."""
    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.faces)
    if len(v) == 0 or len(f) == 0:
        raise MeshError("the mesh has no triangles")
    bad = ~np.isfinite(v).all(axis=1)
    if bad.any():
        kinds = ("NaN" if np.isnan(v).any() else "") + ("/" if np.isnan(v).any() and np.isinf(v).any() else "") \
            + ("inf" if np.isinf(v).any() else "")
        raise MeshError(f"{int(bad.sum())} vertices are not finite ({kinds}); fix or re-export the mesh")
    if f.min() < 0 or f.max() >= len(v):
        raise MeshError("faces index vertices that do not exist; re-export the mesh")
    if not (np.isfinite(scale) and scale > 0):
        raise MeshError(f"scale {scale} is not a positive number")
    mesh = trimesh.Trimesh(vertices=v * scale, faces=f, process=False)
    ext = mesh.extents
    largest = float(ext.max())
    if largest <= 0:
        raise MeshError("zero volume: all vertices coincide")
    if not (params.min_dim <= largest <= params.max_dim):
        raise MeshError(f"largest dimension {largest:.4g} m (after scale {scale:g}) is outside "
                        f"[{params.min_dim:g}, {params.max_dim:g}] m; give the mesh in metres or fix its scale")
    if float(ext.min()) <= 1e-4 * largest:
        raise MeshError(f"zero volume: the mesh is flat (extents {np.round(ext, 5).tolist()} m)")

    mesh = _solidify(mesh)
    if mesh.volume < 0:
        mesh.invert()  # keeps metadata (the repair note)
    volume = float(mesh.volume)
    if volume <= 1e-6 * largest**3:
        raise MeshError(f"zero volume ({volume:.3g} m^3): the mesh encloses no solid")
    thickness = 2.0 * volume / float(mesh.area)
    if thickness < params.min_thickness:
        raise MeshError(f"mean wall thickness {thickness * 1e3:.2f} mm (2 x volume / area) is below "
                        f"{params.min_thickness * 1e3:g} mm: a sheet or thin shell, which fingers pierce; "
                        "thicken or solidify the mesh")
    return mesh


# ------------------------------------------------------------------------------------------ processing


def mass_properties(mesh: trimesh.Trimesh, density: float) -> dict[str, Any]:
    """Mass, centre of mass and inertia about the centre of mass (mesh frame) of the uniform solid."""
    props = trimesh.triangles.mass_properties(mesh.triangles, density=density)
    return {"mass": float(props["mass"]), "com": np.asarray(props["center_mass"], dtype=np.float64),
            "inertia": np.asarray(props["inertia"], dtype=np.float64), "volume": float(props["volume"])}


def principal_axes(inertia: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(diagonal, quaternion wxyz) with inertia = R diag R^T, R a proper rotation (USD principalAxes)."""
    vals, vecs = np.linalg.eigh(0.5 * (inertia + inertia.T))
    if np.linalg.det(vecs) < 0:
        vecs[:, 2] = -vecs[:, 2]
    return np.maximum(vals, 0.0), _quat_from_matrix(vecs)


def _quat_from_matrix(r: np.ndarray) -> np.ndarray:
    tr = np.trace(r)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = 2.0 * np.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
        q = [(r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
    elif r[1, 1] > r[2, 2]:
        s = 2.0 * np.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
        q = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
        q = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s]
    q = np.asarray(q)
    return q / np.linalg.norm(q)


def _hull(vertices: np.ndarray) -> trimesh.Trimesh | None:
    try:
        h = trimesh.convex.convex_hull(np.asarray(vertices, dtype=np.float64))
    except Exception:  # Qhull refuses flat or tiny point sets
        return None
    return h if len(h.faces) >= 4 and h.volume > 0 else None


def decompose(mesh: trimesh.Trimesh, params: ProcessParams, seed: int) -> tuple[list[trimesh.Trimesh], bool, str]:
    """Convex pieces: [hull] if the mesh is convex within tolerance, else CoACD's hulls.

    Returns (pieces, convex, note); note says when CoACD was unusable and the hull stood in.
    """
    hull = mesh.convex_hull
    if mesh.volume >= (1.0 - params.convex_tolerance) * hull.volume:
        return [hull], True, ""
    import coacd

    coacd.set_log_level("error")
    parts = coacd.run_coacd(coacd.Mesh(np.asarray(mesh.vertices), np.asarray(mesh.faces)),
                            threshold=params.coacd_threshold, max_convex_hull=params.coacd_max_hulls,
                            seed=seed % (2**31 - 1), **COACD_FAST)
    pieces = [h for h in (_hull(p[0]) for p in parts) if h is not None]
    if not pieces:
        return [hull], False, "CoACD returned no usable piece; the convex hull stands in"
    return pieces, False, ""


def sample_cloud(mesh: trimesh.Trimesh, n: int, seed: int, oversample: int = 20) -> np.ndarray:
    """n surface points spread evenly: oversample x n uniform-area samples, reduced by farthest-point sampling."""
    import fpsample

    dense, _ = trimesh.sample.sample_surface(mesh, max(n * oversample, n), seed=seed)
    dense = np.asarray(dense, dtype=np.float64)
    idx = fpsample.bucket_fps_kdtree_sampling(dense, n, start_idx=int(seed % len(dense)))
    return dense[np.asarray(idx, dtype=np.int64)].astype(np.float32)


def cloud_from_source(points: np.ndarray, mesh: trimesh.Trimesh, n: int, tol: float = 2e-3) -> np.ndarray | None:
    """Reuse a dataset's point cloud (already in the mesh frame) if it lies on this surface; else None."""
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] < 3 or len(pts) < n or not np.isfinite(pts[:, :3]).all():
        return None
    pts = pts[:, :3]
    if len(pts) > n:
        import fpsample

        pts = pts[np.asarray(fpsample.bucket_fps_kdtree_sampling(pts, n, start_idx=0), dtype=np.int64)]
    _, dist, _ = trimesh.proximity.closest_point(mesh, pts)
    if float(np.max(dist)) > tol:
        return None
    return pts.astype(np.float32)


# --------------------------------------------------------------------------------------------- writing


def object_complete(obj_dir: Path, key: str | None = None) -> dict[str, Any] | None:
    """The object's meta if its folder is complete (every listed file present, key matching), else None."""
    meta_path = obj_dir / "meta.json"
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, ValueError):
        return None
    if key is not None and meta.get("build_key") != key:
        return None
    root = obj_dir.parent.parent
    paths = meta.get("paths") or {}
    files = [paths.get(k) for k in ("mesh", "cloud", "usd")] + list(paths.get("pieces") or [])
    if None in files or len(paths.get("pieces") or []) != meta.get("n_pieces"):
        return None
    for rel in files:
        p = root / rel
        if not p.is_file() or p.stat().st_size == 0:
            return None
    return meta


def process_object(
    mesh: trimesh.Trimesh,
    *,
    obj_id: str,
    category: str,
    split: str,
    scale: float,
    source: dict[str, Any],
    library_dir: Path,
    params: ProcessParams,
    key: str,
    source_pieces: list[trimesh.Trimesh] | None = None,
    source_cloud: np.ndarray | None = None,
) -> dict[str, Any]:
    """Check, centre, decompose, sample and write one object atomically; returns its meta dict.

    ``source_pieces`` (a dataset's own convex decomposition, same frame as ``mesh`` before scaling) replace
    CoACD; ``source_cloud`` (same frame as the scaled mesh) is reused if it lies on the surface.
    """
    from ugt.assets.object_usd import write_object_usd

    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    mesh = check_mesh(mesh, scale, params)
    repaired = mesh.metadata.get("repair", "")
    mp = mass_properties(mesh, params.density)
    translation = -mp["com"]
    mesh.apply_translation(translation)
    mp = mass_properties(mesh, params.density)  # about the new origin: com ~ 0, inertia unchanged
    timings["check"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    seed = object_seed(obj_id, params.seed)
    note = ""
    if source_pieces:
        pieces = []
        for p in source_pieces:
            h = _hull(np.asarray(p.vertices) * scale + translation)
            if h is not None:
                pieces.append(h)
        convex = len(pieces) == 1
        if not pieces:
            pieces, convex, note = decompose(mesh, params, seed)
            note = note or "the source's decomposition was unusable; decomposed again"
    else:
        pieces, convex, note = decompose(mesh, params, seed)
    timings["decompose"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    cloud = None
    cloud_source = "sampled"
    if source_cloud is not None:
        shifted = np.asarray(source_cloud, dtype=np.float64)[:, :3] + translation
        cloud = cloud_from_source(shifted, mesh, params.cloud_points)
        cloud_source = "dataset" if cloud is not None else "sampled (the dataset's cloud was off the surface)"
    if cloud is None:
        cloud = sample_cloud(mesh, params.cloud_points, seed, params.oversample)
    timings["cloud"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    objects = library_dir / "objects"
    objects.mkdir(parents=True, exist_ok=True)
    final = objects / obj_id
    tmp = objects / f".tmp-{obj_id}-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    try:
        (tmp / "pieces").mkdir(parents=True)
        mesh.export(tmp / "mesh.obj")
        piece_names = []
        for i, p in enumerate(pieces):
            name = f"piece_{i:03d}.obj"
            p.export(tmp / "pieces" / name)
            piece_names.append(name)
        atomic_save_npy(tmp / "cloud.npy", cloud)  # serialised in memory: a short write keeps its errno
        diag, quat = principal_axes(mp["inertia"])
        write_object_usd(tmp / "object.usda", name=obj_id, mesh=mesh, pieces=pieces, mass=mp["mass"],
                         diag_inertia=diag, principal_quat=quat, friction=params.friction,
                         density=params.density)
        rel = lambda name: f"objects/{obj_id}/{name}"  # noqa: E731 - paths as they will be after the move
        ext = mesh.extents
        meta = {
            "format": META_VERSION,
            "id": obj_id,
            "category": category,
            "split": split,
            "scale": float(scale),
            "source": source,
            "translation": [float(x) for x in translation],
            "extents": [float(x) for x in ext],
            "max_dim": float(ext.max()),
            "volume": mp["volume"],
            "density": params.density,
            "mass": mp["mass"],
            "com": [0.0, 0.0, 0.0],
            "inertia": [[float(x) for x in row] for row in mp["inertia"]],
            "inertia_diag": [float(x) for x in diag],
            "principal_axes_wxyz": [float(x) for x in quat],
            "convex": bool(convex),
            "n_pieces": len(pieces),
            "cloud_points": int(len(cloud)),
            "cloud_source": cloud_source,
            "friction": params.friction,
            "note": "; ".join(n for n in (repaired, note) if n),
            "paths": {
                "dir": f"objects/{obj_id}",
                "mesh": rel("mesh.obj"),
                "cloud": rel("cloud.npy"),
                "usd": rel("object.usda"),
                "pieces": [rel(f"pieces/{n}") for n in piece_names],
            },
            "build_key": key,
        }
        timings["write"] = time.perf_counter() - t0
        meta["timings_s"] = {k: round(v, 4) for k, v in timings.items()}
        (tmp / "meta.json").write_text(json.dumps(meta, indent=1))
        if final.exists():
            shutil.rmtree(final)  # a stale or broken copy; os.replace cannot replace a non-empty folder
        os.replace(tmp, final)
    except OSError as exc:  # a full disk, a read-only folder: one line naming the object's folder and the fix
        shutil.rmtree(tmp, ignore_errors=True)
        raise UgtError(f"writing {os_error_line(exc, final)}") from exc
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return meta

"""Importers: turn a folder of meshes or a UniDexGrasp++ / DexGraspNet dataset into library jobs.

Each importer only scans the folder and lists :class:`~ugt.assets.process.ObjectJob` s; the objects are then
built by the same per-object processing as the procedural library (checks, centre of mass frame, convex
pieces, surface cloud, USD). Categories are lower-case. Ids are file-system safe and unique.

``meshes`` -- any folder of OBJ / STL / PLY / GLB / glTF / OFF files, searched recursively.
  - category: the name of the file's parent folder, or of the folder above it when the parent is the object's
    own folder (named as the file: ``random_urdfs/007/007.obj`` -> ``random_urdfs``, also when ``random_urdfs``
    is the folder imported); for a file at the top level, the file name up to its first ``-`` or ``_``
    (``mug_02.obj`` -> ``mug``).
  - id: the path below the folder without suffix, ``/`` -> ``-`` (``mugs/a.obj`` -> ``mugs-a``; an object's own
    folder counts once: ``random_urdfs/007/007.obj`` -> ``random_urdfs-007``).
  - units: metres. Unit rule, applied per mesh: a largest extent in [1 cm, 50 cm] is kept as metres; one in
    (50 cm, 2.5 m] is taken as unit-normalised (ShapeNet-style, fits a unit cube or sphere) and scaled so its
    largest extent is 10 cm; anything else (a 10 m or a 1 mm object) is kept and rejected by the size check,
    whose message names the fix. A URDF below the folder that loads the mesh with a uniform ``scale`` (its
    collision mesh, else its visual one; pybullet_data's random objects: 0.015) gives that scale instead, and
    an explicit ``scale`` in ``splits.json`` overrides both.
  - split: every file is ``train`` unless ``splits.json`` is present at the top of the folder::

        {"train": ["mugs/a.obj", "bottle_1.stl"],
         "test_seen_category": [{"path": "mugs/b.obj", "scale": 0.001}],
         "test_unseen_category": [{"path": "odd/c.ply", "category": "gadget"}]}

    Entries are paths relative to the folder (or objects with ``path`` and optional ``scale``/``category``).
    Files the split file does not name are ``train``; an entry naming no file is a failure record.

``unidexgrasp`` -- the UniDexGrasp++ layout (the folder holds ``meshdatav3_scaled/``, directly or one level
  down, possibly under ``assets/``)::

      meshdatav3_scaled/<src>/<Category>-<hash>/coacd/decomposed_<sss>.obj     (sss: 006 008 010 012 015)
      meshdatav3_pc_fps/<src>/<Category>-<hash>/coacd/pc_fps1024_<sss>.npy     (optional; columns [:, :3])
      train_set*.yaml, test_set_seen_cat*.yaml, test_set_unseen_cat*.yaml      (optional, anywhere below)

  The split files are lines like ``'sem/Mug-10f6e0...':[0.06],[0.964],`` (not valid YAML): a regex reads
  the quoted ``<src>/<Category>-<hash>`` key and the first bracketed scale list (a second list, their
  success rates, is ignored); repeated pairs count once. One object per (mesh, scale) pair, id
  ``<src>-<Category>-<hash>_<sss>``, category = the name before the first ``-``. Without split files every
  ``decomposed_<sss>.obj`` found is a ``train`` object. The ``decomposed_<sss>.obj`` files are taken as
  already scaled (metres); one whose largest extent exceeds 0.5 m is taken as unit-normalised and scaled by
  the pair's scale. The file's parts (CoACD's hulls) are kept as the collision pieces and fused into the
  watertight mesh; the dataset's cloud is reused when it lies on that surface, else one is sampled.

``dexgraspnet`` -- the DexGraspNet layout (the folder holds ``meshdata/``)::

      meshdata/<src>-<Category>-<hash>/coacd/decomposed.obj                    (unit-normalised)
      train_set*.yaml, test_set_seen_cat*.yaml, test_set_unseen_cat*.yaml      (optional)

  Split files in the same line format with keys ``<src>-<Category>-<hash>`` (a ``<src>/`` prefix is also
  accepted) and their scale lists. Without split files every mesh is imported at the paper's five scales
  0.06 0.08 0.10 0.12 0.15 as ``train``. Category = the field after the first ``-``; id ``<code>_<sss>``.

``auto`` detects ``meshdatav3_scaled`` -> unidexgrasp, ``meshdata/*/coacd/decomposed.obj`` -> dexgraspnet,
otherwise a folder with mesh files -> meshes.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

from ugt import UgtError
from ugt.assets.process import MESH_SUFFIXES, SPLITS, ObjectJob

FORMATS = ("meshes", "unidexgrasp", "dexgraspnet")
PAPER_SCALES = (0.06, 0.08, 0.10, 0.12, 0.15)
UNIT_RANGE = (0.5, 2.5)  # metres: a largest extent in this range is read as a unit-normalised mesh
UNIT_TARGET = 0.10  # metres: the largest extent a unit-normalised mesh is scaled to
_ENTRY = re.compile(r"""['"]([^'"\s]+)['"]\s*:\s*\[([^\]]*)\]""")
_SAFE = re.compile(r"[^A-Za-z0-9._-]+")


def _safe_id(text: str) -> str:
    return _SAFE.sub("_", text).strip("._") or "object"


def _sss(scale: float) -> str:
    return f"{int(round(scale * 100)):03d}"


def _split_of(name: str) -> str | None:
    """The split a split file holds, from its name (train_set*, test_set_seen_cat*, test_set_unseen_cat*)."""
    n = name.lower()
    if "unseen" in n and "test" in n:
        return "test_unseen_category"
    if "seen" in n and "test" in n:
        return "test_seen_category"
    if n.startswith("train"):
        return "train"
    return None


def _split_files(root: Path, skip: set[str]) -> list[tuple[str, Path]]:
    """(split, file) for every split file below root (depth <= 4, not inside the mesh folders)."""
    found = []
    stack = [(root, 0)]
    while stack:
        d, depth = stack.pop()
        try:
            entries = sorted(d.iterdir())
        except OSError:
            continue
        for p in entries:
            if p.is_dir():
                if depth < 4 and p.name not in skip and not p.name.startswith("."):
                    stack.append((p, depth + 1))
            elif p.suffix.lower() in (".yaml", ".yml", ".txt") and _split_of(p.name):
                found.append((_split_of(p.name), p))
    order = {s: i for i, s in enumerate(SPLITS)}
    return sorted(found, key=lambda t: (order[t[0]], str(t[1])))


def parse_split_file(path: Path) -> list[tuple[str, list[float]]]:
    """(key, scales) per line fragment ``'key':[s1, s2],...`` (the first bracketed list only)."""
    out = []
    try:
        text = path.read_text(errors="replace")
    except OSError as exc:
        raise UgtError(f"cannot read split file {path} ({exc.strerror}); check its permissions") from None
    for line in text.splitlines():
        m = _ENTRY.search(line)
        if not m:
            continue
        scales = []
        for tok in m.group(2).split(","):
            tok = tok.strip()
            if tok:
                try:
                    scales.append(float(tok))
                except ValueError:
                    pass
        out.append((m.group(1), scales))
    return out


def _add(jobs: list[ObjectJob], seen: dict[str, str], job: ObjectJob) -> None:
    """Append a job; a second entry with the same id becomes a failure record naming the first split."""
    if job.id in seen:
        if seen[job.id] != job.split:
            jobs.append(ObjectJob(id=f"{job.id}@{job.split}", category=job.category, split=job.split,
                                  source=job.source, error=f"also listed in split {seen[job.id]}; an object "
                                  "belongs to one split"))
        return
    seen[job.id] = job.split
    jobs.append(job)


# ---------------------------------------------------------------------------------------------- detection


def _find_dir(root: Path, name: str) -> Path | None:
    if root.name == name and root.is_dir():
        return root
    for cand in [root / name, root / "assets" / name] + [d / name for d in sorted(root.iterdir()) if d.is_dir()]:
        if cand.is_dir():
            return cand
    return None


def detect_format(root: Path) -> str:
    """The layout of ``root``: unidexgrasp, dexgraspnet or meshes; UgtError if it holds no meshes."""
    if _find_dir(root, "meshdatav3_scaled"):
        return "unidexgrasp"
    md = _find_dir(root, "meshdata")
    if md and next(md.glob("*/coacd/decomposed.obj"), None):
        return "dexgraspnet"
    if any(p.suffix.lower() in MESH_SUFFIXES for p in root.rglob("*") if p.is_file()):
        return "meshes"
    raise UgtError(f"no meshes found under {root}: expected mesh files ({', '.join(MESH_SUFFIXES)}), "
                   "meshdatav3_scaled/ (UniDexGrasp++) or meshdata/ (DexGraspNet)")


def scan(root: Path, fmt: str = "auto") -> tuple[str, list[ObjectJob], list[str]]:
    """(format, jobs, notes) for the dataset at ``root``."""
    root = Path(root)
    if not root.is_dir():
        raise UgtError(f"dataset folder {root} does not exist or is not a folder; pass the dataset's root")
    if fmt == "auto":
        fmt = detect_format(root)
    if fmt not in FORMATS:
        raise UgtError(f"unknown import format '{fmt}': choose auto, {', '.join(FORMATS)}")
    jobs, notes = {"meshes": scan_meshes, "unidexgrasp": scan_unidexgrasp, "dexgraspnet": scan_dexgraspnet}[fmt](root)
    return fmt, jobs, notes


# ------------------------------------------------------------------------------------------------ meshes


def _in_own_folder(rel: Path) -> bool:
    """The file sits in a folder named as itself, the object's own folder (``007/007.obj``)."""
    return len(rel.parts) > 1 and rel.parent.name.lower() == rel.stem.lower()


def _category_of(rel: Path, root: Path) -> str:
    if _in_own_folder(rel):
        return (rel.parent.parent.name if len(rel.parts) > 2 else root.resolve().name).lower()
    if len(rel.parts) > 1:
        return rel.parent.name.lower()
    return re.split(r"[-_]", rel.stem, maxsplit=1)[0].lower() or rel.stem.lower()


def urdf_mesh_scales(root: Path) -> tuple[dict[Path, float], list[str]]:
    """The uniform scale each URDF below ``root`` loads a mesh file with (collision geometry first, then
    visual), by the mesh's resolved path; notes for URDFs that cannot be read or scale non-uniformly."""
    import xml.etree.ElementTree as ET

    scales: dict[Path, float] = {}
    notes: list[str] = []
    for urdf in sorted(root.rglob("*.urdf")):
        try:
            tree = ET.parse(urdf)
        except (ET.ParseError, OSError) as exc:
            notes.append(f"{urdf.relative_to(root)}: unreadable URDF ({exc}); its meshes use the unit rule")
            continue
        for tag in ("collision", "visual"):  # the first scale given for a mesh wins: collision before visual
            for geom in tree.iter(tag):
                for mesh in geom.iter("mesh"):
                    name, scale = mesh.get("filename"), mesh.get("scale")
                    if not name or not scale:
                        continue
                    path = (urdf.parent / re.sub(r"^(package|file)://", "", name)).resolve()
                    try:
                        values = [float(x) for x in scale.split()]
                    except ValueError:
                        values = []
                    if len(values) not in (1, 3) or max(values) != min(values) or values[0] <= 0:
                        notes.append(f"{urdf.relative_to(root)}: scale '{scale}' of {name} is not one positive "
                                     "number; the mesh uses the unit rule")
                        continue
                    scales.setdefault(path, values[0])
    return scales, notes


def _mesh_source(path: Path, scale: float | None) -> dict:
    src = {"kind": "file", "format": "meshes", "path": str(path.resolve())}
    if scale is None:
        src.update(units="auto", unit_range=list(UNIT_RANGE), unit_target=UNIT_TARGET)
    else:
        src.update(units="given")
    return src


def scan_meshes(root: Path) -> tuple[list[ObjectJob], list[str]]:
    files = sorted(p for p in root.rglob("*") if p.is_file() and p.suffix.lower() in MESH_SUFFIXES
                   and not any(part.startswith(".") for part in p.relative_to(root).parts))
    ids: dict[Path, str] = {}
    taken: set[str] = set()
    for p in files:
        rel = p.relative_to(root)
        parts = rel.with_suffix("").parts
        base = _safe_id("-".join(parts[:-1] if _in_own_folder(rel) else parts))  # 007/007.obj counts once
        oid = base if base not in taken else _safe_id(f"{base}_{p.suffix[1:].lower()}")
        n = 2
        while oid in taken:
            oid, n = f"{base}_{n}", n + 1
        taken.add(oid)
        ids[rel] = oid

    listed: dict[Path, tuple[str, float | None, str | None]] = {}
    jobs: list[ObjectJob] = []
    seen: dict[str, str] = {}
    notes: list[str] = []
    split_file = root / "splits.json"
    if split_file.is_file():
        try:
            spec = json.loads(split_file.read_text())
        except ValueError as exc:
            raise UgtError(f"{split_file} is not valid JSON ({exc}); fix it or remove it") from None
        if not isinstance(spec, dict) or set(spec) - set(SPLITS):
            bad = sorted(set(spec) - set(SPLITS)) if isinstance(spec, dict) else ["(not a mapping)"]
            raise UgtError(f"{split_file}: unknown split '{bad[0]}'; use keys {', '.join(SPLITS)}")
        by_rel = {rel.as_posix(): rel for rel in ids}
        by_stem = {rel.with_suffix("").as_posix(): rel for rel in ids}
        for split in SPLITS:
            for entry in spec.get(split) or []:
                if isinstance(entry, str):
                    entry = {"path": entry}
                if not isinstance(entry, dict) or not isinstance(entry.get("path"), str):
                    raise UgtError(f"{split_file}: entry {entry!r} in '{split}' must be a path or "
                                   '{"path": ..., "scale": ..., "category": ...}')
                name = entry["path"].strip("/")
                rel = by_rel.get(name) or by_stem.get(name)
                scale = entry.get("scale")
                if scale is not None and not isinstance(scale, (int, float)):
                    raise UgtError(f"{split_file}: scale of '{name}' must be a number, got {scale!r}")
                if rel is None:
                    oid = _safe_id(name.replace("/", "-").rsplit(".", 1)[0])
                    category = entry.get("category") or _category_of(Path(name), root)
                    _add(jobs, seen, ObjectJob(id=oid, category=category,
                                               split=split, source={"kind": "file", "format": "meshes",
                                                                    "path": str(root / name)},
                                               error=f"split entry without a mesh: no file {name} in {root}"))
                    continue
                if rel in listed:
                    jobs.append(ObjectJob(id=f"{ids[rel]}@{split}", category=_category_of(rel, root), split=split,
                                          source={"kind": "file", "format": "meshes", "path": str(root / rel)},
                                          error=f"listed again in splits.json (first in {listed[rel][0]}); "
                                          "an object belongs to one split"))
                    continue
                listed[rel] = (split, scale, entry.get("category"))
        unlisted = [rel for rel in ids if rel not in listed]
        if unlisted:
            notes.append(f"{len(unlisted)} mesh files not named in splits.json were put in train")
    urdf_scales, urdf_notes = urdf_mesh_scales(root)
    notes += urdf_notes
    from_urdf = 0
    for rel, oid in ids.items():
        split, scale, cat = listed.get(rel, ("train", None, None))
        path = (root / rel).resolve()  # as urdf_mesh_scales keys it
        if scale is None and path in urdf_scales:
            scale, from_urdf = urdf_scales[path], from_urdf + 1
        _add(jobs, seen, ObjectJob(id=oid, category=(cat or _category_of(rel, root)).lower(), split=split,
                                   source=_mesh_source(root / rel, scale),
                                   scale=float(scale) if scale is not None else None))
    if from_urdf:
        notes.append(f"{from_urdf} meshes take their scale from the URDF that loads them")
    return jobs, notes


# ------------------------------------------------------------------------------------------- unidexgrasp


def _category_from_name(name: str) -> str:
    return name.split("-", 1)[0].lower() or name.lower()


def scan_unidexgrasp(root: Path) -> tuple[list[ObjectJob], list[str]]:
    mesh_root = _find_dir(root, "meshdatav3_scaled")
    if mesh_root is None:
        raise UgtError(f"{root} holds no meshdatav3_scaled/ folder; is it the UniDexGrasp++ dataset root?")
    pc_root = mesh_root.parent / "meshdatav3_pc_fps"
    split_files = _split_files(root, {"meshdatav3_scaled", "meshdatav3_pc_fps"})
    pairs: list[tuple[str, str, float]] = []  # (split, "<src>/<name>", scale)
    notes: list[str] = []
    if split_files:
        for split, f in split_files:
            entries = parse_split_file(f)
            if not entries:
                notes.append(f"split file {f} holds no 'key':[scales] entries")
            for key, scales in entries:
                for s in scales:
                    pairs.append((split, key.strip("/"), s))
    else:
        for f in sorted(mesh_root.glob("*/*/coacd/decomposed_*.obj")):
            m = re.fullmatch(r"decomposed_(\d{3})", f.stem)
            if m:
                pairs.append(("train", f"{f.parents[2].name}/{f.parents[1].name}", int(m.group(1)) / 100))
        notes.append("no split files (train_set*/test_set_seen_cat*/test_set_unseen_cat*) found: all train")
    jobs: list[ObjectJob] = []
    seen: dict[str, str] = {}
    for split, key, s in pairs:
        sss = _sss(s)
        name = key.split("/")[-1]
        oid = _safe_id(f"{key.replace('/', '-')}_{sss}")
        mesh = mesh_root / key / "coacd" / f"decomposed_{sss}.obj"
        cloud = pc_root / key / "coacd" / f"pc_fps1024_{sss}.npy"
        src = {"kind": "file", "format": "unidexgrasp", "path": str(mesh.resolve()), "code": key,
               "dataset_scale": s, "units": "prescaled_or_unit", "unit_above": 0.5,
               "pieces_from_source": True, "cloud": str(cloud.resolve()) if cloud.is_file() else None}
        job = ObjectJob(id=oid, category=_category_from_name(name), split=split, source=src, scale=None)
        if not mesh.is_file():
            job.error = f"split entry without a mesh: no {mesh.relative_to(mesh_root.parent)}"
        _add(jobs, seen, job)
    return jobs, notes


# ------------------------------------------------------------------------------------------- dexgraspnet


def _dgn_category(code: str) -> str:
    parts = code.split("-")
    return (parts[1] if len(parts) >= 3 else parts[0]).lower()


def scan_dexgraspnet(root: Path) -> tuple[list[ObjectJob], list[str]]:
    mesh_root = _find_dir(root, "meshdata")
    if mesh_root is None:
        raise UgtError(f"{root} holds no meshdata/ folder; is it the DexGraspNet dataset root?")
    split_files = _split_files(root, {"meshdata"})
    pairs: list[tuple[str, str, float]] = []
    notes: list[str] = []
    if split_files:
        for split, f in split_files:
            for key, scales in parse_split_file(f):
                for s in scales:
                    pairs.append((split, key.strip("/").split("/")[-1], s))
    else:
        for f in sorted(mesh_root.glob("*/coacd/decomposed.obj")):
            for s in PAPER_SCALES:
                pairs.append(("train", f.parents[1].name, s))
        notes.append("no split files found: every mesh at scales 0.06 0.08 0.10 0.12 0.15, all train")
    jobs: list[ObjectJob] = []
    seen: dict[str, str] = {}
    for split, code, s in pairs:
        mesh = mesh_root / code / "coacd" / "decomposed.obj"
        src = {"kind": "file", "format": "dexgraspnet", "path": str(mesh.resolve()), "code": code,
               "dataset_scale": s, "units": "unit", "pieces_from_source": True}
        job = ObjectJob(id=_safe_id(f"{code}_{_sss(s)}"), category=_dgn_category(code), split=split,
                        source=src, scale=float(s))
        if not mesh.is_file():
            job.error = f"split entry without a mesh: no meshdata/{code}/coacd/decomposed.obj"
        _add(jobs, seen, job)
    return jobs, notes

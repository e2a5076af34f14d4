"""Train, evaluate and apply the S-Encoder and V-Encoder (the paper's "Point Cloud Encoder Training").

S-Encoder (``kind="s"``): every iteration draws ``batch_size`` train-split objects of a library (with
replacement, so a library smaller than a batch works), centres each canonical cloud, applies a uniformly
random rotation and minimises Chamfer(input, reconstruction) (see ``ugt.encoders.chamfer``).

V-Encoder (``kind="v"``): every iteration draws ``batch_size`` (partial, complete) pairs; both clouds are
centred by their own means (no rotation: the pairs are already in the poses the cameras saw) and

    loss = cd_weight * Chamfer(partial, reconstruction) + distill_weight * mean_batch ||z_V - z_S||_2

with z_S from the frozen S-Encoder (eval mode) on the centred complete cloud; ``distill_weight = 0`` is the
no-distillation ablation. z_S is computed once for all pairs at the start (the S-Encoder is frozen and
the complete clouds are not augmented, so this equals computing it per batch).

Pairs file (written by the vision stage; a ``.npz`` file or a folder of them, concatenated in name order):
    partial    float32 [N, P, 3]  segmented partial object cloud of one step, world frame, metres
    complete   float32 [N, C, 3]  the complete object cloud in the same pose and frame
    object_id  str     [N]        library object id of each pair (kept for bookkeeping)
P and C may differ from ``points``; the reconstruction always has ``points`` points.

Output folder of a run:
    checkpoint.pt   model, optimiser, iteration, config, RNG state (written atomically every
                    ``checkpoint_every`` iterations and at the end; a re-run resumes from it)
    log.csv         iteration, loss, cd, distill (the weighted term), feat_dist (raw mean ||z_V - z_S||,
                    empty without an S-Encoder), samples_per_s, elapsed_s: means over each ``log_every`` window
    train.json      summary of the finished run
Resume is exact on the same device: the data RNG is a CPU generator saved in the checkpoint, so the resumed
run draws the same batches as an uninterrupted one. Log rows past the checkpoint (written before a kill)
are dropped on resume.
"""

from __future__ import annotations

import csv
import io
import json
import math
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from pydantic import Field, field_validator

from ugt import UgtError, __version__, stack_versions
from ugt.io import atomic_save_npy, atomic_save_npz, atomic_torch_save, atomic_write, atomic_write_json, load_npy, make_out_folder, out_folder
from ugt.config import StrictModel
from ugt.encoders.chamfer import chamfer_distance
from ugt.encoders.model import PointCloudAutoencoder, make_model, prepare

CHECKPOINT = "checkpoint.pt"
LOG = "log.csv"
SUMMARY = "train.json"
CHECKPOINT_FORMAT = 1
LOG_FIELDS = ("iteration", "loss", "cd", "distill", "feat_dist", "samples_per_s", "elapsed_s")
CD_DEFINITION = ("mean over points of squared nearest distance, both ways, summed (units^2: m^2 for "
                 "normalize=centre); mean over rotations per object")


class EncoderConfig(StrictModel):
    """The ``encoder`` section of a preset (the paper's values are the defaults)."""

    batch_size: int = Field(100, ge=1)
    lr: float = Field(5e-4, gt=0.0)  # Adam
    iterations: int = Field(800_000, ge=1)
    checkpoint_every: int = Field(10_000, ge=1)
    log_every: int = Field(100, ge=1)
    feature_dim: int = Field(128, ge=1)
    points: int = Field(1024, ge=8)  # reconstruction size; library clouds are resampled to it
    cd_weight: float = Field(1.0, gt=0.0)
    distill_weight: float = Field(0.1, ge=0.0)  # V-Encoder only; 0 = no distillation
    eval_rotations: int = Field(8, ge=1)  # random rotations per object in `ugt encoder eval`
    seed: int = 0
    device: str = "auto"  # auto = cuda if available, else cpu
    bf16: bool = False  # bf16 autocast of the network on CUDA (Chamfer stays float32)
    # Input preparation: "centre" (the paper's text) or "unit" (centred, farthest point at 1; the authors'
    # released encoder, per a third-party note). "unit" makes Chamfer unitless and comparable to distill.
    normalize: Literal["centre", "unit"] = "centre"

    @field_validator("device")
    @classmethod
    def _device_known(cls, v: str) -> str:
        if v not in ("auto", "cpu") and not v.startswith("cuda"):
            raise ValueError(f"device must be auto, cpu or cuda[:N], got {v!r}")
        return v


# --------------------------------------------------------------------------------------------- helpers


def resolve_device(name: str) -> torch.device:
    from ugt.devices import resolve_device as resolve

    return torch.device(resolve(name))


def random_rotations(n: int, gen: torch.Generator) -> torch.Tensor:
    """n uniformly random rotation matrices [n, 3, 3] (float32, CPU), from normalised Gaussian quaternions."""
    q = torch.randn(n, 4, generator=gen, dtype=torch.float64)
    q = q / q.norm(dim=1, keepdim=True)
    x, y, z, w = q.unbind(1)
    r = torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
        2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
        2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y),
    ], 1).view(n, 3, 3)
    return r.float()


def resample(cloud: np.ndarray, points: int, rng: np.random.Generator) -> np.ndarray:
    """A cloud with exactly ``points`` points: a random subset, or drawn with replacement when short."""
    n = len(cloud)
    if n == points:
        return cloud
    idx = rng.choice(n, points, replace=n < points)
    return cloud[np.sort(idx)]


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


# ------------------------------------------------------------------------------------------------ data


def library_clouds(library: str | Path, split: str | None, points: int, seed: int = 0, normalize: str = "centre"
                   ) -> tuple[list[str], list[str], np.ndarray]:
    """(ids, splits, clouds float32 [K, points, 3] prepared (see ``prepare``), object frame) of a library's
    split (None = all)."""
    from ugt.assets.library import load_library

    lib = load_library(library)
    objs = list(lib) if split is None else lib.split(split)
    if not objs:
        what = f"split '{split}'" if split else "any split"
        raise UgtError(f"library {library} has no objects in {what}; build a larger one with `ugt assets build`")
    rng = np.random.default_rng(seed)
    clouds = []
    for o in objs:
        try:
            c = np.asarray(o.cloud(), dtype=np.float32)
        except (OSError, ValueError) as exc:
            raise UgtError(f"object {o.id}: cannot read {o.cloud_path} ({exc}); rebuild the library") from None
        if c.ndim != 2 or c.shape[1] != 3 or len(c) == 0 or not np.all(np.isfinite(c)):
            raise UgtError(f"object {o.id}: {o.cloud_path} is not a finite [N, 3] cloud; rebuild the library")
        clouds.append(resample(c, points, rng))
    prepared = prepare(torch.from_numpy(np.stack(clouds)), normalize).numpy()
    return [o.id for o in objs], [o.split for o in objs], prepared


def load_pairs(path: str | Path) -> dict[str, np.ndarray]:
    """Read a pairs ``.npz`` file, or a folder of them; see the module docstring for the format."""
    path = Path(path)
    if path.is_dir():
        files = sorted(path.glob("*.npz"))
        if not files:
            raise UgtError(f"no .npz files in {path}; pass a pairs .npz file or a folder of them")
    elif path.is_file():
        files = [path]
    else:
        raise UgtError(f"pairs file not found: {path}; pass a .npz with partial, complete, object_id")
    parts: dict[str, list[np.ndarray]] = {"partial": [], "complete": [], "object_id": []}
    fix = "write it again with `ugt encoder pairs` (a .npz of partial, complete, object_id)"
    for f in files:
        d = load_npy(f, "pairs .npz", fix, allow_pickle=False)
        if not isinstance(d, dict):
            raise UgtError(f"{f}: a single array, not a pairs .npz; {fix}")
        missing = [k for k in parts if k not in d]
        if missing:
            raise UgtError(f"{f}: missing array '{missing[0]}' (a pairs file holds partial, complete, object_id)")
        arrs = {k: d[k] for k in parts}
        n = len(arrs["object_id"])
        for k in ("partial", "complete"):
            a = arrs[k]
            if a.ndim != 3 or a.shape[2] != 3 or a.shape[0] != n or a.shape[1] == 0:
                raise UgtError(f"{f}: '{k}' has shape {a.shape}; it must be [N, points, 3] with N = len(object_id) = {n}")
            if not np.all(np.isfinite(a)):
                raise UgtError(f"{f}: '{k}' holds NaN or inf; drop those pairs")
        for k in parts:
            parts[k].append(arrs[k])
    try:
        out = {k: np.concatenate(v) for k, v in parts.items()}
    except ValueError:
        raise UgtError(f"{path}: the files' clouds have different point counts; resample them to one size") from None
    if len(out["object_id"]) == 0:
        raise UgtError(f"{path}: holds no pairs")
    out["partial"] = out["partial"].astype(np.float32)
    out["complete"] = out["complete"].astype(np.float32)
    out["object_id"] = out["object_id"].astype(str)
    return out


# ----------------------------------------------------------------------------------------- checkpoints


def checkpoint_file(path: str | Path) -> Path:
    """A checkpoint path: the file itself, or ``checkpoint.pt`` inside a run folder."""
    p = Path(path)
    return p / CHECKPOINT if p.is_dir() else p


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    f = checkpoint_file(path)
    if not f.is_file():
        raise UgtError(f"no encoder checkpoint at {f}: train one with `ugt encoder train --kind s --library DIR --out DIR`")
    try:
        ckpt = torch.load(f, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise UgtError(f"{f}: unreadable checkpoint ({type(exc).__name__}); delete it and re-run training") from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT or "model" not in ckpt:
        raise UgtError(f"{f}: not a ugt encoder checkpoint (format {CHECKPOINT_FORMAT}); pass the file `ugt encoder train` wrote")
    return ckpt


def load_encoder(path: str | Path, device: str | torch.device = "cpu") -> tuple[PointCloudAutoencoder, dict[str, Any]]:
    """(model in eval mode on ``device``, checkpoint dict) of a saved S- or V-Encoder."""
    ckpt = load_checkpoint(path)
    model = make_model(ckpt["kind"], **ckpt["model_args"])
    model.load_state_dict(ckpt["model"])
    return model.to(device).eval(), ckpt


def encode_clouds(model: PointCloudAutoencoder, ckpt: dict[str, Any], points: np.ndarray | torch.Tensor,
                  batch_size: int = 1024) -> torch.Tensor:
    """Features [B, feature_dim] of raw clouds [B, N, 3] (any frame; N any), prepared the way the checkpoint
    was trained (centred, or unit-scaled); on the model's device, no grad. The student/vision stages use this."""
    x = torch.as_tensor(points, dtype=torch.float32)
    if x.dim() != 3 or x.shape[-1] != 3:
        raise UgtError(f"encode_clouds wants clouds [B, N, 3], got {tuple(x.shape)}")
    dev = next(model.parameters()).device
    norm = ckpt["config"].get("normalize", "centre")
    with torch.no_grad():
        return torch.cat([model.encode(prepare(x[i:i + batch_size].to(dev), norm)).float()
                          for i in range(0, len(x), batch_size)]) if len(x) else torch.zeros(0, model.feature_dim)


def _save_checkpoint(path: Path, state: dict[str, Any]) -> None:
    atomic_torch_save(path, state)


def save_untrained(path: str | Path, kind: str = "s", points: int = 1024, seed: int = 0) -> Path:
    """An untrained encoder checkpoint in the format `train` writes: for benchmarks and tests of later stages."""
    torch.manual_seed(seed)
    m = make_model(kind, EncoderConfig().feature_dim, points).eval()
    _save_checkpoint(Path(path), {"format": CHECKPOINT_FORMAT, "kind": kind, "model_args": m.model_args(),
                                  "model": m.state_dict(), "config": EncoderConfig().model_dump()})
    return Path(path)


# --------------------------------------------------------------------------------------------------- log


def read_log(out: str | Path) -> list[dict[str, float | None]]:
    """The rows of a run's log.csv (numbers; empty cells as None); a half-written last line is skipped."""
    f = Path(out) / LOG
    if not f.is_file():
        return []
    rows = []
    for r in csv.DictReader(io.StringIO(f.read_text())):
        try:
            rows.append({k: (float(r[k]) if r[k] not in ("", None) else None) for k in LOG_FIELDS})
        except (KeyError, TypeError, ValueError):
            continue
    for r in rows:
        r["iteration"] = int(r["iteration"])
    return rows


def _rewrite_log(out: Path, rows: list[dict]) -> None:
    def write(f):
        w = csv.DictWriter(f, fieldnames=LOG_FIELDS)
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if r[k] is None else r[k]) for k in LOG_FIELDS})

    atomic_write(out / LOG, write, mode="w")


# ------------------------------------------------------------------------------------------------ train


class Batches:
    """Training batches on the device; indices and rotations come from a CPU generator (portable across
    devices, saved in the checkpoint, so a resumed run draws the same batches). ``kind="s"`` rotates each
    drawn cloud by a uniformly random rotation; ``"v"`` uses the clouds as they are."""

    def __init__(self, kind: str, inputs: torch.Tensor, z_s: torch.Tensor | None = None,
                 ids: list[str] | None = None, source: dict[str, Any] | None = None):
        self.kind = kind
        self.inputs = inputs
        self.device = inputs.device
        self.z_s = z_s
        self.ids = ids or []
        self.source = source or {}
        self.n = len(inputs)

    @classmethod
    def from_library(cls, library: str | Path, cfg: EncoderConfig, device: torch.device) -> "Batches":
        ids, _, clouds = library_clouds(library, "train", cfg.points, cfg.seed, cfg.normalize)
        return cls("s", torch.from_numpy(clouds).to(device), ids=ids,
                   source={"library": str(Path(library).resolve()), "objects": len(ids)})

    @classmethod
    def from_pairs(cls, pairs: str | Path, device: torch.device, s_model: PointCloudAutoencoder | None = None,
                   normalize: str = "centre", s_normalize: str = "centre") -> "Batches":
        p = load_pairs(pairs)
        z_s = None
        if s_model is not None:
            complete = prepare(torch.from_numpy(p["complete"]), s_normalize)
            with torch.no_grad():
                z_s = torch.cat([s_model.encode(complete[i:i + 1024].to(device)).float()
                                 for i in range(0, len(complete), 1024)])
        return cls("v", prepare(torch.from_numpy(p["partial"]), normalize).to(device), z_s=z_s, ids=list(p["object_id"]),
                   source={"pairs": str(Path(pairs).resolve()), "pairs_count": len(p["object_id"])})

    def batch(self, size: int, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor | None]:
        """(clouds [size, P, 3], z_S [size, feature_dim] or None)."""
        idx = torch.randint(self.n, (size,), generator=gen)
        d_idx = idx.to(self.device)
        x = self.inputs[d_idx]
        if self.kind == "s":
            x = x @ random_rotations(size, gen).to(self.device).transpose(1, 2)
        return x, (self.z_s[d_idx] if self.z_s is not None else None)


def train_step(model: PointCloudAutoencoder, opt: torch.optim.Optimizer, x: torch.Tensor,
               z_s: torch.Tensor | None, cd_weight: float = 1.0, distill_weight: float = 0.0,
               bf16: bool = False) -> torch.Tensor:
    """One optimiser step on clouds ``x`` (which are also the reconstruction target); returns the detached
    [loss, cd, weighted distill, raw feature distance] (no host sync)."""
    opt.zero_grad(set_to_none=True)
    with torch.autocast(device_type=x.device.type, dtype=torch.bfloat16, enabled=bf16):
        z, recon = model(x)
    cd = chamfer_distance(x, recon)
    if z_s is not None:
        feat = torch.linalg.vector_norm(z.float() - z_s, dim=1).mean()
    else:
        feat = torch.zeros((), device=x.device)
    loss = cd_weight * cd + distill_weight * feat
    loss.backward()
    opt.step()
    return torch.stack([loss, cd, distill_weight * feat, feat]).detach()


def train(kind: str, out: str | Path, cfg: EncoderConfig, library: str | Path | None = None,
          pairs: str | Path | None = None, s_checkpoint: str | Path | None = None, resume: bool = False,
          progress: bool | None = None, stop_at: int | None = None) -> dict[str, Any]:
    """Train (or resume) an S- (``kind="s"``, needs ``library``) or V-Encoder (``kind="v"``, needs ``pairs``
    and, unless ``cfg.distill_weight == 0``, ``s_checkpoint``) into ``out``; returns the summary.

    ``stop_at``: raise KeyboardInterrupt after that iteration (tests use it to simulate a kill).
    """
    from tqdm import tqdm

    if kind not in ("s", "v"):
        raise UgtError(f"--kind {kind}: choose s (S-Encoder, complete clouds) or v (V-Encoder, partial clouds)")
    if kind == "s" and library is None:
        raise UgtError("--kind s needs --library DIR (the object library whose train split it learns)")
    if kind == "v" and pairs is None:
        raise UgtError("--kind v needs --pairs FILE (a .npz of partial, complete, object_id; see `ugt encoder train --help`)")
    if kind == "v" and cfg.distill_weight > 0 and s_checkpoint is None:
        raise UgtError("--kind v with distillation needs --s-checkpoint PATH (a trained S-Encoder); or pass --no-distill")
    out = out_folder(out, "pass a folder (new, or a run to resume)")
    # Every input is checked (and the data loaded) before --out is created, so bad input leaves nothing there.
    ckpt_path = out / CHECKPOINT
    ckpt = load_checkpoint(ckpt_path) if ckpt_path.is_file() else None
    if ckpt is None and resume:
        raise UgtError(f"--resume: no checkpoint in {out}; drop --resume to start a new run there")
    if ckpt is not None:
        if ckpt["kind"] != kind:
            raise UgtError(f"{ckpt_path} is a --kind {ckpt['kind']} run, not {kind}; pass another --out")
        want = {"feature_dim": cfg.feature_dim, "points": cfg.points}
        if ckpt["model_args"] != want:
            raise UgtError(f"{ckpt_path} was trained with {ckpt['model_args']}, the config asks {want}; "
                           f"pass another --out or the same config")

    device = resolve_device(cfg.device)
    use_bf16 = bool(cfg.bf16 and device.type == "cuda")
    torch.manual_seed(cfg.seed)
    s_model = None
    if kind == "v" and s_checkpoint is not None:
        s_model, s_ckpt = load_encoder(s_checkpoint, device)
        if s_ckpt["kind"] != "s":
            raise UgtError(f"--s-checkpoint {s_checkpoint} is a V-Encoder; pass the S-Encoder's checkpoint")
        if s_ckpt["model_args"]["feature_dim"] != cfg.feature_dim:
            raise UgtError(f"--s-checkpoint {s_checkpoint} has feature_dim {s_ckpt['model_args']['feature_dim']}, "
                           f"the config asks {cfg.feature_dim}; make them equal")
        for p in s_model.parameters():
            p.requires_grad_(False)
    if kind == "s":
        data = Batches.from_library(library, cfg, device)
    else:
        s_norm = s_ckpt["config"].get("normalize", "centre") if s_model is not None else "centre"
        data = Batches.from_pairs(pairs, device, s_model, cfg.normalize, s_norm)
    del s_model  # its features are precomputed
    make_out_folder(out, "output folder ")

    model = make_model(kind, cfg.feature_dim, cfg.points).to(device)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    gen = torch.Generator().manual_seed(cfg.seed)
    start = 0
    if ckpt is not None:
        model.load_state_dict(ckpt["model"])
        opt.load_state_dict(ckpt["optimizer"])
        for g in opt.param_groups:  # a changed lr in the config applies from here on
            g["lr"] = cfg.lr
        gen.set_state(ckpt["rng"]["data"])
        torch.set_rng_state(ckpt["rng"]["torch"])
        start = int(ckpt["iteration"])
        elapsed0 = float(ckpt.get("elapsed_s", 0.0))
    else:
        elapsed0 = 0.0
    rows = [r for r in read_log(out) if r["iteration"] <= start]
    _rewrite_log(out, rows)
    model.train()

    def state(it: int, elapsed: float, last: float | None) -> dict[str, Any]:
        return {"format": CHECKPOINT_FORMAT, "kind": kind, "model_args": model.model_args(),
                "model": model.state_dict(), "optimizer": opt.state_dict(), "iteration": it,
                "config": cfg.model_dump(), "rng": {"data": gen.get_state(), "torch": torch.get_rng_state()},
                "source": data.source, "s_checkpoint": str(Path(s_checkpoint).resolve()) if s_checkpoint else None,
                "loss": last, "elapsed_s": elapsed, "saved": _now(), "ugt_version": __version__}

    w_d = cfg.distill_weight if kind == "v" else 0.0
    bar = tqdm(total=cfg.iterations, initial=min(start, cfg.iterations), desc=f"{kind}-encoder", unit="it",
               disable=(not progress) if progress is not None else None, dynamic_ncols=True)
    t0 = time.perf_counter()
    t_win, it_win = t0, start
    sums = torch.zeros(4, dtype=torch.float64, device=device)  # loss, cd, distill, feat_dist over the window
    last = rows[-1]["loss"] if rows else None
    log_f = open(out / LOG, "a", newline="")
    writer = csv.DictWriter(log_f, fieldnames=LOG_FIELDS)
    try:
        for it in range(start + 1, cfg.iterations + 1):
            x, z_s = data.batch(cfg.batch_size, gen)
            sums += train_step(model, opt, x, z_s, cfg.cd_weight, w_d, use_bf16).double()
            if it % cfg.log_every == 0 or it == cfg.iterations:
                now = time.perf_counter()
                n = it - it_win
                m = (sums / n).tolist()
                last = m[0]
                if not math.isfinite(last):
                    raise UgtError(f"the loss became {last} at iteration {it}; lower lr in the encoder config "
                                   f"(or drop bf16) and start a new --out")
                row = {"iteration": it, "loss": m[0], "cd": m[1], "distill": m[2],
                       "feat_dist": m[3] if data.z_s is not None else None,
                       "samples_per_s": n * cfg.batch_size / max(now - t_win, 1e-9),
                       "elapsed_s": elapsed0 + now - t0}
                writer.writerow({k: ("" if v is None else v) for k, v in row.items()})
                log_f.flush()
                sums.zero_()
                t_win, it_win = now, it
                bar.set_postfix(loss=f"{last:.3g}", refresh=False)
            bar.update(1)
            if it % cfg.checkpoint_every == 0 or it == cfg.iterations:
                _save_checkpoint(ckpt_path, state(it, elapsed0 + time.perf_counter() - t0, last))
            if stop_at is not None and it == stop_at:
                raise KeyboardInterrupt
    finally:
        bar.close()
        log_f.close()
    if start >= cfg.iterations and (out / SUMMARY).is_file():
        # Nothing left to train (a pipeline re-run): keep the summary of the run that trained, whose
        # samples_per_s a no-op run would otherwise overwrite with None.
        return json.loads((out / SUMMARY).read_text())
    elapsed = elapsed0 + time.perf_counter() - t0
    summary = {"kind": kind, "iterations": max(start, cfg.iterations), "resumed_from": start, "final_loss": last,
               "device": str(device), "bf16": use_bf16, "elapsed_s": elapsed,
               "samples_per_s": (cfg.iterations - start) * cfg.batch_size / max(time.perf_counter() - t0, 1e-9)
               if cfg.iterations > start else None,
               "source": data.source, "distill_weight": w_d if kind == "v" else None,
               "s_checkpoint": str(s_checkpoint) if s_checkpoint else None,
               "chamfer": CD_DEFINITION, "config": cfg.model_dump(), "finished": _now(), "ugt_version": __version__,
               "versions": stack_versions()}
    atomic_write_json(out / SUMMARY, summary)
    return summary


# ------------------------------------------------------------------------------------------ eval, features


def evaluate(checkpoint: str | Path, library: str | Path, out: str | Path | None = None,
             rotations: int | None = None, seed: int = 0, device: str = "auto",
             batch_size: int = 100) -> dict[str, Any]:
    """Reconstruction Chamfer per split on centred clouds under ``rotations`` random rotations per object
    (fixed ``seed``, so every checkpoint sees the same inputs); written as JSON to ``out``
    (default: ``eval.json`` beside the checkpoint)."""
    from ugt.assets.process import SPLITS

    if rotations is not None and int(rotations) < 1:
        raise UgtError(f"--rotations {rotations}: give a positive number of random rotations per object "
                       "(or leave it out for the config's eval_rotations)")
    dev = resolve_device(device)
    model, ckpt = load_encoder(checkpoint, dev)
    r = int(ckpt["config"].get("eval_rotations", 8)) if rotations is None else int(rotations)
    if r < 1:
        raise UgtError(f"{checkpoint_file(checkpoint)}: eval_rotations {r} in its config; pass --rotations N (N >= 1)")
    norm = ckpt["config"].get("normalize", "centre")
    ids, splits, clouds = library_clouds(library, None, ckpt["model_args"]["points"], seed, norm)
    gen = torch.Generator().manual_seed(seed)
    rot = random_rotations(len(ids) * r, gen).view(len(ids), r, 3, 3)
    x = torch.einsum("kpj,krij->krpi", torch.from_numpy(clouds), rot).reshape(-1, clouds.shape[1], 3)
    cds = []
    with torch.no_grad():
        for i in range(0, len(x), batch_size):
            xb = x[i:i + batch_size].to(dev)
            cds.append(chamfer_distance(xb, model(xb)[1], reduction="none").cpu())
    per_obj = torch.cat(cds).view(len(ids), r).mean(1).double().numpy()
    result: dict[str, Any] = {
        "checkpoint": str(checkpoint_file(checkpoint).resolve()), "kind": ckpt["kind"],
        "iteration": ckpt["iteration"], "library": str(Path(library).resolve()), "seed": seed,
        "rotations": r, "chamfer": CD_DEFINITION, "normalize": norm,
        "units": "m^2" if norm == "centre" else "(farthest point = 1)^2",
        "note": "library clouds are complete; a V-Encoder is meant for partial clouds" if ckpt["kind"] == "v" else None,
        "splits": {}, "evaluated": _now()}
    for s in SPLITS:
        sel = [i for i, sp in enumerate(splits) if sp == s]
        v = per_obj[sel]
        result["splits"][s] = {"objects": len(sel),
                               "mean": float(v.mean()) if len(v) else None,
                               "median": float(np.median(v)) if len(v) else None,
                               "max": float(v.max()) if len(v) else None,
                               "per_object": {ids[i]: float(per_obj[i]) for i in sel}}
    path = Path(out) if out else checkpoint_file(checkpoint).parent / "eval.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(path, result)
    result["path"] = str(path)
    return result


def _like(points: torch.Tensor, ref: torch.Tensor, normalize: str) -> torch.Tensor:
    """``points`` [B,N,3] moved (and, for ``"unit"``, scaled) the way ``prepare`` moves ``ref`` [B,M,3]."""
    c = ref.mean(dim=1, keepdim=True)
    out = points - c
    if normalize == "unit":
        out = out / (ref - c).norm(dim=-1).amax(dim=1).clamp_min(1e-9)[:, None, None]
    return out


def _stats_by_object(values: np.ndarray, ids: np.ndarray) -> dict[str, Any]:
    objs = list(dict.fromkeys(ids.tolist()))
    per = {o: float(values[ids == o].mean()) for o in objs}
    v = np.asarray(list(per.values()))
    return {"mean": float(v.mean()), "median": float(np.median(v)), "max": float(v.max()),
            "pairs_mean": float(values.mean()), "per_object": per}


def evaluate_pairs(checkpoint: str | Path, pairs: str | Path, s_checkpoint: str | Path | None = None,
                   out: str | Path | None = None, input: str | None = None, device: str = "auto",
                   batch_size: int = 100) -> dict[str, Any]:
    """Reconstruction quality of an encoder on a pairs file (``ugt encoder pairs``), as JSON.

    The input cloud (``input``: "partial", the default for a V-Encoder, or "complete", the default for an
    S-Encoder) is prepared as in training (centred by its own mean; unit-scaled for normalize=unit) and
    reconstructed. Every metric lives in that input frame: the other cloud is moved (and scaled) by the
    same amount, not re-centred, so a reconstruction in the wrong place costs too.

        chamfer_partial      CD(partial, reconstruction)   the V-Encoder's training objective
        chamfer_complete     CD(complete, reconstruction)  how much of the whole object it recovers
        partial_vs_complete  CD(partial, complete)         the data's own gap: a reconstruction that copied
                                                           the partial cloud would score this chamfer_complete
        feature_distance     mean ||z - z_S||_2, z_S = the frozen S-Encoder (``s_checkpoint``) on the
                             centred complete cloud: the distillation term's distance (raw, unweighted)
        s_feature_norm       mean ||z_S||_2: the scale feature_distance compares with

    Each metric: per object (mean over its pairs), then mean / median / max over objects, and the mean
    over pairs. Units as in ``evaluate`` (m^2 for normalize=centre).
    """
    dev = resolve_device(device)
    model, ckpt = load_encoder(checkpoint, dev)
    kind = ckpt["kind"]
    use = input or ("partial" if kind == "v" else "complete")
    if use not in ("partial", "complete"):
        raise UgtError(f"--input {use}: choose partial or complete")
    norm = ckpt["config"].get("normalize", "centre")
    p = load_pairs(pairs)
    s_model = s_ckpt = None
    if s_checkpoint is not None:
        s_model, s_ckpt = load_encoder(s_checkpoint, dev)
        if s_ckpt["kind"] != "s":
            raise UgtError(f"--s-checkpoint {s_checkpoint} is a V-Encoder; pass the S-Encoder's checkpoint")
        if s_ckpt["model_args"]["feature_dim"] != ckpt["model_args"]["feature_dim"]:
            raise UgtError(f"--s-checkpoint {s_checkpoint} has feature_dim {s_ckpt['model_args']['feature_dim']}, "
                           f"the encoder {ckpt['model_args']['feature_dim']}; pass a matching S-Encoder")
    partial = torch.from_numpy(p["partial"])
    complete = torch.from_numpy(p["complete"])
    cols: dict[str, list[torch.Tensor]] = {"chamfer_partial": [], "chamfer_complete": [], "partial_vs_complete": [],
                                           "feature_distance": [], "s_feature_norm": []}
    with torch.no_grad():
        for i in range(0, len(partial), batch_size):
            pa, co = partial[i:i + batch_size].to(dev), complete[i:i + batch_size].to(dev)
            x = pa if use == "partial" else co
            z, recon = model(prepare(x, norm))
            cols["chamfer_partial"].append(chamfer_distance(_like(pa, x, norm), recon, reduction="none").cpu())
            cols["chamfer_complete"].append(chamfer_distance(_like(co, x, norm), recon, reduction="none").cpu())
            cols["partial_vs_complete"].append(
                chamfer_distance(_like(pa, pa, norm), _like(co, pa, norm), reduction="none").cpu())
            if s_model is not None:
                z_s = s_model.encode(prepare(co, s_ckpt["config"].get("normalize", "centre"))).float()
                cols["feature_distance"].append(torch.linalg.vector_norm(z.float() - z_s, dim=1).cpu())
                cols["s_feature_norm"].append(torch.linalg.vector_norm(z_s, dim=1).cpu())
    ids = np.asarray(p["object_id"]).astype(str)
    metrics = {k: _stats_by_object(torch.cat(v).double().numpy(), ids) for k, v in cols.items() if v}
    meta = {}
    try:
        from ugt.encoders.pairs import read_pairs_meta

        meta = read_pairs_meta(pairs) if Path(pairs).is_file() else {}
    except Exception:  # bookkeeping only
        meta = {}
    result: dict[str, Any] = {
        "checkpoint": str(checkpoint_file(checkpoint).resolve()), "kind": kind, "iteration": ckpt["iteration"],
        "pairs": str(Path(pairs).resolve()), "pairs_count": int(len(ids)), "objects": len(set(ids.tolist())),
        "split": meta.get("split"), "input": use, "normalize": norm,
        "s_checkpoint": str(checkpoint_file(s_checkpoint).resolve()) if s_checkpoint else None,
        "chamfer": CD_DEFINITION.replace("; mean over rotations per object", "; mean over pairs per object"),
        "units": "m^2" if norm == "centre" else "(farthest point = 1)^2",
        "frame": f"the {use} cloud's (centred{', unit-scaled' if norm == 'unit' else ''}); the other cloud moved alike",
        "metrics": metrics, "evaluated": _now()}
    path = Path(out) if out else checkpoint_file(checkpoint).parent / "eval_pairs.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(path, result)
    result["path"] = str(path)
    return result


def encode_library(checkpoint: str | Path, library: str | Path, out: str | Path, split: str | None = None,
                   device: str = "auto", batch_size: int = 256) -> dict[str, Any]:
    """Encode each object's centred canonical cloud (no rotation) -> [K, feature_dim] float32.

    ``out`` ending in ``.npz``: arrays ``features``, ``object_id``, ``split``. Ending in ``.npy``: the
    feature array, with ``<out>.json`` beside it listing object ids and splits in row order.
    """
    out = Path(out)
    if out.suffix not in (".npz", ".npy"):
        raise UgtError(f"--out {out}: end it in .npz (features + ids) or .npy (features; ids in a .json beside it)")
    dev = resolve_device(device)
    model, ckpt = load_encoder(checkpoint, dev)
    ids, splits, clouds = library_clouds(library, split, ckpt["model_args"]["points"], 0,
                                         ckpt["config"].get("normalize", "centre"))
    feats = []
    with torch.no_grad():
        for i in range(0, len(clouds), batch_size):
            feats.append(model.encode(torch.from_numpy(clouds[i:i + batch_size]).to(dev)).float().cpu())
    f = torch.cat(feats).numpy().astype(np.float32)
    out.parent.mkdir(parents=True, exist_ok=True)
    meta = {"checkpoint": str(checkpoint_file(checkpoint).resolve()), "kind": ckpt["kind"],
            "iteration": ckpt["iteration"], "library": str(Path(library).resolve()),
            "object_id": ids, "split": splits}
    if out.suffix == ".npz":
        atomic_save_npz(out, {"features": f, "object_id": np.array(ids), "split": np.array(splits)})
    else:
        atomic_save_npy(out, f)
        side = out.with_name(out.name + ".json")
        atomic_write_json(side, meta)
    return {"path": str(out), "shape": list(f.shape), **{k: meta[k] for k in ("kind", "iteration")}}

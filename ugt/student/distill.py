"""Distillation: train the student offline on the teachers' stored trajectories (``ugt distill``).

    stores --TrajectoryDataset (shuffled step batches, this rank's shard)--> groups + action + pose
           --ObjectFeaturizer (S-Encoder of the posed cloud, on the device, no grad)--> object_feature
           --train_student (L2 loss, AdamW, checkpoints, DDP)--> out/checkpoint.pt

Resident (``distill.resident``, since session 26): where every stored step's student inputs fit in
``resident_max_gib`` (the default ``auto``), the same conversion (groups to the device, the object feature of
the stored pose) runs once per stored step, and ``ugt.data.reader.ResidentSteps`` serves the batches by index
from the device: a full shuffle each epoch, and no per-batch reading, copying or feature (the S-Encoder is
frozen and each step's pose fixed, so the feature of a step never changes). Larger stores stream as above.

The student is fed exactly what evaluation feeds it (``ugt.evaluation.policies.StudentPolicy``): the five
env observation groups by name and the 128-d object feature of the current posed cloud, computed by the same
function from the stored ``object_pose`` here and from the env's object pose there.

Vision setting: the student reads ``vision_object_state`` (12) and ``vision_distance`` (36) from the store
in place of object_state / hand_object_distance (``SOURCES["vision"]``), and the V-Encoder feature of the
stored ``partial_cloud`` (``ugt.student.features.partial_features``: float16 as stored, a zero feature where
``partial_count`` is 0). It needs a store from a vision rollout (``ugt rollout --vision``, or
``rollout.vision: true``) and a V-Encoder checkpoint. ``distill.json`` then also records the stores' cameras
(``cameras``), which ``ugt eval`` renders the vision student's env with.

Resume: ``batches(start_step)`` reproduces the stream from ``start_step`` (epoch = start // batches per
epoch, then skips the epoch's first batches), so a resumed run sees the data it has not seen yet.
``out/distill.json`` records the data and encoders; a resume with another encoder or objects is refused.
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path
from typing import Literal

from pydantic import Field

from ugt import UgtError
from ugt.io import atomic_write_json, read_json, saved_state_fits
from ugt.config import StrictModel
from ugt.student.model import ACTION_DIM, STATE_GROUPS, VISION_GROUPS

DISTILL_JSON = "distill.json"
# student group -> stored group, per setting; "object_feature" is computed, never read.
SOURCES = {
    "state": {"proprioception": "proprioception", "previous_action": "previous_action",
              "object_state": "object_state", "hand_object_distance": "hand_object_distance", "time": "time"},
    "vision": {"proprioception": "proprioception", "previous_action": "previous_action",
               "object_state": "vision_object_state", "hand_object_distance": "vision_distance", "time": "time"},
}
VISION_STORE_GROUPS = ("partial_cloud", "partial_count", "vision_object_state", "vision_distance")


class DistillConfig(StrictModel):
    """The ``distill`` section: how the stores are read and the feature computed (the model and the
    optimiser are the ``student`` section)."""

    setting: Literal["state", "vision"] = "state"
    buffer_chunks: int = Field(8, ge=1)  # chunks mixed per shuffle buffer (reader.py: shuffle quality)
    num_workers: int = Field(0, ge=0)  # DataLoader workers per rank
    feature_chunk: int = Field(1024, ge=1)  # samples per encoder call (activation memory ~ chunk x 1 MiB)
    seed: int = 0  # data order
    # Resident: every stored step's student inputs, the object feature included, computed once and kept on the
    # training device; a batch is then an index gather (ugt.data.reader.ResidentSteps). "auto" takes it where
    # they need at most resident_max_gib (246,456 steps: 0.4 GiB) and, on a GPU, half its free memory, and streams
    # where building the table still runs out of memory; "never" streams chunks (TrajectoryDataset) and computes
    # each batch's feature, as before session 26; "always" refuses to stream.
    resident: Literal["auto", "always", "never"] = "auto"
    resident_max_gib: float = Field(8.0, gt=0)


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def student_groups(student_groups_cfg: dict[str, int], setting: str) -> dict[str, int]:
    """The student's groups for a setting: the default state groups become the vision groups there."""
    if setting == "vision" and dict(student_groups_cfg) == STATE_GROUPS:
        return dict(VISION_GROUPS)
    return dict(student_groups_cfg)


def _check_groups(groups: dict[str, int], setting: str, store, feature_dim: int) -> None:
    src = SOURCES[setting]
    for name, dim in groups.items():
        if name == "object_feature":
            if dim != feature_dim:
                raise UgtError(f"student.groups.object_feature is {dim} but the encoder gives {feature_dim}-d "
                               f"features; set it to {feature_dim}")
            continue
        if name not in src:
            raise UgtError(f"student.groups has {name!r}, which distillation cannot feed; use the groups of "
                           f"STATE_GROUPS ({', '.join(STATE_GROUPS)})")
        shape = store.groups[src[name]][0]
        if shape != (dim,):
            raise UgtError(f"student.groups.{name} is {dim} but the store at {store.root} holds {src[name]!r} "
                           f"of shape {shape}; make them equal")
    if "object_feature" not in groups:
        raise UgtError("student.groups lacks object_feature; the student is distilled with the object feature")


def _open_stores(stores) -> list:
    from ugt.data.store import MANIFEST, open_store

    if not stores:
        raise UgtError("no --store given; pass the trajectory store folder(s) written by rollout")
    out = []
    for s in stores:
        if not (Path(s) / MANIFEST).is_file():
            raise UgtError(f"no trajectory store at {s} (no {MANIFEST}); pass the folder rollout wrote")
        store = open_store(s)
        gone = [c["name"] for c in store.chunks if not store.chunk_path(c["name"]).is_dir()]
        if gone:
            raise UgtError(f"chunk {store.chunk_path(gone[0])} is listed in {Path(s) / MANIFEST} but missing"
                           f"{f' ({len(gone)} chunks missing)' if len(gone) > 1 else ''}; run `ugt trajectories "
                           f"verify {s}`, and re-run rollout into a fresh --store for a damaged store")
        out.append(store)
    return out


def _first_batch(ds, convert) -> None:
    """Read and convert the stream's first batch (its first chunks decoded, the feature computed) before
    anything is written: a damaged store or a feature that cannot be computed fails with no run folder."""
    ds.set_epoch(0)
    it = iter(ds)
    try:
        first = next(it, None)
    finally:
        it.close()
    if first is not None:
        convert(first)


def _per_epoch(ds, rank: int, world: int, workers: int, epoch: int | None = None) -> int:
    """Full batches this rank yields in ``epoch`` (default the dataset's next; drop_last), as
    TrajectoryDataset deals them."""
    bps = ds.batches_per_shard(world * max(1, workers), epoch)
    w = max(1, workers)
    return w * min(bps) if ds.even_shards else sum(bps[rank * w:(rank + 1) * w])


def make_batches(ds, convert, workers: int, pin_memory: bool):
    """``batches(start_step)``: an endless stream of converted batches, epoch after epoch, from ``start_step``.

    With workers, one loader with persistent workers serves every epoch: the dataset is set to the start
    epoch once, before the workers copy it, and each pass over the loader is the workers' next epoch."""
    from ugt.data.reader import make_loader

    def batches(start: int):
        # Epochs may differ in length across shards (the chunk deal changes), so walk them.
        epoch, skip = 0, int(start)
        while True:
            n = _per_epoch(ds, ds.rank, ds.world_size, workers, epoch)
            if skip < n:
                break
            skip, epoch = skip - n, epoch + 1
        ds.set_epoch(epoch)  # workers copy the dataset at the first pass and count the epochs on from this one
        loader = make_loader(ds, num_workers=workers, pin_memory=pin_memory, persistent_workers=workers > 0)
        while True:
            if workers == 0:
                ds.set_epoch(epoch)
            for i, b in enumerate(loader):  # one pass: one epoch
                if i >= skip:  # the skipped ones were trained on before the resume
                    yield convert(b)
            skip, epoch = 0, epoch + 1

    return batches


def distill(stores, library, s_encoder, out, student_cfg=None, distill_cfg: DistillConfig | None = None,
            v_encoder=None, resume: bool = False, progress: bool = True, setting: str | None = None,
            init=None) -> dict:
    """Distil the student from ``stores`` into ``out``; returns train_student's summary (+ data sizes).

    ``init``: a student checkpoint (file or run folder) of the same architecture whose weights the run starts
    from instead of random ones (a new optimiser and schedule): another round on more data, e.g. a DAgger
    rollout's store beside the first (``ugt rollout --policy``)."""
    from ugt.assets.library import load_library
    from ugt.data.reader import TrajectoryDataset
    from ugt.student.features import ObjectFeaturizer, stack_clouds
    from ugt.student.train import (CHECKPOINT, StudentConfig, _device, build_model, distributed, load_checkpoint,
                                   student_file, train_student)

    dcfg = distill_cfg or DistillConfig()
    if setting is not None:
        dcfg = dcfg.model_copy(update={"setting": setting})
    scfg = student_cfg or StudentConfig()
    out = Path(out)
    ckpt = out / CHECKPOINT
    if resume and not ckpt.is_file():
        raise UgtError(f"--resume: no {CHECKPOINT} in {out}; drop --resume to start a new run there")
    if not resume and ckpt.is_file():
        raise UgtError(f"{out} already holds a student checkpoint; pass --resume to continue it or another --out")
    init_file = None
    if init is not None:
        if resume:
            raise UgtError("--init starts a new run from another student's weights; a --resume continues its own "
                           "checkpoint: drop one of them")
        init_file = student_file(init)
    opened = _open_stores(stores if isinstance(stores, (list, tuple)) else [stores])
    vision = dcfg.setting == "vision"
    if vision:
        lacking = [g for g in VISION_STORE_GROUPS if any(g not in s.groups for s in opened)]
        if lacking:
            raise UgtError(f"--setting vision needs the vision groups {lacking} in every store; these stores "
                           f"lack them: roll out with `ugt rollout --vision` (rollout.vision: true) into "
                           f"another --store, or use --setting state")
        if v_encoder is None:
            raise UgtError("--setting vision needs --v-encoder CKPT (a V-Encoder from `ugt encoder train --kind v`)")
    elif s_encoder is None:
        raise UgtError("distillation needs --s-encoder CKPT (an S-Encoder from `ugt encoder train --kind s`)")
    enc_path = v_encoder if vision else s_encoder
    enc_file = encoder_file(enc_path)  # fail before the slow part (library, dataset)
    groups = student_groups(scfg.groups, dcfg.setting)
    if groups != scfg.groups:
        scfg = scfg.model_copy(update={"groups": groups})

    rank, local_rank, world = distributed()
    device = _device(scfg, local_rank, world)
    enc_kind = "v" if vision else "s"
    src = SOURCES[dcfg.setting]
    keys = [src[g] for g in groups if g != "object_feature"] + ["action"]
    keys += ["partial_cloud", "partial_count"] if vision else ["object_pose", "object_index"]
    for s in opened:
        for k in keys:
            if k not in s.groups and k != "object_index":
                raise UgtError(f"the store at {s.root} lacks group {k!r} (it has {sorted(s.groups)}); "
                               f"re-run rollout with it")
    ds = TrajectoryDataset(opened, groups=keys, batch_size=scfg.batch_size, buffer_chunks=dcfg.buffer_chunks,
                           seed=dcfg.seed, drop_last=True, rank=rank, world_size=world)
    # library: a library folder, or a mapping object id -> canonical cloud [P, 3] (tests, custom data)
    lib = library if isinstance(library, dict) else load_library(library)
    missing = [o for o in ds.objects if o not in lib]
    if missing:
        raise UgtError(f"objects {missing[:3]} of the stores are not in the library {library if not isinstance(library, dict) else '(given clouds)'}; "
                       f"pass the library the trajectories were rolled out on")
    clouds = stack_clouds([lib[o] if isinstance(lib, dict) else lib[o].cloud() for o in ds.objects])
    featurize = ObjectFeaturizer.from_checkpoint(enc_file, clouds, device, kind=enc_kind, chunk=dcfg.feature_chunk)
    _check_groups(groups, dcfg.setting, opened[0], featurize.feature_dim)
    resident = _use_resident(dcfg, ds.steps, groups, featurize.feature_dim, device)
    non_blocking = device.type == "cuda"

    def convert(b: dict) -> dict:
        batch = {g: b[src[g]].to(device, non_blocking=non_blocking) for g in groups if g != "object_feature"}
        batch["action"] = b["action"].to(device, non_blocking=non_blocking)
        if vision:
            from ugt.student.features import partial_features

            batch["object_feature"] = partial_features(featurize.encoder, featurize.ckpt, b["partial_cloud"],
                                                       b["partial_count"], dcfg.feature_chunk)
        else:
            batch["object_feature"] = featurize(b["object_index"], b["object_pose"])
        return batch

    import torch

    if resident:
        from ugt.data.reader import ResidentSteps

        try:  # the feature of every stored step once, in feature_chunk pieces inside convert; then batches by index
            data = ResidentSteps(ds, convert, scfg.batch_size, seed=dcfg.seed, rank=rank, world_size=world)
        except torch.cuda.OutOfMemoryError:
            if dcfg.resident == "always":
                raise UgtError(f"distill.resident is always, but the stores' {ds.steps} steps do not fit in {device}'s "
                               f"memory; set distill.resident to auto or never") from None
            print(f"distill: the stores' {ds.steps} steps did not fit in {device}'s memory; streaming them instead",
                  flush=True)
            resident = False
            torch.cuda.empty_cache()
    if world > 1:  # every rank must read the same way (free memory differs per GPU): stream if any rank does
        import torch.distributed as tdist

        flag = torch.tensor([int(resident)], device=device)
        tdist.all_reduce(flag, op=tdist.ReduceOp.MIN)
        if int(resident) > flag.item():  # this rank built a table that it will not read: free its memory
            data = None
            if device.type == "cuda":
                torch.cuda.empty_cache()
        resident = bool(flag.item())
    if resident:
        per_epoch = data.batches_per_epoch
        if per_epoch == 0:
            raise UgtError(f"the stores hold {ds.steps} steps, fewer than one batch of {scfg.batch_size} per rank "
                           f"over {world} rank(s); lower student.batch_size")
        batches = data.batches
    else:
        per_epoch = _per_epoch(ds, rank, world, dcfg.num_workers)
        if per_epoch == 0:
            # Batches are cut from whole chunks within each loader shard (rank x worker), so a shard needs a
            # batch's worth of steps in its own chunks: few chunks can leave every shard short (demo_lease's
            # H100 run: 17,159 steps in 3 chunks over 4 workers at batch 8,192).
            shards = world * max(1, dcfg.num_workers)
            raise UgtError(f"no loader shard gets a full batch: the stores hold {ds.steps} steps in {len(ds._units)} "
                           f"chunks, dealt over {shards} shards ({world} ranks x {max(1, dcfg.num_workers)} workers), "
                           f"and student.batch_size is {scfg.batch_size}; lower student.batch_size (below a shard's "
                           f"steps) or distill.num_workers")
        _first_batch(ds, convert)
        batches = make_batches(ds, convert, dcfg.num_workers, non_blocking)
    epochs_asked = scfg.epochs
    if epochs_asked is not None:  # the passes the config asks for, as steps over this store
        scfg = scfg.model_copy(update={"steps": max(1, math.ceil(epochs_asked * ds.steps / (scfg.batch_size * world))),
                                       "epochs": None})
    cameras = _store_cameras(opened) if vision else None
    record = {"setting": dcfg.setting, "groups": groups, "sources": src, "cameras": cameras,
              "encoder": {"kind": enc_kind, "path": str(Path(enc_path).resolve()),
                          "sha256": file_sha256(enc_file)},
              "stores": [str(s.root.resolve()) for s in opened], "library": None if isinstance(library, dict) else str(Path(library).resolve()),
              "objects": ds.objects, "steps": ds.steps, "trajectories": sum(s.trajectories for s in opened),
              "batches_per_epoch": per_epoch, "resident": resident, "student_steps": scfg.steps,
              "student_epochs": epochs_asked, "distill": dcfg.model_dump(mode="json"),
              # the env the trajectories were recorded in, so that `ugt eval` can say where its env differs
              "store_env": _store_env(opened),
              "init": None if init_file is None else {"checkpoint": str(init_file.resolve()),
                                                      "sha256": file_sha256(init_file)}}
    # before anything is written to out, so that an --init that does not fit leaves nothing
    torch.manual_seed(scfg.seed)  # the initial weights follow student.seed (`ugt distill --seed`), as dropout does
    model = build_model(scfg)
    if init_file is not None:
        fix = "pass a student of this preset's student: architecture (blocks, d_model, heads, ffn, head_dims, groups)"
        saved = load_checkpoint(init_file, fix=fix, keys=("model",))
        with saved_state_fits(init_file, "its weights do not fit this student", fix):
            model.load_state_dict(saved["model"])
    _check_record(out, record, resume)
    if rank == 0:
        out.mkdir(parents=True, exist_ok=True)
        atomic_write_json(out / DISTILL_JSON, record)

    summary = train_student(model, batches, scfg, out, resume=resume, progress=progress)
    summary.update({"setting": dcfg.setting, "objects": len(ds.objects), "store_steps": ds.steps,
                    "epochs": round(summary["step"] * scfg.batch_size * world / max(1, ds.steps), 4),
                    "resident": resident})
    return summary


def resident_bytes(steps: int, groups: dict[str, int]) -> int:
    """The float32 bytes ResidentSteps holds for ``steps`` stored steps: every student group (the object
    feature included) and the 24-d action."""
    return 4 * int(steps) * (sum(groups.values()) + ACTION_DIM)


def _use_resident(dcfg: DistillConfig, steps: int, groups: dict[str, int], feature_dim: int, device=None) -> bool:
    """Whether to train resident: "never" no; "always" where the table fits resident_max_gib (else an error);
    "auto" where it fits that and, on a CUDA device, half the memory free now (the model and its activations
    need the rest). A table that still does not fit falls back to streaming (distill)."""
    need = resident_bytes(steps, {**groups, "object_feature": feature_dim}) / 2 ** 30
    if dcfg.resident == "never":
        return False
    if need > dcfg.resident_max_gib:
        if dcfg.resident == "always":
            raise UgtError(f"distill.resident is always, but the stores' {steps} steps need {need:.1f} GiB resident, "
                           f"over distill.resident_max_gib {dcfg.resident_max_gib}; raise it or set resident: auto")
        return False
    if dcfg.resident == "auto" and device is not None and getattr(device, "type", str(device)) == "cuda":
        import torch

        free, _ = torch.cuda.mem_get_info(device)
        return need <= 0.5 * free / 2 ** 30
    return True


def _store_cameras(stores) -> dict | None:
    """The cameras the vision stores were rendered with (their rollout env config), or None when no store
    records them (stores not written by ``ugt rollout``); stores rendered with different cameras are refused:
    evaluation renders one camera setting."""
    found = {}
    for s in stores:
        env = s.config.get("env") if isinstance(s.config, dict) else None
        cams = env.get("cameras") if isinstance(env, dict) and env.get("vision") else None
        if cams is not None:  # max_worlds_per_render bounds memory; it does not change the clouds
            cams = {k: v for k, v in cams.items() if k != "max_worlds_per_render"}
            found[json.dumps(cams, sort_keys=True)] = (cams, s.root)
    if len(found) > 1:
        (_, a), (_, b) = list(found.values())[:2]
        raise UgtError(f"the vision stores {a} and {b} were rendered with different cameras (rollout.cameras); "
                       f"distil from stores of one camera setting")
    return next(iter(found.values()))[0] if found else None


def _store_env(stores) -> dict | None:
    """The env config the first store that records one was rolled out in (``ugt rollout`` writes it into the
    manifest), or None."""
    for s in stores:
        env = s.config.get("env") if isinstance(s.config, dict) else None
        if isinstance(env, dict):
            return env
    return None


def encoder_file(path) -> Path:
    from ugt.encoders.train import checkpoint_file

    f = checkpoint_file(path)
    if not f.is_file():
        raise UgtError(f"no encoder checkpoint at {f}: train one with `ugt encoder train` and pass its file")
    return f


def _check_record(out: Path, record: dict, resume: bool) -> None:
    """A resume must use the same encoder and objects: another feature would change what was learnt."""
    f = out / DISTILL_JSON
    if not resume or not f.is_file():
        return
    old = read_distill_json(f, "delete the run folder to start over, or distil into another --out")
    for key, what in (("setting", "setting"), ("objects", "objects of the stores")):
        if old.get(key) != record[key]:
            raise UgtError(f"{f}: the run was started with other {what}; pass the same stores/--setting or another --out")
    if "cameras" in old and old["cameras"] != record["cameras"]:
        raise UgtError(f"{f}: the run was started on stores rendered with other cameras; pass those stores "
                       f"or another --out")
    if old.get("encoder", {}).get("sha256") != record["encoder"]["sha256"]:
        raise UgtError(f"{f}: the run was started with encoder {old.get('encoder', {}).get('path')}; pass that "
                       f"checkpoint again or train into another --out")


def read_distill_record(student_ckpt: str | Path) -> dict | None:
    """The distill.json beside a student checkpoint (None for a student trained by other means)."""
    p = Path(student_ckpt)
    f = (p if p.is_dir() else p.parent) / DISTILL_JSON
    fix = "restore the distill.json `ugt distill` wrote beside the checkpoint, or delete it (a state student)"
    return read_distill_json(f, fix) if f.is_file() else None


def read_distill_json(f: Path, fix: str) -> dict:
    """A distill.json, as a dict whose "encoder" (when there) is a mapping; else a one-line UgtError."""
    rec = read_json(f, "distill record", fix)
    if "encoder" in rec and not isinstance(rec["encoder"], dict):
        raise UgtError(f"{f}: its 'encoder' is not a mapping; {fix}")
    return rec


__all__ = ["DistillConfig", "distill", "make_batches", "read_distill_record", "student_groups", "SOURCES",
           "VISION_STORE_GROUPS", "DISTILL_JSON", "file_sha256", "encoder_file"]

"""Offline (behaviour-cloning) training of the student on teacher trajectories.

``train_student(model, batches, cfg, out_dir)`` runs AdamW on the loss between predicted and teacher
actions, single-GPU or DDP (launched by torchrun), with bf16 autocast, optional torch.compile, gradient
clipping, a warmup + decay schedule, atomic checkpoints and resume, a tqdm bar and a CSV log.

Choices and why:
- Loss: mean squared error over the batch and the 24 action dims. The paper writes L = ||A - P||_2;
  the squared, per-dimension mean has the same minimiser and a gradient that does not blow up as P -> A.
  The log also reports ``l2``, the mean per-sample Euclidean norm ||A - P||_2, to compare with the
  paper's "~0.015 at convergence" whichever reading is theirs.
- Data: ``batches`` is an iterable of dicts {group name: [B, dim], "action": [B, 24]} (this rank's shard
  under DDP), or a callable ``batches(start_step)`` returning one, so that a resumed run can skip the
  data it has already seen; training stops at ``cfg.steps`` or when the data runs out.
- Checkpoints hold model, optimiser, scheduler, step, config and every RNG state; with a stream that
  starts where it stopped, a resumed run matches an uninterrupted one bit for bit (tested on the CPU).
- No host syncs in the step loop except at log steps (losses stay on the device until then). Each log row
  also has ``data_s``, the host's seconds inside the batch stream in that window: near the window's length,
  the data (reading, host-to-device copies, the object feature's launches) bounds the step, not the model
  (an upper bound: with CUDA's launch queue full, the feature's launches wait there for the GPU too).
"""

from __future__ import annotations

import csv
import json
import math
import os
import random
import time
from pathlib import Path
from typing import Callable, Iterable, Literal, Sequence

import numpy as np
import torch
import torch.distributed as dist
import torch.nn.functional as F
from pydantic import Field, model_validator
from tqdm import tqdm

from ugt import UgtError, stack_versions
from ugt.io import atomic_torch_save, atomic_write_json, load_torch, named_os_error, saved_state_fits
from ugt.config import StrictModel
from ugt.student.model import ACTION_DIM, STATE_GROUPS, UniGraspTransformer

CHECKPOINT = "checkpoint.pt"
LOG = "log.csv"
SUMMARY = "train.json"
# Fields that may change between a run and its resume (more steps, other cadence); any other change
# would silently train a different model or schedule, so it is refused.
RESUMABLE_CHANGES = {"steps", "checkpoint_every", "log_every", "compile", "compile_mode", "device"}
# torch.compile's modes, and those that add CUDA graphs (whose steps are then marked, see train_student)
CompileMode = Literal["default", "reduce-overhead", "max-autotune", "max-autotune-no-cudagraphs"]
CUDA_GRAPH_MODES = ("reduce-overhead", "max-autotune")


def student_file(path: str | Path) -> Path:
    """The checkpoint file of a student given as its file or its run folder (``ugt distill --out``)."""
    p = Path(path)
    f = p / CHECKPOINT if p.is_dir() else p
    if not f.is_file():
        raise UgtError(f"no student checkpoint at {f}: pass the checkpoint.pt (or the run folder) `ugt distill` wrote")
    return f


class StudentConfig(StrictModel):
    """The ``student`` section: architecture (defaults = the authors') and offline training."""

    # architecture
    groups: dict[str, int] = Field(default_factory=lambda: dict(STATE_GROUPS))  # token order = key order
    blocks: int = Field(12, ge=0, le=64)  # K; 0 = the MLP-only baseline
    d_model: int = Field(256, ge=8)
    heads: int = Field(16, ge=1)
    ffn: int = Field(2048, ge=1)
    dropout: float = Field(0.1, ge=0.0, lt=1.0)
    norm_first: bool = False  # False = post-LN, PyTorch's default encoder layer (the authors')
    head_dims: list[int] = Field(default_factory=lambda: [1024, 1024, 512, 512])
    position: Literal["sinusoidal", "learned"] = "sinusoidal"
    attention: Literal["broadcast", "sdpa"] = "broadcast"  # broadcast: 4x faster at 6 tokens (model.py)
    # training
    lr: float = Field(1e-4, gt=0.0)
    weight_decay: float = Field(0.01, ge=0.0)  # AdamW's default; applied to matrices only
    betas: tuple[float, float] = (0.9, 0.999)
    schedule: Literal["constant", "cosine", "linear"] = "constant"
    warmup: int = Field(0, ge=0)  # linear warmup steps
    min_lr_ratio: float = Field(0.0, ge=0.0, le=1.0)  # end of the cosine/linear decay, as a fraction of lr
    grad_clip: float = Field(1.0, ge=0.0)  # max global grad norm; 0 = off
    batch_size: int = Field(32768, ge=1)  # per rank
    steps: int = Field(100_000, ge=1)
    # Passes over the stored steps, in place of steps: distillation sets steps = ceil(epochs x stored steps /
    # (batch_size x ranks)) from the store it reads, so the passes stay put when a store grows (the paper: 100).
    epochs: float | None = Field(None, gt=0)
    checkpoint_every: int = Field(1000, ge=1)
    log_every: int = Field(50, ge=1)
    bf16: bool = True  # autocast on CUDA; ignored on the CPU
    compile: bool = False
    # torch.compile's mode. "reduce-overhead" adds CUDA graphs: at the demo's batch 2,048 a K = 12 step took 28-38 ms
    # on an H200 (session 28) against ~6.5 ms of matmuls at bench_student's rate, so launches bound it (to measure:
    # tools/bench_student.py --compile-modes). No effect without compile, nor on the CPU.
    compile_mode: CompileMode = "default"
    seed: int = 0
    device: str = "auto"  # auto = cuda if available, else cpu

    @model_validator(mode="after")
    def _check(self) -> "StudentConfig":
        if self.d_model % self.heads:
            raise ValueError(f"d_model {self.d_model} must be divisible by heads {self.heads}")
        if not self.groups or any(v < 1 for v in self.groups.values()):
            raise ValueError("groups must map each observation group to a positive size")
        if any(d < 1 for d in self.head_dims):
            raise ValueError("head_dims must be positive")
        if self.epochs is not None and "steps" in self.model_fields_set:
            raise ValueError("set student.steps or student.epochs, not both (epochs sets the steps from the store)")
        if self.device not in ("auto", "cpu", "cuda") and not self.device.startswith("cuda:"):
            raise ValueError(f"device must be auto, cpu, cuda or cuda:N, got {self.device!r}")
        return self


def build_model(cfg: StudentConfig) -> UniGraspTransformer:
    return UniGraspTransformer(
        cfg.groups, cfg.blocks, cfg.d_model, cfg.heads, cfg.ffn, cfg.dropout, cfg.norm_first,
        tuple(cfg.head_dims), cfg.position, cfg.attention, ACTION_DIM,
    )


def student_loss(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean squared error in float32 (the autocast output is bf16)."""
    return F.mse_loss(pred.float(), target.float())


def lr_factor(step: int, cfg: StudentConfig) -> float:
    """Multiplier of cfg.lr at ``step``: linear warmup, then constant / cosine / linear to min_lr_ratio."""
    if step < cfg.warmup:
        return (step + 1) / cfg.warmup
    if cfg.schedule == "constant":
        return 1.0
    t = min(1.0, (step - cfg.warmup) / max(1, cfg.steps - cfg.warmup))
    decay = 0.5 * (1.0 + math.cos(math.pi * t)) if cfg.schedule == "cosine" else 1.0 - t
    return cfg.min_lr_ratio + (1.0 - cfg.min_lr_ratio) * decay


def distributed() -> tuple[int, int, int]:
    """(rank, local_rank, world_size); starts the process group when launched by torchrun."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    if dist.is_initialized():
        return dist.get_rank(), int(os.environ.get("LOCAL_RANK", "0")), dist.get_world_size()
    return 0, 0, 1


def _device(cfg: StudentConfig, local_rank: int, world: int) -> torch.device:
    if cfg.device == "cpu" or (cfg.device == "auto" and not torch.cuda.is_available()):
        return torch.device("cpu")
    if not torch.cuda.is_available():
        raise UgtError(f"student.device is '{cfg.device}' but no CUDA device is visible; use 'auto' or 'cpu'")
    if world > 1 or cfg.device in ("auto", "cuda"):
        return torch.device("cuda", local_rank)
    return torch.device(cfg.device)


def _rng_state() -> dict:
    state = {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def _set_rng_state(state: dict) -> None:
    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])
    random.setstate(state["python"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"][: torch.cuda.device_count()])


def save_checkpoint(path: Path, model, optimizer, scheduler, step: int, cfg: StudentConfig) -> None:
    """Write atomically: a killed run leaves the previous checkpoint intact, never a torn one."""
    atomic_torch_save(path, {"model": model.state_dict(), "optimizer": optimizer.state_dict(),
                             "scheduler": scheduler.state_dict(), "step": step, "config": cfg.model_dump(mode="json"),
                             "rng": _rng_state(), "parameters": model.count_parameters()})


# What to do about a damaged checkpoint in the run folder (``ugt distill --out``) being resumed.
RESUME_FIX = "delete it to start the run over, or pass another --out"
CHECKPOINT_KEYS = ("model", "optimizer", "scheduler", "step", "config", "rng")


def load_checkpoint(path: Path, map_location="cpu", fix: str = RESUME_FIX, keys: Sequence[str] = ()) -> dict:
    """The dict ``save_checkpoint`` wrote (holding ``keys``); a missing, damaged or foreign file is a one-line
    UgtError naming it and ``fix`` (the default: the resumed run's ``--out``)."""
    return load_torch(path, "student checkpoint", fix, keys, map_location=map_location, weights_only=False)


def log_speed(rows: list[dict]) -> dict:
    """Training speed from the rows of a student's log.csv (``ugt.io.csv_rows``): the median samples/s of the
    windows after the first (which holds torch.compile and the first batches), the first window's end, and the
    median share of a window spent waiting for batches (``data_s``; logs since session 26). {} under two rows."""
    rows = [r for r in rows if r.get("samples_per_s")]
    if len(rows) < 2:
        return {}
    rates = sorted(float(r["samples_per_s"]) for r in rows[1:])
    out = {"samples_per_s_median": round(rates[len(rates) // 2], 1), "first_window_step": int(rows[0]["step"]),
           "first_window_s": round(float(rows[0]["elapsed_s"]), 2)}
    shares = sorted(float(b["data_s"]) / (float(b["elapsed_s"]) - float(a["elapsed_s"]))
                    for a, b in zip(rows, rows[1:]) if b.get("data_s") and float(b["elapsed_s"]) > float(a["elapsed_s"]))
    if shares:
        out["data_wait_share_median"] = round(shares[len(shares) // 2], 3)
    return out


def _check_resume(saved: dict, cfg: StudentConfig, path: Path) -> None:
    now = cfg.model_dump(mode="json")
    for key, value in saved.items():
        if key not in RESUMABLE_CHANGES and now.get(key) != value:
            raise UgtError(f"{path}: saved with {key}={value!r} but the config says {now.get(key)!r}; "
                           f"restore it, or train into a fresh --out")


def _param_groups(model: torch.nn.Module, weight_decay: float) -> list[dict]:
    # Decay matrices only: decaying biases, LayerNorm gains and position codes only hurts.
    decay = [p for p in model.parameters() if p.requires_grad and p.dim() >= 2]
    rest = [p for p in model.parameters() if p.requires_grad and p.dim() < 2]
    return [{"params": decay, "weight_decay": weight_decay}, {"params": rest, "weight_decay": 0.0}]


def train_student(
    model: UniGraspTransformer,
    batches: Iterable[dict[str, torch.Tensor]] | Callable[[int], Iterable[dict[str, torch.Tensor]]],
    cfg: StudentConfig,
    out_dir: str | Path,
    resume: bool = True,
    progress: bool = True,
) -> dict:
    """Train ``model`` in place; return a summary dict (also written to out_dir/train.json on rank 0)."""
    rank, local_rank, world = distributed()
    device = _device(cfg, local_rank, world)
    out = Path(out_dir)
    ckpt_path = out / CHECKPOINT
    main = rank == 0
    if main:
        out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(cfg.seed + rank)  # dropout differs per rank; DDP syncs the initial weights itself
    np.random.seed(cfg.seed + rank)
    random.seed(cfg.seed + rank)
    if device.type == "cuda":
        torch.cuda.set_device(device)
        torch.backends.cuda.matmul.allow_tf32 = True  # fp32 leftovers (loss, optimiser) only
        torch.backends.cudnn.allow_tf32 = True

    model.to(device)
    optimizer = torch.optim.AdamW(_param_groups(model, cfg.weight_decay), lr=cfg.lr, betas=cfg.betas,
                                  fused=device.type == "cuda")  # one kernel for all tensors
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda s: lr_factor(s, cfg))
    step = 0
    if resume and ckpt_path.is_file():
        saved = load_checkpoint(ckpt_path, keys=CHECKPOINT_KEYS)
        if not isinstance(saved["config"], dict):
            raise UgtError(f"{ckpt_path}: its config is not a mapping; {RESUME_FIX}")
        _check_resume(saved["config"], cfg, ckpt_path)
        with saved_state_fits(ckpt_path, "the student checkpoint does not fit this model", RESUME_FIX):
            model.load_state_dict(saved["model"])
            optimizer.load_state_dict(saved["optimizer"])
            scheduler.load_state_dict(saved["scheduler"])
            step = int(saved["step"])
            _set_rng_state(saved["rng"])
        if main:
            tqdm.write(f"student: resumed from {ckpt_path} at step {step}")
    if world > 1:
        dist.barrier()  # nobody reads a checkpoint rank 0 is about to replace
    n_params = model.count_parameters()
    if main:
        tqdm.write(f"student: {n_params:,} parameters (K={cfg.blocks} blocks, d={cfg.d_model}, "
                   f"heads {cfg.heads}, FFN {cfg.ffn}, head {cfg.head_dims}); world {world}, device {device}")

    net = torch.compile(model, mode=cfg.compile_mode) if cfg.compile else model
    # CUDA graphs replay into the same output buffers: each step is marked so that its graphs' outputs are only
    # read within it (the loss sums are copies)
    mark_step = cfg.compile and cfg.compile_mode in CUDA_GRAPH_MODES and device.type == "cuda"
    if world > 1:
        ids = [device.index] if device.type == "cuda" else None
        net = torch.nn.parallel.DistributedDataParallel(net, device_ids=ids)
    net.train()
    autocast = torch.autocast(device.type, dtype=torch.bfloat16, enabled=cfg.bf16 and device.type == "cuda")
    names = list(model.groups)

    log_file = None
    if main:
        # Keep the rows up to the resumed step; rows logged after the last checkpoint are replayed.
        rows = []
        if step and (out / LOG).is_file():
            with open(out / LOG, newline="") as f:
                rows = [r for r in list(csv.reader(f))[1:] if r and int(r[0]) <= step]
        log_file = open(out / LOG, "w", newline="")
        writer = csv.writer(log_file)
        writer.writerows([["step", "loss", "l2", "lr", "grad_norm", "samples_per_s", "elapsed_s", "data_s"], *rows])
    bar = tqdm(total=cfg.steps, initial=step, desc="student", disable=not (main and progress), dynamic_ncols=True)
    stream = batches(step) if callable(batches) else batches
    zero = torch.zeros((), device=device)
    loss_sum, l2_sum, seen, window = zero.clone(), zero.clone(), 0, 0
    grad_norm = zero.clone()
    last_loss = float("nan")
    t0 = t_win = time.perf_counter()
    start_step = step

    def checkpoint() -> None:
        if main:
            save_checkpoint(ckpt_path, model, optimizer, scheduler, step, cfg)

    batch_iter = iter(stream)
    data_s = 0.0  # host seconds spent waiting for batches in this log window (reading, converting, features)
    try:
        while True:
            t_data = time.perf_counter()
            batch = next(batch_iter, None)
            data_s += time.perf_counter() - t_data
            if batch is None or step >= cfg.steps:
                break
            missing = [k for k in names + ["action"] if k not in batch]
            if missing:
                raise UgtError(f"student batch lacks {missing}; it has {sorted(batch)} "
                               f"(the groups come from student.groups)")
            if mark_step:
                torch.compiler.cudagraph_mark_step_begin()
            obs = {k: batch[k].to(device, non_blocking=True) for k in names}
            target = batch["action"].to(device, non_blocking=True)
            with autocast:
                pred = net(obs)
            loss = student_loss(pred, target)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            if cfg.grad_clip > 0:
                grad_norm = torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
            optimizer.step()
            scheduler.step()
            step += 1
            window += 1
            seen += target.shape[0]
            with torch.no_grad():
                loss_sum += loss.detach()
                l2_sum += (pred.detach().float() - target.float()).norm(dim=-1).mean()
            if step % cfg.log_every == 0 or step == cfg.steps:
                stats = torch.stack([loss_sum / window, l2_sum / window, grad_norm.float()])
                if world > 1:
                    dist.all_reduce(stats)
                    stats /= world
                loss_v, l2_v, gn_v = stats.tolist()  # the one host sync per log window
                now = time.perf_counter()
                rate = seen * world / (now - t_win)
                last_loss = loss_v
                if main:
                    try:
                        writer.writerow([step, f"{loss_v:.6g}", f"{l2_v:.6g}", f"{scheduler.get_last_lr()[0]:.6g}",
                                         f"{gn_v:.4g}", f"{rate:.1f}", f"{now - t0:.3f}", f"{data_s:.4f}"])
                        log_file.flush()
                    except OSError as exc:  # a full disk: named, so the CLI says which file in one line
                        raise named_os_error(exc, out / LOG) from exc
                    bar.set_postfix(loss=f"{loss_v:.4g}", l2=f"{l2_v:.4g}", sps=f"{rate:,.0f}")
                loss_sum.zero_()
                l2_sum.zero_()
                seen, window, t_win, data_s = 0, 0, now, 0.0
            bar.update(1)
            if step % cfg.checkpoint_every == 0 and step < cfg.steps:
                checkpoint()
        if step > start_step:  # a finished run re-run trains nothing and leaves its checkpoint alone
            checkpoint()
    except KeyboardInterrupt:  # Ctrl-C keeps the work done so far; a hard kill falls back to the last one
        checkpoint()
        raise
    finally:
        bar.close()
        if log_file:
            try:
                log_file.close()
            except OSError:  # its unflushed rows hit the same full disk; the error above says so
                pass

    this_call = round(time.perf_counter() - t0, 3)
    summary = {"step": step, "steps": cfg.steps, "resumed_from": start_step, "loss": last_loss,
               "parameters": n_params, "world_size": world, "device": str(device), "versions": stack_versions(),
               "seconds": this_call, "seconds_this_call": this_call}
    if main:
        # A resumed run reports the whole run: its training seconds summed over the calls, and the last logged
        # loss where this call logged none (a call that found the run finished used to write loss NaN and
        # 0.2 s over the real figures: session 16's demo student).
        if start_step and (out / SUMMARY).is_file():
            try:
                prior = json.loads((out / SUMMARY).read_text())
                summary["seconds"] = round(float(prior.get("seconds", 0.0)) + this_call, 3)
            except (OSError, ValueError, TypeError):
                pass  # an unreadable summary: this call's seconds only
        if math.isnan(last_loss) and rows:
            try:
                summary["loss"] = float(rows[-1][1])
            except (IndexError, ValueError):
                pass
        atomic_write_json(out / SUMMARY, summary, indent=2)
    return summary


def synthetic_batches(groups: dict[str, int], batch_size: int, seed: int = 0, start: int = 0,
                      steps: int | None = None, action_dim: int = ACTION_DIM, used: int = 8):
    """A deterministic stream with a learnable target: action = tanh(W x) for one fixed random W that reads
    ``used`` of the concatenated inputs (a few features matter, as in a policy; learnable in tens of steps).
    Batch i depends only on (seed, i), so ``start`` resumes the stream exactly."""
    total = sum(groups.values())
    gen = torch.Generator().manual_seed(seed)
    w = torch.zeros(total, action_dim)
    rows = torch.randperm(total, generator=gen)[:used]
    w[rows] = torch.randn(used, action_dim, generator=gen) / math.sqrt(used)
    i = start
    while steps is None or i < steps:
        g = torch.Generator().manual_seed(seed * 1_000_003 + i + 1)
        x = {name: torch.randn(batch_size, dim, generator=g) for name, dim in groups.items()}
        yield {**x, "action": torch.tanh(torch.cat(list(x.values()), 1) @ w)}
        i += 1

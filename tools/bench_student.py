"""Training throughput of the student: samples/s of forward + backward + clip + AdamW step.

Cases (all bf16 autocast on CUDA, fp32 weights, fused AdamW, dropout on, data already on the device):
  ours            UniGraspTransformer, K=12, heads 16, FFN 2048, SDPA attention
  ours-broadcast  the same with the broadcast 6x6 attention (the model's default; fuses under compile)
  ours-k0         the MLP-only baseline (K=0)
  torch           the same model with a stock nn.TransformerEncoder (the authors' construction)
  ours-math|flash|efficient|cudnn   (only when named in --cases) "ours" with that SDPA backend forced
each also compiled (torch.compile) with --compile, in each of --compile-modes (e.g. default,reduce-overhead: the
latter adds CUDA graphs, for small batches whose steps wait on kernel launches), at each of --batch's sizes.

    python tools/bench_student.py --out bench.json [--compile] [--batch 32768] [--iters 20]
    python tools/bench_student.py --batch 2048,8192 --cases ours-broadcast --compile --only-compiled \
        --compile-modes default,reduce-overhead --iters 50 --out bench.json    # the demo presets' batch
    python tools/bench_student.py --device cpu --batch 64 --iters 2      # smoke check, seconds
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import gc
import itertools
import json
import sys
import time
import typing
from pathlib import Path

import torch
import torch.nn.functional as F

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing
from ugt import stack_versions  # noqa: E402
from ugt.student.model import STATE_GROUPS, TorchEncoderStudent, UniGraspTransformer  # noqa: E402
from ugt.student.train import CUDA_GRAPH_MODES, CompileMode  # noqa: E402

CASES = ("ours", "ours-broadcast", "ours-k0", "torch")
COMPILE_MODES = typing.get_args(CompileMode)  # torch.compile's, as student.compile_mode takes them
# Diagnostics: "ours" with one SDPA backend forced (PyTorch otherwise picks flash/cuDNN/efficient itself).
BACKENDS = {"ours-math": "MATH", "ours-flash": "FLASH_ATTENTION", "ours-efficient": "EFFICIENT_ATTENTION",
            "ours-cudnn": "CUDNN_ATTENTION"}


def build(case: str, a) -> torch.nn.Module:
    kw = dict(d_model=a.d_model, heads=a.heads, ffn=a.ffn, dropout=a.dropout, norm_first=a.norm_first)
    if case == "torch":
        return TorchEncoderStudent(STATE_GROUPS, blocks=a.blocks, **kw)
    blocks = 0 if case == "ours-k0" else a.blocks
    attention = "broadcast" if case == "ours-broadcast" else "sdpa"
    return UniGraspTransformer(STATE_GROUPS, blocks=blocks, attention=attention, **kw)


def flops_per_sample(blocks: int, a) -> float:
    """Matmul FLOPs of one sample, forward + backward (= 3 x forward)."""
    T, d = len(STATE_GROUPS), a.d_model
    fwd = sum(STATE_GROUPS.values()) * d
    fwd += blocks * (T * (4 * d * d + 2 * d * a.ffn) + 2 * T * T * d)
    dims = [T * d, 1024, 1024, 512, 512, 24]
    fwd += sum(i * o for i, o in zip(dims, dims[1:]))
    return 3 * 2 * fwd


def run_case(case: str, compiled: bool, a, device: torch.device, batch: int, mode: str = "default") -> dict:
    torch.manual_seed(0)
    model = build(case, a).to(device).train()
    params = sum(p.numel() for p in model.parameters())
    net = torch.compile(model, mode=mode) if compiled else model
    graphed = compiled and mode in CUDA_GRAPH_MODES and device.type == "cuda"
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4, fused=device.type == "cuda")
    obs = {k: torch.randn(batch, d, device=device) for k, d in STATE_GROUPS.items()}
    target = torch.randn(batch, 24, device=device)
    autocast = torch.autocast(device.type, dtype=torch.bfloat16, enabled=device.type == "cuda")

    backend = contextlib.nullcontext
    if case in BACKENDS:
        from torch.nn.attention import SDPBackend, sdpa_kernel

        backend = lambda: sdpa_kernel(getattr(SDPBackend, BACKENDS[case]))  # noqa: E731 (one use each)

    def step():
        if graphed:  # as ugt.student.train does: a step's CUDA-graph outputs are read within that step only
            torch.compiler.cudagraph_mark_step_begin()
        with autocast, backend():
            pred = net(obs)
        loss = F.mse_loss(pred.float(), target)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()

    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    t = time.perf_counter()
    for _ in range(a.warmup):
        step()
    sync()
    warm_s = time.perf_counter() - t
    t = time.perf_counter()
    for _ in range(a.iters):
        step()
    sync()
    dt = (time.perf_counter() - t) / a.iters
    blocks = 0 if case == "ours-k0" else a.blocks
    out = {"case": case, "compiled": compiled, "compile_mode": mode if compiled else None, "batch": batch,
           "blocks": blocks, "parameters": params,
           "samples_per_s": round(batch / dt, 1), "ms_per_step": round(dt * 1e3, 3),
           "warmup_s": round(warm_s, 2), "tflops": round(flops_per_sample(blocks, a) * batch / dt / 1e12, 1)}
    if device.type == "cuda":
        out["peak_memory_gib"] = round(torch.cuda.max_memory_allocated(device) / 2**30, 2)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--batch", default="32768", help="batch size, or a comma-separated list of them")
    p.add_argument("--iters", type=int, default=20)
    p.add_argument("--warmup", type=int, default=None, help="untimed steps first (default 3 on CUDA, 1 on the CPU)")
    p.add_argument("--blocks", type=int, default=12)
    p.add_argument("--d-model", type=int, default=256)
    p.add_argument("--heads", type=int, default=16)
    p.add_argument("--ffn", type=int, default=2048)
    p.add_argument("--dropout", type=float, default=0.1)
    p.add_argument("--norm-first", action="store_true")
    p.add_argument("--cases", default=",".join(CASES), help=f"comma-separated subset of {','.join(CASES)}")
    p.add_argument("--compile", action="store_true", help="also time each case under torch.compile")
    p.add_argument("--only-compiled", action="store_true", help="with --compile, skip the eager runs")
    p.add_argument("--compile-modes", default="default",
                   help="with --compile, comma-separated torch.compile modes (default, reduce-overhead, max-autotune, "
                        "max-autotune-no-cudagraphs)")
    p.add_argument("--out", type=Path, default=None, help="write the results as JSON here")
    a = p.parse_args(argv)
    device = torch.device(a.device)
    if a.warmup is None:
        a.warmup = 3 if device.type == "cuda" else 1
    if device.type == "cuda":
        torch.backends.cuda.matmul.allow_tf32 = True
    cases = [c for c in a.cases.split(",") if c]
    bad = [c for c in cases if c not in CASES + tuple(BACKENDS)]
    if bad:
        p.error(f"unknown case {bad[0]!r}; choose from {', '.join(CASES + tuple(BACKENDS))}")
    try:
        batches = [int(b) for b in str(a.batch).split(",") if b]
    except ValueError:
        p.error(f"--batch {a.batch!r}: give sizes as integers, e.g. 2048,8192")
    if not batches or min(batches) < 1:
        p.error(f"--batch {a.batch!r}: give at least one size of 1 or more")
    compile_modes = [m for m in a.compile_modes.split(",") if m]
    bad = [m for m in compile_modes if m not in COMPILE_MODES]
    if bad or not compile_modes:
        p.error(f"unknown compile mode {(bad or [a.compile_modes])[0]!r}; choose from {', '.join(COMPILE_MODES)}")
    runs = ([] if a.compile and a.only_compiled else [(False, "default")]) + \
        ([(True, m) for m in compile_modes] if a.compile else [])
    results = []
    for (compiled, mode), batch, case in itertools.product(runs, batches, cases):
        try:
            r = run_case(case, compiled, a, device, batch, mode)
        except Exception as exc:  # one failing case (OOM, compiler) must not lose the others
            r = {"case": case, "compiled": compiled, "compile_mode": mode if compiled else None, "batch": batch,
                 "error": f"{exc.__class__.__name__}: {str(exc)[:300]}"}
        results.append(r)
        print(json.dumps(r), flush=True)
        gc.collect()
        if device.type == "cuda":
            torch.cuda.empty_cache()
        if compiled:
            torch._dynamo.reset()
    report = {
        "card": torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu",
        "gpus": torch.cuda.device_count() if device.type == "cuda" else 0,
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "versions": stack_versions(),
        "config": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(a).items()},
        "results": results,
    }
    print(f"\n{'case':16} {'compiled':16} {'batch':>7} {'samples/s':>12} {'ms/step':>9} {'TFLOP/s':>8} {'peak GiB':>9}")
    for r in results:
        how = r["compile_mode"] if r["compiled"] else "eager"
        if "error" in r:
            print(f"{r['case']:16} {how:16} {r['batch']:>7} {r['error']}")
        else:
            print(f"{r['case']:16} {how:16} {r['batch']:>7} {r['samples_per_s']:>12,.0f} {r['ms_per_step']:>9.2f} "
                  f"{r['tflops']:>8.1f} {r.get('peak_memory_gib', 0):>9.2f}")
    if a.out:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

#!/usr/bin/env python
"""Issue 5's encoder results, measured end to end: docs/results/encoders.json.

    nice -n 5 python tools/encoder_report.py                       # ~30 min on the 2-core CPU (one core used)
    python tools/encoder_report.py --out /tmp/enc --json /tmp/enc.json --iterations 50   # a quick look
    nice -n 5 python tools/encoder_report.py --normalize unit --v-seeds 1 --library runs/enc/library \
        --pairs runs/enc/pairs --out runs/enc_unit    # every encoder on unit-sphere clouds (~9 min)

--normalize unit trains and evaluates every encoder (S and both V) on clouds centred and scaled to a farthest
point at 1 (``EncoderConfig.normalize``); Chamfer is then in unit-sphere units, not m^2. Pairs files hold raw
clouds (normalised at load), so those of a centre run are reused as they are (--pairs DIR). A run with
--normalize other than centre writes its report under the top-level key ``normalize_<mode>`` of --json
(the rest of the file kept; --json-key overrides); centre writes the whole file, as before.

Stages (each timed; each resumes: the library and poses skip finished objects, training resumes from its
checkpoint, a pairs file already written is reused unless --fresh):

1. library   ``ugt assets build --preset default`` (276 objects: 198 train / 36 test_seen_category /
             42 test_unseen_category) into OUT/library (resumes); or --library DIR, used as it is.
2. poses     settled poses for every object: --train-poses rollout poses (V-Encoder training pairs) and
             --eval-poses eval poses (evaluation pairs), plus one teacher-training pose (unused here).
3. s_encoder the S-Encoder on the train split's canonical clouds (centred, randomly rotated).
4. pairs     ``ugt encoder pairs --split``: train objects x rollout poses (V training), and train /
             test_seen_category / test_unseen_category objects x eval poses (evaluation: training objects in
             poses the V-Encoder never saw, and the two held-out splits). Each pose: reset, --random-steps
             steps of random actions with a downward palm push drawn in [0, --descend] (the hand comes down
             over the object by different amounts), one render of the five cameras.
5. v_encoder the V-Encoder on the train pairs twice, same seed / batches / iterations: distill_weight 0.1
             (the paper) and 0.0 (the ablation); both log the raw ||z_V - z_S||. --v-seeds 2 (default)
             repeats the pair with the next seed, for the spread between training seeds.
6. eval      S-Encoder: Chamfer per split on library clouds (random rotations), and on the pairs' posed
             complete clouds and partial clouds (how an S-Encoder does on partial input). V-Encoders:
             Chamfer(partial, recon), Chamfer(complete, recon) and ||z_V - z_S|| per split, plus the fit on
             their own training pairs; the ablation side by side with a paired per-object comparison.

Everything runs on the CPU at CPU scale (256-point clouds, batch 32, ~1.2K iterations; the paper: 1,024
points, batch 100, 800K iterations on an A100): the numbers compare the two V-Encoders with each other and
the splits with each other, not with the paper.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

from provenance import cpu_model, git_commit  # tools/provenance.py (the script's folder is on sys.path)

import numpy as np
from ugt import stack_versions

ROOT = Path(__file__).resolve().parents[1]
SPLITS = ("train", "test_seen_category", "test_unseen_category")
METRICS = ("chamfer_partial", "chamfer_complete", "feature_distance")


def paired(a: dict[str, float], b: dict[str, float]) -> dict[str, float | int] | None:
    """Per-object paired comparison of two per-object metric dicts (a - b): mean, standard error, how many
    objects a is lower on, and the relative change of the means."""
    keys = sorted(set(a) & set(b))
    if not keys:
        return None
    d = np.array([a[k] - b[k] for k in keys], np.float64)
    ma, mb = float(np.mean([a[k] for k in keys])), float(np.mean([b[k] for k in keys]))
    sem = float(d.std(ddof=1) / math.sqrt(len(d))) if len(d) > 1 else None
    return {"objects": len(keys), "mean_diff": float(d.mean()), "sem_diff": sem,
            "a_lower_on": int((d < 0).sum()), "relative": (ma - mb) / mb if mb else None}


def _summary(m: dict) -> dict:
    return {k: m[k] for k in ("mean", "median", "max", "pairs_mean")}


def _fmt(x) -> str:
    return "n/a" if x is None else f"{x:.3e}"


def table(report: dict) -> str:
    """Markdown tables of the Chamfer results and the ablation."""
    ch = report["chamfer"]
    lines = ["| encoder | input / target | " + " | ".join(SPLITS) + " |", "|---|---|" + "---|" * len(SPLITS)]

    def row(name, what, vals):
        lines.append(f"| {name} | {what} | " + " | ".join(_fmt(vals.get(s)) for s in SPLITS) + " |")

    row("S-Encoder", "canonical cloud, random rotations", {s: (ch["s_encoder"]["library"].get(s) or {}).get("mean")
                                                           for s in SPLITS})
    for key, label in (("complete", "posed complete cloud"), ("partial", "partial cloud -> partial")):
        row("S-Encoder", label, {s: v["chamfer_partial" if key == "partial" else "chamfer_complete"]["mean"]
                                 for s, v in ch["s_encoder"][f"pairs_{key}_input"].items()})
    for name in ("v_encoder_distill", "v_encoder_no_distill"):
        w = report.get("distill_weight", 0.1)
        label = f"V-Encoder (distill {w:g})" if name == "v_encoder_distill" else "V-Encoder (no distill)"
        row(label, "partial -> partial", {s: v["chamfer_partial"]["mean"] for s, v in ch[name].items()})
        row(label, "partial -> complete", {s: v["chamfer_complete"]["mean"] for s, v in ch[name].items()})
        row(label, "feature distance to S (raw)", {s: v["feature_distance"]["mean"] for s, v in ch[name].items()})
    out = "\n".join(lines)
    ab = ["", f"| split | metric | distill {report.get('distill_weight', 0.1):g} | no distill | paired diff (± s.e.) | distill lower on | "
              "diff of the means, each seed |", "|---|---|---|---|---|---|---|"]
    for s, per in report["ablation"].items():
        for m, v in per.items():
            if v is None:
                continue
            sem = "" if v["paired"]["sem_diff"] is None else f" ± {v['paired']['sem_diff']:.2e}"
            seeds = ", ".join(f"{a - b:+.2e}" for a, b in zip(v["per_seed"]["distill"], v["per_seed"]["no_distill"]))
            ab.append(f"| {s} | {m} | {_fmt(v['distill'])} | {_fmt(v['no_distill'])} | "
                      f"{v['paired']['mean_diff']:+.2e}{sem} | {v['paired']['a_lower_on']}/{v['paired']['objects']} | "
                      f"{seeds} |")
    return out + "\n" + "\n".join(ab)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "enc", help="work folder (default runs/enc)")
    ap.add_argument("--json", type=Path, default=ROOT / "docs" / "results" / "encoders.json", help="result file")
    ap.add_argument("--library", type=Path, default=None,
                    help="an existing library, used as it is (default: build OUT/library from --library-preset)")
    ap.add_argument("--library-preset", default="default", help="library preset to build (default: default)")
    ap.add_argument("--limit", type=int, default=None, help="build only the first N objects (quick looks, tests)")
    ap.add_argument("--workers", type=int, default=1, help="library build processes (default 1)")
    ap.add_argument("--train-poses", type=int, default=6, help="rollout poses per train object for V training")
    ap.add_argument("--eval-poses", type=int, default=3, help="eval poses per object for evaluation pairs")
    ap.add_argument("--settle-seconds", type=float, default=0.5, help="pose settling time (default 0.5 s)")
    ap.add_argument("--pose-worlds", type=int, default=256, help="worlds per pose-settling batch")
    ap.add_argument("--random-steps", type=int, default=6, help="random-action steps after each reset")
    ap.add_argument("--descend", type=float, default=0.5, help="largest downward palm action (default 0.5)")
    ap.add_argument("--resolution", type=int, default=256, help="camera pixels per side (default 256, the reference's)")
    ap.add_argument("--worlds", type=int, default=128, help="worlds per pairs env")
    ap.add_argument("--points", type=int, default=256, help="points per cloud, input and reconstruction (paper 1024)")
    ap.add_argument("--iterations", type=int, default=1200, help="training iterations per encoder (paper 800K)")
    ap.add_argument("--batch", type=int, default=32, help="batch size (paper 100)")
    ap.add_argument("--lr", type=float, default=5e-4, help="Adam learning rate (paper 5e-4)")
    ap.add_argument("--rotations", type=int, default=8, help="S-Encoder eval: random rotations per object")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--v-seeds", type=int, default=2,
                    help="train both V-Encoders with this many seeds (seed, seed+1, ...) for the seed spread")
    ap.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1: one core)")
    ap.add_argument("--distill-weight", type=float, default=0.1,
                    help="the V-Encoder's distillation weight against 0 (default the paper's 0.1)")
    ap.add_argument("--fresh", action="store_true", help="re-make pairs files that exist")
    ap.add_argument("--normalize", choices=("centre", "unit"), default="centre",
                    help="encoder input normalisation for every encoder: centre (default, clouds in metres) or "
                         "unit (centred and scaled to the unit sphere)")
    ap.add_argument("--pairs", type=Path, default=None,
                    help="pairs folder (default OUT/pairs); files there are reused (raw clouds: any --normalize)")
    ap.add_argument("--json-key", default=None,
                    help="write the report under this top-level key of --json, keeping the rest of the file "
                         "(default: none for --normalize centre, normalize_<mode> otherwise)")
    args = ap.parse_args(argv)

    import torch

    torch.set_num_threads(args.threads)
    from ugt.cli import _quiet_warp

    _quiet_warp()
    from ugt.assets.library import load_library
    from ugt.encoders.pairs import pairs_from_env, read_pairs_meta, save_pairs
    from ugt.encoders.train import EncoderConfig, evaluate, evaluate_pairs, read_log, train
    from ugt.sim.cameras import CameraConfig
    from ugt.sim.poses import PosesConfig, generate_poses

    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    lib_dir = args.library or out / "library"
    seconds: dict[str, float] = {}
    t_all = time.perf_counter()

    def stage(name):
        class _T:
            def __enter__(self):
                self.t = time.perf_counter()
                print(f"== {name}", flush=True)

            def __exit__(self, *exc):
                seconds[name] = round(time.perf_counter() - self.t, 1)
                if exc[0] is None:
                    print(f"   {name}: {seconds[name]:.1f} s", flush=True)
        return _T()

    # 1. library ------------------------------------------------------------------------------------
    with stage("library"):
        if args.library is not None:
            print(f"   using {lib_dir} as it is (no build)")
        else:
            from ugt.assets.config import load_library_config
            from ugt.assets.library import build_library

            res = build_library(load_library_config(args.library_preset, None), lib_dir,
                                preset=args.library_preset, workers=args.workers, limit=args.limit)
            print("  ", res.summary())
    lib = load_library(lib_dir)
    ids = {s: lib.ids(split=s) for s in SPLITS}

    # 2. poses --------------------------------------------------------------------------------------
    with stage("poses"):
        pcfg = PosesConfig(train=1, rollout=args.train_poses, eval=args.eval_poses, worlds=args.pose_worlds,
                           settle_seconds=args.settle_seconds, device="cpu", seed=args.seed)
        # ~1.5x the needed worlds per object, so that one drop round usually settles every object
        batch = max(1, args.pose_worlds // max(1, math.ceil(1.5 * pcfg.count)))
        manifest = generate_poses(lib_dir, pcfg, batch_objects=batch)
    posed = set(manifest["objects"])
    pose_failed = manifest.get("failed", {})
    use_ids = {s: [i for i in v if i in posed] for s, v in ids.items()}

    # 3. S-Encoder ----------------------------------------------------------------------------------
    enc = dict(batch_size=args.batch, lr=args.lr, iterations=args.iterations, points=args.points,
               checkpoint_every=max(1, args.iterations // 4), log_every=max(1, min(50, args.iterations // 10)),
               eval_rotations=args.rotations, seed=args.seed, normalize=args.normalize, device="cpu")
    s_dir = out / "s_encoder"
    with stage("s_encoder"):
        s_sum = train("s", s_dir, EncoderConfig(**enc), library=lib_dir, progress=True)

    # 4. pairs --------------------------------------------------------------------------------------
    cams = CameraConfig(resolution=args.resolution, num_points=args.points)
    jobs = {"train_fit": ("train", "rollout", args.train_poses)}
    jobs.update({f"eval_{s}": (s, "eval", args.eval_poses) for s in SPLITS})
    pair_files: dict[str, Path] = {}
    pair_meta: dict[str, dict] = {}
    reused: list[str] = []
    for name, (split, use, n) in jobs.items():
        f = (args.pairs or out / "pairs") / f"{name}.npz"
        if not use_ids[split]:
            print(f"   pairs {name}: no objects with poses in {split}; skipped")
            continue
        with stage(f"pairs_{name}"):
            if f.is_file() and not args.fresh:
                print(f"   {f} exists; reused (--fresh re-makes it)")
                m = read_pairs_meta(f)
                want = {"split": split, "pose_use": use, "poses_per_object": n, "random_steps": args.random_steps,
                        "descend": args.descend, "seed": args.seed}
                bad = {k: (m.get(k), v) for k, v in want.items() if m.get(k) != v}
                cam = m.get("cameras") or {}
                if cam.get("resolution") != args.resolution or cam.get("num_points") != args.points:
                    bad["cameras"] = ((cam.get("resolution"), cam.get("num_points")), (args.resolution, args.points))
                if bad:
                    raise SystemExit(f"{f} was made with other settings (file, asked): {bad}; --fresh re-makes it")
                reused.append(name)
            else:
                p = pairs_from_env(lib_dir, split, n, objects=use_ids[split], pose_use=use,
                                   random_steps=args.random_steps, descend=args.descend, worlds=args.worlds,
                                   cameras=cams, complete_points=args.points, seed=args.seed, device="cpu")
                save_pairs(p, f)
        pair_files[name] = f
        pair_meta[name] = read_pairs_meta(f)
    if "train_fit" not in pair_files:
        raise SystemExit("no train pairs: the library has no train objects with settled poses")

    # 5. V-Encoders ---------------------------------------------------------------------------------
    # The primary pair (seed --seed) fills chamfer/ablation; --v-seeds > 1 trains both again with the next
    # seeds (other init and batches) to show how far the ablation moves between seeds.
    seeds = [args.seed + k for k in range(args.v_seeds)]
    v_sum, v_dirs = {}, {}
    for sd in seeds:
        for kind, w in (("v_encoder_distill", args.distill_weight), ("v_encoder_no_distill", 0.0)):
            # the paper's 0.1 keeps the folder names of earlier runs; another weight gets its own folders
            folder = kind if kind != "v_encoder_distill" or w == 0.1 else f"{kind}_w{w:g}"
            name = folder if sd == args.seed else f"{folder}_seed{sd}"
            v_dirs[name] = (kind, sd, out / name)
            with stage(name):
                v_sum[name] = train("v", out / name, EncoderConfig(**{**enc, "seed": sd}, distill_weight=w),
                                    pairs=pair_files["train_fit"], s_checkpoint=s_dir, progress=True)

    # 6. eval ---------------------------------------------------------------------------------------
    ev_dir = out / "eval"
    chamfer: dict = {"s_encoder": {}, "v_encoder_distill": {}, "v_encoder_no_distill": {}}
    per_object: dict = {}
    by_seed: dict = {}  # (kind, split, metric) -> [mean per seed]
    with stage("eval"):
        s_lib = evaluate(s_dir, lib_dir, out=ev_dir / "s_library.json", rotations=args.rotations, seed=args.seed,
                         device="cpu")
        chamfer["s_encoder"]["library"] = {s: ({k: v[k] for k in ("objects", "mean", "median", "max")}
                                               if v["objects"] else None) for s, v in s_lib["splits"].items()}
        for inp in ("complete", "partial"):
            chamfer["s_encoder"][f"pairs_{inp}_input"] = {}
        fit = {}
        for split in SPLITS:
            key = f"eval_{split}"
            if key not in pair_files:
                continue
            for inp in ("complete", "partial"):
                r = evaluate_pairs(s_dir, pair_files[key], out=ev_dir / f"s_{inp}_{split}.json", input=inp, device="cpu")
                chamfer["s_encoder"][f"pairs_{inp}_input"][split] = {m: _summary(v) for m, v in r["metrics"].items()}
            for name, (kind, sd, d) in v_dirs.items():
                r = evaluate_pairs(d, pair_files[key], s_checkpoint=s_dir, out=ev_dir / f"{name}_{split}.json",
                                   device="cpu")
                per_object[(kind, sd, split)] = {m: v["per_object"] for m, v in r["metrics"].items()}
                for m in METRICS:
                    by_seed.setdefault((kind, split, m), []).append(r["metrics"][m]["mean"])
                if sd == args.seed:
                    chamfer[kind][split] = {m: _summary(v) for m, v in r["metrics"].items()}
                    chamfer[kind][split]["objects"] = r["objects"]
                    chamfer[kind][split]["pairs"] = r["pairs_count"]
        for name, (kind, sd, d) in v_dirs.items():
            if sd != args.seed:
                continue
            r = evaluate_pairs(d, pair_files["train_fit"], s_checkpoint=s_dir, out=ev_dir / f"{name}_train_fit.json",
                               device="cpu")
            fit[name] = {m: _summary(v) for m, v in r["metrics"].items()}
    ablation = {}
    for split in SPLITS:
        if ("v_encoder_distill", args.seed, split) not in per_object:
            continue
        ablation[split] = {}
        for m in METRICS:
            pa = [paired(per_object[("v_encoder_distill", sd, split)][m],
                         per_object[("v_encoder_no_distill", sd, split)][m]) for sd in seeds]
            d_s, n_s = by_seed[("v_encoder_distill", split, m)], by_seed[("v_encoder_no_distill", split, m)]
            ablation[split][m] = {
                "distill": chamfer["v_encoder_distill"][split][m]["mean"],
                "no_distill": chamfer["v_encoder_no_distill"][split][m]["mean"],
                "paired": pa[0],
                "seeds": seeds,
                "per_seed": {"distill": d_s, "no_distill": n_s},
                "seed_spread": {"distill": max(d_s) - min(d_s), "no_distill": max(n_s) - min(n_s)},
                "paired_mean_diff_per_seed": [p["mean_diff"] for p in pa],
                "distill_lower_on_per_seed": [p["a_lower_on"] for p in pa]}
    loss_share = {}
    for name, (kind, sd, d) in v_dirs.items():
        rows = read_log(d)
        if rows and rows[-1]["loss"]:
            loss_share[name] = {"cd": rows[-1]["cd"], "distill_weighted": rows[-1]["distill"],
                                "feat_dist": rows[-1]["feat_dist"],
                                "distill_share_of_loss": rows[-1]["distill"] / rows[-1]["loss"]}

    total = round(time.perf_counter() - t_all, 1)

    def train_info(sm):
        return {"iterations": sm["iterations"], "resumed_from": sm["resumed_from"], "final_loss": sm["final_loss"],
                "samples_per_s": sm["samples_per_s"], "elapsed_s": round(sm["elapsed_s"], 1)}

    units = "m^2: clouds centred, not scaled" if args.normalize == "centre" else \
        "unit-sphere units^2: each cloud centred and scaled to a farthest point at 1; not comparable with m^2"
    loss_terms = {k: {"chamfer_term": v["cd"], f"distill_term_{args.distill_weight:g}x": v["distill_weighted"],
                      "distill_over_chamfer": (v["distill_weighted"] / v["cd"]) if v["cd"] else None}
                  for k, v in loss_share.items()}
    report = {
        "what": "issue 5: reconstruction Chamfer of the S-Encoder and V-Encoder on training and held-out objects, "
                f"and the V-Encoder's distillation ablation (weight {args.distill_weight:g} vs 0), measured by "
                "tools/encoder_report.py",
        "distill_weight": args.distill_weight,
        "scale": (f"CPU scale, not the paper's: {args.points}-point clouds, batch {args.batch}, {args.iterations} "
                  f"iterations per encoder (the paper: 1,024 points, batch 100, 800K iterations, lr 5e-4 on an "
                  f"A100). The numbers compare the encoders, the splits and the ablation with each other only."),
        "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "versions": stack_versions(),
        "card": f"cpu: {cpu_model()}, {os.cpu_count()} cores",
        "threads": args.threads,
        "commit": git_commit(),
        "command": "python tools/encoder_report.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "chamfer_definition": s_sum["chamfer"] + f" ({units})",
        "normalize": args.normalize,
        "library": {"preset": args.library_preset, "path": str(lib_dir), "limit": args.limit,
                    "objects": {s: len(v) for s, v in ids.items()},
                    "with_poses": {s: len(v) for s, v in use_ids.items()},
                    "categories": {s: lib.categories(s) for s in SPLITS},
                    "object_ids": use_ids},
        "poses": {"train": pcfg.train, "rollout": pcfg.rollout, "eval": pcfg.eval,
                  "settle_seconds": pcfg.settle_seconds, "failed": pose_failed,
                  "use": "V training pairs: rollout poses of train objects; evaluation pairs: eval poses "
                         "(train objects too: training objects in poses their pairs never had)"},
        "pairs": {k: {x: m.get(x) for x in ("split", "pose_use", "objects", "poses_per_object", "pairs", "dropped",
                                             "partial_count", "random_steps", "descend", "seconds", "render_seconds")}
                  for k, m in pair_meta.items()},
        "cameras": {"resolution": args.resolution, "views": len(cams.eyes), "points": args.points,
                    "note": "partial_count = object pixels kept after the crop; clouds with fewer pixels than "
                            "points repeat them cyclically (the sensor's rule)"},
        "training": {"batch": args.batch, "lr": args.lr, "iterations": args.iterations, "points": args.points,
                     "feature_dim": 128, "seed": args.seed, "normalize": args.normalize, "device": "cpu",
                     "v_loss": "1.0 * Chamfer(partial, recon) + w * ||z_V - z_S||, z_S = frozen S-Encoder on the "
                               "complete cloud prepared alike (normalize); w = 0.1 (distill) or 0 (no distill), same seed "
                               "and batches"},
        "seconds": {**seconds, "total": total},
        "seconds_note": "wall seconds of this run per stage; a stage that found its work done (library built, "
                        "poses settled, a checkpoint finished: train.*.resumed_from, pairs reused: "
                        f"{reused or 'none'}) shows only what was left",
        "train": {"s_encoder": train_info(s_sum), **{k: train_info(v) for k, v in v_sum.items()}},
        "samples_per_s": {"s_encoder": s_sum["samples_per_s"], **{k: v["samples_per_s"] for k, v in v_sum.items()}},
        "chamfer": chamfer,
        "v_train_fit": fit,
        "ablation": ablation,
        "v_final_log_row": loss_share,
        "loss_terms_end_of_training": loss_terms,
        "metrics": {
            "s_encoder.library": "Chamfer(canonical cloud centred + randomly rotated, reconstruction), mean over "
                                 f"{args.rotations} rotations per object, then over the split's objects",
            "chamfer_partial": "Chamfer(centred partial cloud, reconstruction): the V-Encoder's training objective",
            "chamfer_complete": "Chamfer(complete posed cloud, reconstruction) in the input cloud's frame (moved "
                                "by the input's centroid, not re-centred)",
            "partial_vs_complete": "Chamfer(partial, complete) in the partial's frame: the data's own gap",
            "feature_distance": "mean ||z - z_S||_2 to the S-Encoder's feature of the centred complete cloud (raw)",
            "paired": "per object distill minus no distill (seed --seed): mean, standard error over objects, "
                      "objects where distill is lower; per_seed / seed_spread / *_per_seed: the same for each "
                      "V-Encoder training seed (the S-Encoder and the pairs are shared)",
            "v_final_log_row": "last log window of each V run: Chamfer, weighted distill term and its share of "
                               "the loss" + (" (Chamfer is in m^2, so 0.1 ||z_V - z_S|| dominates the loss)"
                                             if args.normalize == "centre" else ""),
            "loss_terms_end_of_training": "from v_final_log_row: the Chamfer term, the weighted distill term "
                                          "0.1 ||z_V - z_S|| and their ratio, last log window of each V run",
        },
    }
    report["table"] = table(report)
    from ugt.io import atomic_write_json

    args.json.parent.mkdir(parents=True, exist_ok=True)
    key = args.json_key or (None if args.normalize == "centre" else f"normalize_{args.normalize}")
    if key is None:  # the whole file; sections of other --normalize runs are kept
        import json

        old = json.loads(args.json.read_text()) if args.json.is_file() else {}
        kept = ("normalize_", "distill_weight_", "gpu_training")  # other runs' sections, the GPU training figure
        atomic_write_json(args.json, {**report, **{k: v for k, v in old.items() if k.startswith(kept)}})
    else:
        import json

        doc = json.loads(args.json.read_text()) if args.json.is_file() else {}
        doc[key] = report
        atomic_write_json(args.json, doc)
    print(report["table"])
    print(f"encoder report: {total:.0f} s -> {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

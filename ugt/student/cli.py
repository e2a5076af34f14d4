"""``ugt distill``: train the student offline on stored teacher trajectories (see ugt.student.distill)."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("distill", help="train the UniGraspTransformer student on stored teacher trajectories",
                       description="Reads the trajectory store(s), computes the object feature of each step's "
                                   "posed cloud with the S-Encoder on the device, and trains the student "
                                   "(student: section) into --out. Multi-GPU: torchrun --nproc-per-node N "
                                   "$(which ugt) distill ...")
    p.add_argument("--store", type=Path, action="append", required=True,
                   help="trajectory store folder (repeat for several)")
    p.add_argument("--library", type=Path, required=True, help="the object library the trajectories came from")
    p.add_argument("--s-encoder", type=Path, default=None, help="S-Encoder checkpoint (file or run folder)")
    p.add_argument("--v-encoder", type=Path, default=None, help="--setting vision: V-Encoder checkpoint")
    p.add_argument("--setting", choices=["state", "vision"], default=None, help="default: the distill: section's")
    p.add_argument("--out", type=Path, required=True, help="run folder (checkpoint.pt, log.csv, train.json, distill.json)")
    p.add_argument("--preset", default="paper", help="smoke | demo | paper | a YAML file (default paper)")
    p.add_argument("--resume", action="store_true", help="continue the checkpoint in --out")
    p.add_argument("--init", type=Path, default=None, metavar="CKPT",
                   help="start from this student's weights (checkpoint.pt or run folder, same architecture) instead "
                        "of random ones: a further round, e.g. on a DAgger store (`ugt rollout --policy`) beside the first")
    length = p.add_mutually_exclusive_group()
    length.add_argument("--steps", type=int, default=None, help="override student.steps (and student.epochs, if set)")
    length.add_argument("--epochs", type=float, default=None,
                        help="override student.epochs, passes over the stored steps (and student.steps, if set)")
    p.add_argument("--blocks", type=int, default=None, help="override student.blocks (K; 0 = the MLP-only baseline)")
    p.add_argument("--seed", type=int, default=None,
                   help="override student.seed (initial weights, dropout) and distill.seed (data order): another "
                        "training run of the same student on the same data")
    p.add_argument("--device", default=None, help="override student.device (auto | cpu | cuda[:N])")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_distill)
    __import__("ugt.student.dagger", fromlist=["register"]).register(sub)  # `ugt dagger` (baseline)


def student_config(preset: str, steps: int | None = None, epochs: float | None = None, **over):
    """The preset's ``student`` section with the command line's overrides (None: the preset's). ``steps`` and
    ``epochs`` each replace the other where the preset sets it: the run's length is the command line's."""
    from ugt.config import load_section, validate
    from ugt.student.train import StudentConfig

    over = {k: v for k, v in over.items() if v is not None}
    if steps is not None:
        over |= {"steps": steps, "epochs": None}
    scfg = load_section(preset, "student", StudentConfig, over)
    if epochs is not None:  # drop the preset's steps (the config refuses both), then validate again
        body = {**scfg.model_dump(exclude_unset=True, exclude={"steps"}), "epochs": epochs}
        scfg = validate(StudentConfig, body, f"{preset} [student] with the command line's epochs={epochs}")
    return scfg


def _distill(args) -> int:
    from ugt.config import load_section
    from ugt.student.distill import DistillConfig, distill

    scfg = student_config(args.preset, steps=args.steps, epochs=args.epochs, blocks=args.blocks,
                          device=args.device, seed=args.seed)
    dcfg = load_section(args.preset, "distill", DistillConfig, {"seed": args.seed} if args.seed is not None else None)
    s = distill(args.store, args.library, args.s_encoder, args.out, scfg, dcfg, v_encoder=args.v_encoder,
                resume=args.resume, progress=not args.no_progress, setting=args.setting, init=args.init)
    how = f", resumed at {s['resumed_from']}" if s["resumed_from"] else ""
    print(f"distill ({s['setting']}): {s['step']} steps{how} on {s['device']}, {s['objects']} objects, "
          f"{s['epochs']} epochs of {s['store_steps']} stored steps{' (resident)' if s.get('resident') else ''}, loss {'n/a' if s['loss'] != s['loss'] else format(s['loss'], '.4g')}; {args.out / 'checkpoint.pt'}")
    return 0

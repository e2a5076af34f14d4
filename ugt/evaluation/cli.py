"""``ugt eval``: success per split of a student (or the teachers), diversity, and the report."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("eval", help="evaluate a policy per split on the eval poses -> eval.json, report, diversity",
                       description="Many objects per env (each repeated over worlds), the policy's deterministic "
                                   "action, success = sticky flag at the time-out; score = mean over objects. "
                                   "Writes eval.json, diversity.json/.png, curves.npz, report.md/.json/.png.")
    p.add_argument("--library", type=Path, required=True, help="object library with eval poses (`ugt poses`)")
    p.add_argument("--policy", required=True, help="student:CKPT (file or run folder; state or vision setting) | "
                                                   "dagger:DIR | teachers:DIR")
    p.add_argument("--s-encoder", type=Path, default=None,
                   help="S-Encoder checkpoint (default: the one recorded in the student's distill.json)")
    p.add_argument("--v-encoder", type=Path, default=None,
                   help="vision-setting student: V-Encoder checkpoint (default: the one in its distill.json); "
                        "the env then renders the cameras its stores were rendered with")
    p.add_argument("--teachers", type=Path, default=None,
                   help="teachers folder with `ugt teach eval`'s eval.json (or the eval.json of `ugt eval --policy "
                        "teachers:DIR`): the report sets the student beside them on the train objects (success, "
                        "held, steps at the goal)")
    p.add_argument("--splits", default="train,test_seen_category,test_unseen_category",
                   help="comma-separated splits (default all three)")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--preset", default="paper", help="smoke | demo | paper | a YAML file (default paper)")
    p.add_argument("--objects", nargs="+", default=None, metavar="ID", help="only these objects (each in its split)")
    p.add_argument("--episodes", type=int, default=None, help="override eval.episodes_per_object")
    p.add_argument("--device", default=None, help="override eval.device (auto | cpu | cuda[:N])")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_eval)


def _eval(args) -> int:
    from ugt.config import load_section
    from ugt.evaluation.evaluate import EvalConfig, run_eval

    over = {k: v for k, v in (("episodes_per_object", args.episodes), ("device", args.device)) if v is not None}
    cfg = load_section(args.preset, "eval", EvalConfig, over)
    splits = [s.strip() for s in args.splits.split(",") if s.strip()]
    r = run_eval(args.library, args.policy, args.out, args.preset, splits, args.s_encoder, cfg,
                 progress=not args.no_progress, objects=args.objects, v_encoder=args.v_encoder,
                 teachers=args.teachers)
    parts = []
    for name, v in r["splits"].items():
        rate = "n/a" if v["success"] is None else f"{100 * v['success']:.1f}%"
        parts.append(f"{name} {rate} ({v['objects']} objects)")
    tag = " (vision)" if r["policy"].get("setting") == "vision" else ""
    print(f"eval{tag}: {'; '.join(parts)}; {r['sizes']['episodes']} episodes in {r['timing']['wall_s']:.0f} s on "
          f"{r['device']['type']}; {args.out / 'eval.json'}, {args.out / 'report.md'}")
    from ugt.evaluation.teachers import summary_line

    line = summary_line(r.get("against_teachers"))
    if line:
        print(f"eval{tag}: {line}")
    return 0

"""The evaluation report: our per-split success beside the paper's (Markdown, JSON, PNG).

Paper numbers are reference.md's "Headline results" (success %, seen / unseen object of a seen category /
unseen category; 3,200 train objects, 1K eval poses each). Our sizes are stated next to ours, because a
number from a few objects and episodes is not comparable to the paper's.
"""

from __future__ import annotations

import json
from pathlib import Path

from ugt import UgtError
from ugt.evaluation.evaluate import SPLIT_NAMES, write_json
from ugt.evaluation.teachers import markdown_section
from ugt.io import atomic_save_figure, atomic_write_text, read_json, require_keys

SPLIT_TITLES = {"train": "seen objects (train)", "test_seen_category": "unseen objects, seen category",
                "test_unseen_category": "unseen category"}
# method -> setting -> (train, test_seen_category, test_unseen_category), success %
PAPER = {
    "PPO": {"state": (24.3, 20.9, 17.2), "vision": (20.6, 17.2, 15.0)},
    "DAPG": {"state": (20.8, 15.3, 11.1), "vision": (17.9, 15.2, 13.9)},
    "ILAD": {"state": (31.9, 26.4, 23.1), "vision": (27.6, 23.2, 20.0)},
    "GSL": {"state": (57.3, 54.1, 50.9), "vision": (54.1, 50.2, 44.8)},
    "UniDexGrasp": {"state": (79.4, 74.3, 70.8), "vision": (73.7, 68.6, 65.1)},
    "UniDexGrasp++": {"state": (87.9, 84.3, 83.1), "vision": (85.4, 79.6, 76.7)},
    "UniGraspTransformer": {"state": (91.2, 89.2, 88.3), "vision": (88.9, 87.3, 86.8)},
}
PAPER_SIZES = "3,200 train objects (141 seen-category / 100 unseen-category test), 1,000 eval poses each, T = 200"
SMOKE_WARNING = "WARNING: smoke preset: a handful of objects and episodes on the CPU; these numbers mean nothing."


def _pct(x) -> str:
    return "n/a" if x is None else f"{100 * x:.1f}"


def report_dict(result: dict, setting: str = "state") -> dict:
    splits = result["splits"]
    ours = {s: (None if s not in splits or splits[s]["success"] is None else round(100 * splits[s]["success"], 2))
            for s in SPLIT_NAMES}
    # the stricter figure beside it: the object still at the goal after the last step (not only passed through it)
    held = {s: (None if s not in splits or splits[s].get("held") is None else round(100 * splits[s]["held"], 2))
            for s in SPLIT_NAMES}
    preset = str(result.get("config", {}).get("preset", ""))
    warnings = [SMOKE_WARNING] if preset == "smoke" or preset.endswith("smoke.yaml") else []
    env = result.get("config", {}).get("env", {})
    goal, radius = env.get("goal"), env.get("reward", {}).get("success_threshold")
    if goal is not None and (list(goal) != [0.0, 0.0, 0.9] or radius != 0.05):
        warnings.append(f"task differs from the paper's: goal {list(goal)} (paper (0, 0, 0.9)), success radius "
                        f"{radius} m (paper 0.05 m)")
    for s in SPLIT_NAMES:
        if s not in splits:
            warnings.append(f"split {s} was not evaluated")
        elif splits[s].get("note"):
            warnings.append(f"split {s}: {splits[s]['note']}")
    warnings += result.get("diversity", {}).get("notes", [])
    if result.get("env_vs_trajectories"):
        warnings.append("the env differs from the one the student's trajectories were recorded in: "
                        + "; ".join(result["env_vs_trajectories"]))
    vs = result.get("against_teachers") or {}
    if vs.get("other_checkpoint"):
        warnings.append("the teacher evaluation is of other checkpoints than the student's trajectories came from, for "
                        + ", ".join(vs["other_checkpoint"]))
    if vs.get("without_teacher_eval"):
        warnings.append("no teacher evaluation for the train objects " + ", ".join(vs["without_teacher_eval"]))
    return {"setting": setting, "ours": ours, "ours_held": held, "paper": {m: dict(zip(SPLIT_NAMES, v[setting])) for m, v in PAPER.items()},
            "paper_sizes": PAPER_SIZES, "sizes": result["sizes"], "device": result["device"],
            "timing": result["timing"], "policy": result.get("policy", {}), "preset": preset,
            "diversity_range_mean": result.get("diversity", {}).get("range_mean"), "warnings": warnings,
            "against_teachers": {k: vs[k] for k in ("objects", "means")} if vs else None}


def markdown(rep: dict, result: dict) -> str:
    z, d, t = rep["sizes"], rep["device"], rep["timing"]
    lines = [f"# Evaluation: {rep['policy'].get('kind', 'policy')} ({rep['setting']} setting)", ""]
    lines += [f"> {w}" for w in rep["warnings"]] + ([""] if rep["warnings"] else [])
    head = "| method | " + " | ".join(SPLIT_TITLES[s] for s in SPLIT_NAMES) + " |"
    lines += ["Success rate, %: mean over objects of the per-object success rate.", "", head,
              "|---|" + "---|" * len(SPLIT_NAMES)]
    lines.append("| **ours** | " + " | ".join("n/a" if rep["ours"][s] is None else f"**{rep['ours'][s]:.1f}**"
                                             for s in SPLIT_NAMES) + " |")
    if any(v is not None for v in rep.get("ours_held", {}).values()):
        lines.append("| ours, still at the goal at the end | " + " | ".join(
            "n/a" if rep["ours_held"][s] is None else f"{rep['ours_held'][s]:.1f}" for s in SPLIT_NAMES) + " |")
    for m, row in rep["paper"].items():
        lines.append(f"| {m} (paper) | " + " | ".join(f"{row[s]:.1f}" for s in SPLIT_NAMES) + " |")
    lines += ["", "## Sizes", "",
              "| | " + " | ".join(SPLIT_NAMES) + " |", "|---|" + "---|" * len(SPLIT_NAMES)]
    sp = result["splits"]
    for key in ("objects", "episodes", "successes", "broken", "left_goal", "mean_steps_at_goal"):
        lines.append(f"| {key} | " + " | ".join(str(sp[s].get(key, "-")) if s in sp else "-" for s in SPLIT_NAMES) + " |")
    dev = f"{d['type']} ({d.get('name') or '?'})"
    lines += ["", f"- ours: {z['objects']} objects, {z['episodes']} episodes ({z['episodes_per_object']} per object, "
              f"T = {z['episode_length']} steps), {z['eval_poses']} eval poses stored, {z['distinct_poses']} distinct "
              f"poses used (episode i on pose i mod poses)",
              f"- paper: {PAPER_SIZES}",
              f"- device: {dev}; wall {t['wall_s']:.1f} s (env build {t['build_s']:.1f} s, rollout {t['rollout_s']:.1f} s, "
              f"{t['env_steps']:,} env-steps, {t['env_steps_per_s'] or 0:,.0f} env-steps/s)",
              f"- policy: {json.dumps({k: v for k, v in rep['policy'].items() if k != 'groups'})}"]
    lines += markdown_section(result.get("against_teachers"))
    r = rep["diversity_range_mean"]
    lines += ["", "## Diversity", "",
              f"Mean over steps of the range across objects of the mean normalised finger angle: "
              f"{'n/a' if r is None else f'{r:.4f}'} (diversity.png, diversity.json).", ""]
    return "\n".join(lines)


def plot_report(rep: dict, path: Path) -> Path | None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        import numpy as np
    except ImportError:
        return None
    rows = {"ours": [rep["ours"][s] for s in SPLIT_NAMES],
            "UniGraspTransformer (paper)": [rep["paper"]["UniGraspTransformer"][s] for s in SPLIT_NAMES],
            "UniDexGrasp++ (paper)": [rep["paper"]["UniDexGrasp++"][s] for s in SPLIT_NAMES]}
    x = np.arange(len(SPLIT_NAMES))
    fig, ax = plt.subplots(figsize=(7, 3.6), dpi=120)
    for i, (name, vals) in enumerate(rows.items()):
        v = [0.0 if a is None else a for a in vals]
        bars = ax.bar(x + (i - 1) * 0.27, v, 0.27, label=name)
        for b, a in zip(bars, vals):
            ax.text(b.get_x() + b.get_width() / 2, b.get_height() + 1, "n/a" if a is None else f"{a:.1f}",
                    ha="center", fontsize=7)
    ax.set_xticks(x, [SPLIT_TITLES[s] for s in SPLIT_NAMES], fontsize=8)
    ax.set_ylabel("success %")
    ax.set_ylim(0, 125)  # head room for the legend row
    ax.legend(fontsize=7, loc="upper center", ncol=3)
    z = rep["sizes"]
    title = f"ours: {z['objects']} objects, {z['episodes']} episodes, {rep['device']['type']}"
    if rep["warnings"] and rep["warnings"][0] == SMOKE_WARNING:
        title += " (smoke: meaningless)"
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    atomic_save_figure(path, fig)
    return path


def write_report(result: dict, out, setting: str = "state") -> dict:
    """report.md, report.json and report.png (the PNG only with matplotlib) in ``out``."""
    out = Path(out)
    rep = report_dict(result, setting)
    png = plot_report(rep, out / "report.png")
    rep["plot"] = str(png) if png else None
    if png is None:
        rep["warnings"].append("matplotlib is not installed: no PNG plots (pip install matplotlib)")
    atomic_write_text(out / "report.md", markdown(rep, result))
    write_json(out / "report.json", rep)
    return rep


def _triple(vals) -> str:
    return " / ".join("n/a" if v is None else f"{v:.1f}" for v in vals)


def combined_markdown(reps: dict[str, dict], sources: dict[str, str]) -> str:
    """One table in the paper's layout (method | state | vision, each cell seen / unseen object of a seen
    category / unseen category) from the per-setting report dicts; a setting not evaluated shows n/a."""
    settings = ("state", "vision")
    lines = ["# Evaluation: state and vision settings", ""]
    warns = [f"{st}: {w}" for st in settings if st in reps for w in reps[st]["warnings"]]
    if any(st in reps and SMOKE_WARNING in reps[st]["warnings"] for st in settings):
        warns = [SMOKE_WARNING] + [w for w in warns if not w.endswith(SMOKE_WARNING)]
    lines += [f"> {w}" for w in warns] + ([""] if warns else [])
    lines += ["Success rate, %: " + " / ".join(SPLIT_TITLES[s] for s in SPLIT_NAMES) + " (mean over objects of "
              "the per-object success rate).", "", "| method | state | vision |", "|---|---|---|"]
    ours = {st: (f"**{_triple([reps[st]['ours'][s] for s in SPLIT_NAMES])}**" if st in reps else "not evaluated")
            for st in settings}
    lines.append(f"| **ours** | {ours['state']} | {ours['vision']} |")
    for m, row in PAPER.items():
        lines.append(f"| {m} (paper) | {_triple(row['state'])} | {_triple(row['vision'])} |")
    lines += ["", "## Sizes", "", "| setting | objects | episodes | episodes per object | T | device | wall s | policy |",
              "|---|---|---|---|---|---|---|---|"]
    for st in settings:
        if st not in reps:
            continue
        r = reps[st]
        z, d = r["sizes"], r["device"]
        lines.append(f"| {st} | {z['objects']} | {z['episodes']} | {z['episodes_per_object']} | "
                     f"{z['episode_length']} | {d['type']} | {r['timing']['wall_s']:.1f} | "
                     f"{r['policy'].get('checkpoint', r['policy'].get('kind', '?'))} |")
    lines += ["", f"- paper: {PAPER_SIZES}"]
    lines += [f"- {st}: per-setting report {sources[st]}" for st in settings if st in sources]
    return "\n".join(lines) + "\n"


def write_combined_report(evals: dict[str, str | Path], out) -> dict:
    """``report.md`` / ``report.json`` in ``out`` with the state and vision rows side by side, from the
    eval.json files of each setting (``{"state": path, "vision": path}``; a missing file is left out).
    The numbers are the eval.json's own; nothing is recomputed."""
    out = Path(out)
    reps, sources = {}, {}
    for st, f in evals.items():
        f = Path(f)
        if not f.is_file():
            continue
        fix = f"re-run `ugt eval` for the {st} setting (it rewrites the file)"
        result = read_json(f, "eval result (eval.json)", fix)
        require_keys(result, ("splits", "sizes", "device", "timing"), f, "eval result", fix)
        got = result.get("policy", {}).get("setting", "state") if isinstance(result.get("policy"), dict) else "state"
        if got != st:
            raise UgtError(f"{f} evaluates a {got}-setting policy, not {st}; pass it as the {got} result")
        reps[st] = report_dict(result, st)
        sources[st] = str(f.parent / "report.md")
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "report.md", combined_markdown(reps, sources))
    rep = {"settings": reps, "sources": sources}
    write_json(out / "report.json", rep)
    return rep


__all__ = ["PAPER", "SPLIT_TITLES", "report_dict", "markdown", "write_report", "plot_report", "SMOKE_WARNING",
           "combined_markdown", "write_combined_report"]

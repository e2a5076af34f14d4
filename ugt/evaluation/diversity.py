"""Grasp diversity (the paper's diversity figure): how differently the hand closes on different objects.

Per object: up to ``k`` (10) successful evaluation trajectories; per step t the mean over the 22 finger
joints of the joint angle normalised to [0, 1] by its limits (recorded by the evaluator), averaged over those
trajectories -> a [T] curve. Across objects: per step the range (max - min) of the curves, and its mean over
steps. A wider range = the policy uses more different hand shapes across objects. Objects with fewer than
``k`` successes use what they have and are listed; objects with none have no curve.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ugt.io import atomic_save_figure


def _objects(ids: list[str]) -> str:
    """"1 object (a)", "3 objects (a, b, c)": the report names them (up to 8, then a count)."""
    shown = ", ".join(ids[:8]) + (f" and {len(ids) - 8} more" if len(ids) > 8 else "")
    return f"{len(ids)} object{'s' if len(ids) != 1 else ''} ({shown})"


def diversity(curves: dict[str, list], splits: dict[str, str] | None = None, k: int = 10) -> dict:
    """``curves``: object id -> list of [T] arrays (successful trajectories). Returns a JSON-able dict:
    per-object curve and count, per-step range, its mean (overall and per split), and the short objects."""
    per_obj = {o: np.stack(c[:k]).mean(0) for o, c in curves.items() if len(c)}
    counts = {o: min(len(c), k) for o, c in curves.items()}
    fewer = sorted(o for o, n in counts.items() if 0 < n < k)
    none = sorted(o for o, n in counts.items() if n == 0)
    out = {"trajectories_per_object": k, "objects": len(curves), "objects_with_curve": len(per_obj),
           "counts": counts, "fewer_than_k": fewer, "no_success": none,
           "curves": {o: c.tolist() for o, c in per_obj.items()}}
    out.update(_range(list(per_obj.values())))
    if splits:
        out["per_split"] = {}
        for s in dict.fromkeys(splits.values()):
            members = [per_obj[o] for o in per_obj if splits.get(o) == s]
            r = _range(members)
            out["per_split"][s] = {"objects_with_curve": len(members), "range_mean": r["range_mean"]}
    notes = []
    if fewer:
        notes.append(f"{_objects(fewer)} had fewer than {k} successful trajectories; their curves average fewer")
    if none:
        notes.append(f"{_objects(none)} had no successful trajectory and no curve")
    if len(per_obj) < 2:
        notes.append("fewer than 2 objects with a curve: the range across objects is 0 by construction")
    out["notes"] = notes
    return out


def _range(curves: list[np.ndarray]) -> dict:
    if not curves:
        return {"range": [], "range_mean": None, "min": [], "max": []}
    a = np.stack(curves)
    lo, hi = a.min(0), a.max(0)
    return {"range": (hi - lo).tolist(), "range_mean": float((hi - lo).mean()), "min": lo.tolist(), "max": hi.tolist()}


def plot_diversity(div: dict, path: str | Path) -> Path | None:
    """PNG of every object's curve and the min-max band; None (and nothing written) without matplotlib."""
    try:
        import matplotlib

        matplotlib.use("Agg")  # headless: no display on the training machines
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    path = Path(path)
    fig, ax = plt.subplots(figsize=(7, 4), dpi=120)
    curves = div.get("curves", {})
    for c in curves.values():
        ax.plot(np.arange(len(c)), c, lw=0.6, alpha=0.5, color="tab:blue")
    if div.get("min"):
        t = np.arange(len(div["min"]))
        ax.fill_between(t, div["min"], div["max"], color="tab:orange", alpha=0.25,
                        label=f"range across objects (mean {div['range_mean']:.3f})")
        ax.legend(loc="upper left", fontsize=8)
    else:
        ax.text(0.5, 0.5, "no successful trajectories", ha="center", va="center", transform=ax.transAxes)
    ax.set_xlabel("step")
    ax.set_ylabel("mean normalised finger joint angle")
    ax.set_ylim(0, 1)
    ax.set_title(f"Grasp diversity: {len(curves)} objects, <= {div.get('trajectories_per_object')} successes each",
                 fontsize=9)
    fig.tight_layout()
    atomic_save_figure(path, fig)
    return path


__all__ = ["diversity", "plot_diversity"]

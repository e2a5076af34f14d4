"""Solver iterations under the default solver settings and cheaper ones, on the CPU: along the scripted grasp of
ugt/sim/scripted_grasp.py (6 cm box, r 3 cm cylinder), whose outcome says whether a setting still grasps and
holds, and under random actions (wrist wrenches on, as bench_env steps), whose most-over-worlds count is what a
GPU step pays: MuJoCo Warp repeats its solver iteration there until the slowest world has converged. A setting
is a '/'-joined list of scene overrides (``scene.iterations``, ``ls_iterations``, ``tolerance``, ``ls_tolerance``;
ugt/sim/scene.py), as bench_env's cases take them; ``bench_env`` times them on the GPU.

    python tools/solver_iterations.py --out docs/results/logs/solver_iterations_cpu.log
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

# "default" is the scene's own cap (6 / 3 since session 34); 100 / 50, MuJoCo's, is the uncapped solve before it
DEFAULT_SETTINGS = ("iterations=100/ls_iterations=50,iterations=20/ls_iterations=10,iterations=8/ls_iterations=4,default,"
                    "iterations=4/ls_iterations=2")


def parse_setting(text: str) -> dict:
    """'default' -> {}; 'iterations=8/ls_iterations=4' -> {'iterations': 8, 'ls_iterations': 4}."""
    from bench_env import _value

    if text == "default":
        return {}
    try:
        return {k: _value(v) for k, v in (kv.split("=") for kv in text.split("/"))}
    except ValueError:
        raise SystemExit(f"--settings: '{text}' is not KEY=VALUE[/KEY=VALUE...] (e.g. iterations=8/ls_iterations=4)")


def scripted(over: dict, goal: np.ndarray) -> str:
    """Iterations along the scripted grasp (2 worlds, 200 steps) and the final distance to the goal."""
    from ugt.sim.scene import SceneConfig
    from ugt.sim.scripted_grasp import ScriptedGrasp, scripted_scene, scripted_start

    scene = scripted_scene(SceneConfig(**over))
    cap = scene.cfg.iterations
    params, top = scripted_start(scene)
    grasp = ScriptedGrasp(scene, params, top)
    niter = []
    for t in range(200):
        scene.step(grasp.actions(t))
        niter.append(scene.solver_iterations())
    n = np.array(niter)
    dist = np.linalg.norm(scene.object_pose()[:, :3] - goal, axis=1)
    return (f"scripted [box, cylinder]: median {np.median(n, 0).tolist()} p99 {np.percentile(n, 99, 0).round(1).tolist()} "
            f"max {n.max(0).tolist()} steps at the cap {(n >= cap).mean(0).round(3).tolist()}; "
            f"final distance {dist.round(3).tolist()}")


def expected_max(counts: np.ndarray, worlds: int) -> float:
    """E[the most over ``worlds`` worlds] were each world's count an independent draw from ``counts`` (every
    world-step pooled): the sum over n >= 1 of P(max >= n) = 1 - F(n - 1) ** worlds, F the empirical CDF. It cannot
    exceed the largest count seen, so at world counts far beyond the sample it is a lower bound."""
    c = np.asarray(counts).ravel()
    cdf = np.array([(c <= n).mean() for n in range(int(c.max()) + 1)])  # cdf[n] = P(count <= n)
    return float(sum(1.0 - cdf[n - 1] ** worlds for n in range(1, len(cdf))))


def random_actions(over: dict, worlds: int, steps: int, seed: int, extrapolate=()) -> str:
    """Iterations under uniform random actions in [-1, 1] on ``worlds`` worlds (box and cylinder alternating);
    guard-flagged worlds reset after each step and all worlds every 200 (the env's episode)."""
    from bench_env import solver_loop

    from ugt.sim.scene import ObjectAsset, SceneConfig, build_scene

    objs = [ObjectAsset.box(0.06, id="box"), ObjectAsset.cylinder(0.03, 0.08, id="cylinder")]
    scene = build_scene(objs, np.arange(worlds) % 2, SceneConfig(**over), device="cpu")
    rng = np.random.default_rng(seed)
    scene.reset_worlds()
    niters = []
    for t in range(steps):
        scene.step(rng.uniform(-1.0, 1.0, (worlds, 24)).astype(np.float32))
        niters.append(scene.solver_iterations())
        flags = scene.flags.numpy()
        if t % 200 == 199:
            scene.reset_worlds()
        elif flags.any():
            scene.reset_worlds(flags)
    s = solver_loop(niters, scene.cfg.iterations)
    line = (f"random, {worlds} worlds x {steps} steps: most over worlds mean {s['loop_mean']} max {s['loop_max']}; "
            f"per world mean {s['world_mean']} p99 {s['world_p99']}; world-steps at the cap {s['world_steps_at_cap']}")
    if extrapolate:  # what a GPU step at other world counts would pay, from this run's per-world counts
        counts = np.stack(niters)
        pred = ", ".join(f"{w}: {expected_max(counts, w):.2f}" for w in extrapolate)
        line += f"; expected most over W independent worlds {pred}"
    return line


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--settings", default=DEFAULT_SETTINGS,
                    help="comma-separated settings, each 'default' or KEY=VALUE[/KEY=VALUE...] scene overrides")
    ap.add_argument("--random-worlds", type=int, default=64, help="worlds of the random-action run (0: skip it)")
    ap.add_argument("--random-steps", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--extrapolate", default="", metavar="W,W,...",
                    help="also print the expected most over W worlds from the random run's pooled per-world counts "
                         "(independent worlds; e.g. 64,512,16384)")
    ap.add_argument("--out", type=Path, required=True, help="the text log to write")
    a = ap.parse_args()
    settings = [(s, parse_setting(s)) for s in a.settings.split(",")]
    try:
        extrapolate = [int(w) for w in a.extrapolate.split(",") if w]
    except ValueError:
        raise SystemExit(f"--extrapolate: '{a.extrapolate}' is not a comma-separated list of world counts")
    import warp as wp

    from cpu_log import CpuLog
    from ugt.sim.env import EnvConfig

    goal = np.asarray(EnvConfig().goal)
    wp.config.quiet = True
    log = CpuLog(f"python tools/solver_iterations.py --settings {a.settings} --random-worlds {a.random_worlds} "
                 f"--random-steps {a.random_steps} --seed {a.seed}"
                 + (f" --extrapolate {a.extrapolate}" if extrapolate else "") + "; solver iterations on the last substep of each "
                 "control step; scripted: per world [box, cylinder] over 200 steps and the final distance to the goal "
                 "(success < 0.05 m); random: the most over worlds per step (a GPU step's loop count) and per world")
    for name, over in settings:
        log.add(f"{name}: {scripted(over, goal)}")
        if a.random_worlds:
            log.add(f"{name}: {random_actions(over, a.random_worlds, a.random_steps, a.seed, extrapolate)}")
    log.write(a.out)


if __name__ == "__main__":
    main()

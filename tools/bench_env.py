"""Benchmark the grasp environment: full env-steps/s (physics + our kernels + torch views) beside the
physics alone on the same model in the same run, GPU memory, and NaN worlds under random actions.

    python tools/bench_env.py --library runs/default/library --out docs/results/bench_env.json
    python tools/bench_env.py --library LIB --device cpu --cases 4x1 --steps 20 --out /tmp/b.json   # smoke

Cases are WORLDSxOBJECTS (objects taken in library order, one family after another; worlds split evenly
among them). Random actions are uniform in [-1, 1] on all 24 dims, wrist wrenches included, so the hand
really hits the table and the object. ``--mjx`` adds the MJX peer (tools/peer_mjx.py) at its world count.

``--policy TEACHER_DIR`` measures the states a trained teacher drives instead (its object, from --library):
random actions barely touch the object, while a grasping policy keeps many fingers pressed on it, and the
solver's cost follows the constraint rows. One closed-loop episode from reset records the teacher's mean
actions (untimed); the full env and the physics alone then replay them from the same reset, each timed
over one episode (T steps, so the physics-only pass needs no reset).

    python tools/bench_env.py --library RUN/library --policy RUN/teachers/bowl_000 --cases 16384x1,16384x1/iterations=20 --out b.json

``--scripted`` does the same with the scripted top-down grasp (ugt.sim.scripted_grasp), its parameters drawn
per world from a grid of which most hold the library's box at the goal: contact-rich states without a trained
teacher, so a lease too short to train one still measures the solver under grasps. ``--object ID`` picks the
one-object cases' object (default the first box): a decomposed one such as bowl_000 (16 convex pieces) loads
the convex collision as session 17's grasping bowl teacher did.

    python tools/bench_env.py --library LIB --scripted --object bowl_000 --cases 16384x1,16384x1/multiccd=false \\
        --out b.json

``--profile N`` adds, per case, where the GPU time of a step goes: N more steps of the full env run without
the CUDA graph under Warp's activity timer, and every kernel's time is summed by the module that defines it
(MuJoCo Warp's collision, constraint, solver, smooth dynamics ...; Newton; our kernels). Torch ops are not
Warp launches: they are the part of the step's wall time that no kernel accounts for.

Every case records ``solver_loop``: the solver's iterations per world on 50 untimed steps (the recorded
episode's steps with --policy / --scripted) and the most over worlds per step, which is what a GPU step pays,
since MuJoCo Warp repeats its iteration until the slowest world has converged. Cases such as
``16384x1/iterations=8/ls_iterations=4`` or ``16384x1/tolerance=1e-4`` time a lower cap or a looser tolerance
(``tools/solver_iterations.py`` checks on the CPU that the scripted grasp still holds under them).

Random-action cases also record ``env_loop_split``: 200 more steps of the env's own graphed loop, right after the
timed loop, timed in parts (Scene.step, the rest of env.step, the caller's time between steps) by CUDA events. The
physics-alone loop runs other states (no episode time-outs), so its rate is not the env's physics; this split is,
in the env's own episodes. ``timed_loop_ms_per_step`` gives the timed loop itself by the host clock (the rate's)
and by events around each env.step: where they agree, the GPU was never left waiting for the host.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import platform
import re
import sys
import time
from pathlib import Path

import numpy as np


def _pick_objects(library: Path, k: int, pose_use: str, object_id: str | None = None):
    from ugt.assets.library import load_library
    from ugt.sim.env import objects_from_library

    if object_id is not None:  # a teacher's own object, or --object
        if k != 1:
            raise SystemExit(f"--policy and --object name one object; the case asks for {k}")
        return objects_from_library(library, [object_id], pose_use)
    lib = load_library(library)
    ids = [o.id for o in lib]
    if k == 1:  # the one-object cases use a box (the reference's standard object)
        ids = [i for i in ids if i.startswith("box")][:1] or ids[:1]
    if len(ids) < k:
        raise SystemExit(f"library {library} has {len(ids)} objects, the case needs {k}")
    return objects_from_library(library, ids[:k], pose_use)


def _value(text: str):
    """A case override's value: int, float, true/false, else the string (e.g. cone=pyramidal)."""
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return {"true": True, "false": False}.get(text.lower(), text)


def _sync(device):
    import warp as wp

    wp.synchronize_device(device)


PHYSICS_ALONE = ("Scene.step (sanitise + apply the actions, the substeps, the guard) and the guard's reset of the "
                 "worlds it flagged, on the device; not the env's keypoints, distances, rewards, observations, "
                 "episode bookkeeping or pose draws")


def physics_step(env):
    """step(actions) of the physics alone in the env's states: Scene.step, then the worlds the guard flagged back
    to their start as the env resets them (the flags as a torch view: no host round trip). Until session 34 the
    physics alone never reset, so a world whose object had been knocked off stepped on without it, and the env's
    reset pass, Newton's solver reset and a masked forward kinematics every step, counted as env overhead."""
    scene, flags = env.scene, env.flags_t

    def step(actions):
        scene.step(actions)
        scene.reset_worlds(flags)

    return step


def solver_loop(niters: list, cap: int) -> dict:
    """The solver's iteration counts over recorded steps ([steps][worlds]). On the GPU MuJoCo Warp repeats its
    iteration until the slowest world converges (capture_while), so each substep costs the most over worlds
    (``loop``) for every world, however few iterations the typical world needs (``world``)."""
    a = np.stack(niters)
    loop = a.max(axis=1)
    return {"steps": len(niters), "cap": cap, "loop_mean": round(float(loop.mean()), 2), "loop_max": int(loop.max()),
            "world_mean": round(float(a.mean()), 2), "world_p99": round(float(np.percentile(a, 99)), 1),
            "world_steps_at_cap": round(float((a >= cap).mean()), 5)}


def _gpu_used_mb(device) -> float | None:
    """GPU memory in use by Warp and torch [MiB]. Not the device-wide figure: Warp's memory pool keeps what
    the previous case freed, so (total - free) made every case after the first read near zero or negative."""
    import torch
    import warp as wp

    dev = wp.get_device(device)
    if not dev.is_cuda:
        return None
    wp.synchronize_device(dev)
    if wp.is_mempool_enabled(dev):
        used = wp.get_mempool_used_mem_current(dev) + torch.cuda.memory_allocated(dev.ordinal)
    else:  # Warp's cudaMalloc/cudaFree return memory at once: the device-wide figure is this process's
        free, total = torch.cuda.mem_get_info(dev.ordinal)
        used = total - free
    return used / 2**20


_HEX_SUFFIX = re.compile(r"_[0-9a-f]{7,}$")


def kernel_owners() -> dict[str, str]:
    """Function name -> defining module, for every loaded module of MuJoCo Warp, Newton, Warp and ugt.

    Warp names a kernel by its function's qualified name ("outer__locals__kernel" for a kernel made inside a
    factory function), not by its module; the outer name, looked up here, says which module launched it.
    """
    import inspect

    owners: dict[str, str] = {}
    for name, mod in list(sys.modules.items()):
        if mod is None or not name.split(".")[0] in ("mujoco_warp", "newton", "warp", "ugt"):
            continue
        for attr, obj in list(vars(mod).items()):
            fn = getattr(obj, "func", obj)  # a wp.Kernel or wp.Function wraps the Python function
            if inspect.isfunction(fn) and getattr(fn, "__module__", None) == name:
                owners.setdefault(attr, name)
    return owners


def kernel_stage(name: str, owners: dict[str, str]) -> tuple[str, str]:
    """(module, kernel) of one Warp timing record, e.g. ("mujoco_warp._src.solver", "_linesearch...kernel")."""
    n = name.removeprefix("forward kernel ").removeprefix("backward kernel ")
    n = _HEX_SUFFIX.sub("", n)
    head = n.split("__locals__")[0]
    return owners.get(head, owners.get(n, "other")), n


def env_kernels_share(by_module: dict[str, float], n: int) -> dict:
    """The GPU time of the kernels only the full env launches (ugt.kernels.*: keypoints, distances, observations,
    rewards) per step, and over the rest of the step's GPU time: what our kernels add to the physics, read from
    one profile, so no second run's other states enter it. Scene.step's own kernels (ugt.sim.physics: actions,
    guard) run in the physics alone too; torch's ops are not in Warp's records."""
    total = sum(by_module.values())
    env_only = sum(v for m, v in by_module.items() if m.startswith("ugt.kernels."))
    return {"env_kernels_ms_per_step": round(env_only / n, 4),
            "env_kernels_over_physics": round(env_only / (total - env_only), 4) if total > env_only else None}


def profile_steps(step, actions, n: int, device) -> dict:
    """GPU time per step of ``step(actions(i))`` for n eager steps (no CUDA graph), by module and by kernel."""
    import warp as wp

    wp.synchronize_device(device)
    t0 = time.perf_counter()
    wp.timing_begin(cuda_filter=wp.TIMING_ALL)
    try:
        for i in range(n):
            step(actions(i))
    finally:  # a failed step must not leave Warp recording every later launch
        records = wp.timing_end()
    wall = (time.perf_counter() - t0) / n
    owners = kernel_owners()
    by_module: dict[str, float] = {}
    by_kernel: dict[str, list] = {}
    for r in records:
        if r.filter == wp.TIMING_KERNEL:
            mod, k = kernel_stage(r.name, owners)
        else:  # memcpy / memset / graph activity
            mod, k = "memcpy_memset_graph", r.name
        by_module[mod] = by_module.get(mod, 0.0) + r.elapsed
        e = by_kernel.setdefault(k, [mod, 0.0, 0])
        e[1] += r.elapsed
        e[2] += 1
    total = sum(by_module.values())
    top = sorted(by_kernel.items(), key=lambda kv: -kv[1][1])[:25]
    return {
        "steps": n, "gpu_ms_per_step": round(total / n, 4), "eager_wall_ms_per_step": round(1e3 * wall, 3),
        **env_kernels_share(by_module, n),
        "by_module_ms_per_step": {m: round(v / n, 4) for m, v in sorted(by_module.items(), key=lambda kv: -kv[1])},
        "top_kernels": [{"kernel": k, "module": m, "ms_per_step": round(v / n, 4), "launches_per_step": round(c / n, 2)}
                        for k, (m, v, c) in top],
        "note": "Warp launches only (torch ops are not recorded); eager, so wall time includes launch overhead",
    }


def kernel_source(name: str) -> str:
    """Which library a CUDA kernel (as CUPTI names it) came from: Warp's generated kernels end in
    ``_cuda_kernel_forward`` / ``_backward``, copies and fills are "memory", the rest are torch's (its
    elementwise, reduce, index and cuBLAS kernels)."""
    if "_cuda_kernel_forward" in name or "_cuda_kernel_backward" in name:
        return "warp"
    low = name.lower()
    if low.startswith(("memcpy", "memset")) or "[memcpy" in low or "[memset" in low:
        return "memory"
    return "torch"


def split_by_source(kernels: list) -> dict:
    """[(name, device_us, count)] per step-sum -> GPU ms and launches by source (kernel_source)."""
    out: dict[str, dict] = {}
    for name, us, count in kernels:
        e = out.setdefault(kernel_source(name), {"ms": 0.0, "launches": 0})
        e["ms"] += us / 1e3
        e["launches"] += count
    return out


def cuda_kernel_split(step, actions, n: int) -> dict | None:
    """GPU time per step of ``step(actions(i))`` over n eager steps, every CUDA kernel as CUPTI sees it (torch's
    profiler: torch's ops and Warp's launches alike, which Warp's own timing does not give), split by source.
    None off CUDA."""
    import torch

    if not torch.cuda.is_available():
        return None
    from torch.profiler import ProfilerActivity, profile

    torch.cuda.synchronize()
    with profile(activities=[ProfilerActivity.CUDA]) as prof:
        for i in range(n):
            step(actions(i))
        torch.cuda.synchronize()
    kernels = []
    for e in prof.key_averages():
        us = getattr(e, "self_device_time_total", None)
        us = e.self_cuda_time_total if us is None else us
        if us > 0:
            kernels.append((e.key, us, e.count))
    split = split_by_source(kernels)
    return {src: {"ms_per_step": round(v["ms"] / n, 4), "launches_per_step": round(v["launches"] / n, 2)}
            for src, v in sorted(split.items())}


def env_over_physics_split(env, actions, n: int) -> dict | None:
    """The env step's and the physics alone's GPU time by source (cuda_kernel_split), eager, and what the env adds
    to each: where the env's extra time over the physics goes (torch's bookkeeping, our Warp kernels, copies)."""
    with env.scene.eager():
        e = cuda_kernel_split(env.step, actions, n)
        p = cuda_kernel_split(physics_step(env), actions, n)
    if e is None or p is None:
        return None
    extra = {src: round(e.get(src, {}).get("ms_per_step", 0.0) - p.get(src, {}).get("ms_per_step", 0.0), 4)
             for src in sorted(set(e) | set(p))}
    return {"steps": n, "env": e, "physics_alone": p, "env_extra_ms_per_step": extra,
            "note": "eager (no CUDA graph), all CUDA kernels by CUPTI; torch = every kernel not Warp's nor a copy"}


def timed_step(env, a, timer):
    """env.step(a) between two of ``timer``'s marks (a ugt.gpu_timer.StepTimer; the action draw stays outside)."""
    begin = timer.start()
    out = env.step(a)
    timer.stop(begin)
    return out


def env_loop_split(env, actions, n: int) -> dict:
    """Where the env's own loop spends its time per step, split at the physics, as it runs (CUDA graph on, the
    env's states): ``physics`` is Scene.step (the graph), ``env`` the rest of env.step after it (our kernels, the
    bookkeeping, the reset pass, the outputs' copies), ``between`` the time from one env.step's end to the next
    one's physics (the caller's action draw, the env's action copy and pose draw). On CUDA each part is summed
    from event pairs on torch's stream (StepTimer: no host wait per step; an event there waits for the Warp work
    queued before it), so the parts cover the GPU's timeline, idle gaps included; on the CPU (synchronous
    launches) from the host clock. Unlike the physics-alone loop, this
    measures the physics in the env's own states (its time-out resets included): the env's overhead over its
    physics without a second loop whose worlds drift into other states."""
    from ugt.gpu_timer import StepTimer

    dev = env.torch_device
    if env.cfg.capture_step and env.device.is_cuda:  # one graph holds the whole step: time it whole
        whole = StepTimer(dev)
        for i in range(n):
            timed_step(env, actions(i), whole)
        return {"steps": n, "step_ms_per_step": round(whole.read() * 1e3 / n, 4), "device_timing": "cuda events",
                "note": "capture_step: the physics and the rest of the step are one CUDA graph, timed whole"}
    parts = {name: StepTimer(dev) for name in ("physics", "env", "between")}
    scene = env.scene
    inner = scene.step
    mark = {}

    def timed_physics(a=None):
        if "between" in mark:
            parts["between"].stop(mark.pop("between"))
        begin = parts["physics"].start()
        inner(a)
        parts["physics"].stop(begin)
        mark["env"] = parts["env"].start()

    scene.step = timed_physics  # an instance attribute: the class's step is back after the loop
    try:
        for i in range(n):
            env.step(actions(i))
            parts["env"].stop(mark.pop("env"))
            if i < n - 1:
                mark["between"] = parts["between"].start()
    finally:
        del scene.step
    total = {name: t.read() * 1e3 for name, t in parts.items()}  # ms over the loop
    physics, rest = round(total["physics"] / n, 4), round(total["env"] / n, 4)
    return {"steps": n, "physics_ms_per_step": physics, "env_ms_per_step": rest,
            "between_ms_per_step": round(total["between"] / max(n - 1, 1), 4),  # n - 1 gaps between n steps
            "env_over_physics": round(rest / physics, 4) if physics > 0 else None,
            "device_timing": "cuda events" if parts["physics"].cuda else "host clock"}


ENV_KEYS = ("capture_step",)
"""Case keys that set the env's config (``16384x1/capture_step=true``); every other key sets the scene's."""


def run_case(library: Path, worlds: int, k: int, steps: int, phys_steps: int, device: str, seed: int,
             hand: str | None = None, scene_overrides: dict | None = None, policy: Path | None = None,
             profile: int = 0, scripted: bool = False, object_id: str | None = None) -> dict:
    import torch

    from ugt.gpu_timer import StepTimer
    from ugt.sim.env import EnvConfig, GraspEnv
    from ugt.sim.scene import SceneConfig

    import gc

    gc.collect()  # free the previous case's model first, so the memory delta is this case's alone
    if torch.cuda.is_available():
        torch.cuda.empty_cache()
    mem0 = _gpu_used_mb(device)
    t0 = time.perf_counter()
    objects = _pick_objects(library, k, "train", Path(policy).name if policy else object_id)
    world_objects = np.repeat(np.arange(k), int(np.ceil(worlds / k)))[:worlds]
    scene_keys = {k: v for k, v in (scene_overrides or {}).items() if k not in ENV_KEYS}
    env_keys = {k: v for k, v in (scene_overrides or {}).items() if k in ENV_KEYS}
    env = GraspEnv(objects, world_objects, EnvConfig(device=device, seed=seed, **env_keys,
                                                     scene=SceneConfig(hand_path=hand, **scene_keys)))
    build_s = time.perf_counter() - t0
    dev = env.torch_device
    gen = torch.Generator(device=dev).manual_seed(seed)

    def actions():
        return torch.rand(worlds, 24, generator=gen, device=dev) * 2.0 - 1.0

    if policy is not None or scripted:
        source = teacher_actions(Path(policy)) if policy is not None else scripted_actions(seed)
        out = _recorded_case(env, source, worlds, build_s, mem0, scene_overrides, profile)
        out["object_ids"] = [objects[0].asset.id]
        del env
        return out
    for _ in range(5):  # warm-up: kernel loading, CUDA graph capture
        env.step(actions())
    _sync(env.device)
    nan_worlds = speed = workspace = 0
    bad_actions = 0
    # The same loop by the device clock too, each env.step between two events (the action draw outside them).
    # Run 9 (H200) timed this loop at 16.56 ms a step by the host clock and the env's own loop after it at 15.51
    # by events: equal device times here say that the gap lies in the states the loops step, not in idle time.
    in_step = StepTimer(dev)
    t = time.perf_counter()
    for _ in range(steps):
        _, r, _, ex = timed_step(env, actions(), in_step)
        nan_worlds += ex["log"]["/nan_worlds"]
        speed += ex["log"]["/guard/speed"]
        workspace += ex["log"]["/guard/workspace"]
        bad_actions += ex["log"]["/bad_actions"]
    _sync(env.device)
    env_s = time.perf_counter() - t
    in_step_ms = in_step.read() * 1e3 / steps
    obs_finite = bool(torch.isfinite(env.obs_t).all())
    # the env's own loop split, right after the timed loop: the same episodes go on (until run 9 it came after the
    # physics-alone loop, whose 500 steps without time-outs left the worlds in other states)
    loop = _measured_or_error("env_loop_split", env_loop_split, env, lambda i: actions(), 200)

    # physics alone on the same model (physics_step: Scene.step and the guard's resets), under fresh random
    # actions as the env loop's. Until session 33 one action was repeated: a constant wrench pressing every hand one
    # way for 500 steps, other states than the env loop's (the likely reason why run 6's physics alone came out 8%
    # slower than the full env).
    step = physics_step(env)
    t = time.perf_counter()
    for _ in range(phys_steps):
        step(actions())
    _sync(env.device)
    phys_s = time.perf_counter() - t
    mem1 = _gpu_used_mb(env.device)
    niters = []
    for _ in range(50):  # untimed: each read waits for the step
        env.step(actions())
        niters.append(env.scene.solver_iterations())
    env_rate = worlds * steps / env_s
    phys_rate = worlds * phys_steps / phys_s
    out = {
        "worlds": worlds, "objects": k, "object_ids": [o.asset.id for o in objects][:8] + (["..."] if k > 8 else []),
        "steps": steps, "physics_steps": phys_steps, "build_s": round(build_s, 2),
        "env_steps_per_s": round(env_rate), "physics_only_steps_per_s": round(phys_rate),
        "timed_loop_ms_per_step": {"host_clock": round(env_s * 1e3 / steps, 4), "in_step": round(in_step_ms, 4),
                                   "in_step_timing": "cuda events" if in_step.cuda else "host clock"},
        "kernel_overhead": round(phys_rate / env_rate - 1.0, 4),  # extra time of the full env over physics
        "gpu_mem_mb": None if mem0 is None else round(mem1 - mem0, 1),
        "scene_overrides": scene_overrides or {},
        "nan_worlds": int(nan_worlds), "nan_worlds_note": "non-finite worlds over all steps; each was reset and recovered",
        "guard_speed_resets": int(speed), "guard_workspace_resets": int(workspace),
        "obs_finite_at_end": obs_finite, "bad_actions": int(bad_actions),
        "solver_loop": solver_loop(niters, int(env.scene.cfg.iterations)),
        **loop,
    }
    if profile:
        out.update(_profile_or_error(env, lambda i: actions(), profile))
        out.update(_measured_or_error("env_over_physics_split", env_over_physics_split, env, lambda i: actions(), profile))
    del env
    return out


def _measured_or_error(key: str, fn, *args) -> dict:
    """{key: fn(*args)}, or {key_error: ...}: a failed optional measurement keeps the case's measured rates."""
    try:
        return {key: fn(*args)}
    except Exception as exc:
        import traceback

        traceback.print_exc()
        return {f"{key}_error": f"{type(exc).__name__}: {str(exc)[:400]}"}


def _profile_or_error(env, actions, n: int) -> dict:
    """{"profile": ...}, or {"profile_error": ...} (the Warp-timed profile of n eager env steps)."""
    return _measured_or_error("profile", _eager, env, profile_steps, env.step, actions, n, env.device)


def _eager(env, fn, *args):
    """fn(*args) with the scene's CUDA graph off (the profiler times each launch), then the graph back."""
    with env.scene.eager():
        return fn(*args)


def teacher_actions(policy: Path):
    """make(env) -> (act, label): act(t) is the teacher's mean action on the env's current observation."""
    from tensordict import TensorDict

    from ugt.teachers.train import load_policy

    def make(env):
        actor, _, ck = load_policy(policy, str(env.torch_device))
        W, dev = env.num_envs, env.torch_device
        return (lambda t: actor(TensorDict({"policy": env.obs_t}, batch_size=[W], device=dev)),
                f"teacher {policy.name} ({ck.name}): one closed-loop episode from reset, replayed open-loop")

    return make


def scripted_actions(seed: int):
    """make(env) -> (act, label): act(t) is the scripted top-down grasp (ugt.sim.scripted_grasp) with its
    parameters drawn per world from PARAM_GRID, aimed at each world's object as reset. A contact-rich action
    source that needs no trained teacher: the hand closes on the object, lifts it and holds it."""
    import torch

    from ugt.sim.scripted_grasp import ScriptedGrasp, cloud_top, draw_params

    def make(env):
        sc, obj = env.scene, env.objects[0]
        pose = sc.object_pose()  # [W, 7] xyz + xyzw, as reset
        grasp = ScriptedGrasp(sc, draw_params(env.num_envs, np.random.default_rng(seed)), cloud_top(pose, obj.cloud),
                              pose[:, :2])
        return (lambda t: torch.from_numpy(grasp.actions(t)).to(env.torch_device),
                "the scripted top-down grasp (ugt.sim.scripted_grasp), parameters drawn per world from its "
                "PARAM_GRID: one closed-loop episode from reset, replayed open-loop")

    return make


def _recorded_case(env, make, worlds: int, build_s: float, mem0, scene_overrides, profile: int = 0) -> dict:
    """Record one closed-loop episode of ``make`` (teacher_actions or scripted_actions), then time its replay
    through the full env and the physics."""
    import torch

    W, T, dev = env.num_envs, env.max_episode_length, env.torch_device
    start = np.arange(W) % len(env.objects[0].poses)
    acts = torch.empty(T, W, env.num_actions, device=dev)
    contacts, niters, overflow, guard, nan = [], [], 0, 0, 0
    env.reset_to(start)
    env.pop_episode_stats()
    act, label = make(env)
    with torch.inference_mode():
        for t in range(T):  # closed loop, untimed; also the warm-up (kernel loading, graph capture)
            acts[t] = act(t)
            _, _, _, ex = env.step(acts[t])
            overflow += ex["log"]["/overflow_worlds"]
            guard += ex["log"]["/guard/speed"] + ex["log"]["/guard/workspace"]
            nan += ex["log"]["/nan_worlds"]
            niters.append(env.scene.solver_iterations())
            if t % 20 == 19:
                contacts.append(env.scene.contact_count() / W)
    ended, won = env.pop_episode_stats()  # the last step timed every episode out
    success = float(won.sum()) / max(1, int(ended.sum()))

    def replay(step) -> float:  # seconds for the recorded episode from the same reset
        env.reset_to(start)
        _sync(env.device)
        t0 = time.perf_counter()
        for t in range(T):
            step(acts[t])
        _sync(env.device)
        return time.perf_counter() - t0

    env_s, phys_s = replay(env.step), replay(physics_step(env))
    mem1 = _gpu_used_mb(env.device)
    prof = {}
    if profile:  # the middle of the recorded episode, where a grasping teacher is in contact
        t0 = max(0, min(T - profile, T // 2 - profile // 2))
        env.reset_to(start)
        for t in range(t0):
            env.step(acts[t])
        prof = _profile_or_error(env, lambda i: acts[t0 + i], min(profile, T - t0))
        if "profile" in prof:
            prof["profile"]["episode_steps"] = [t0, t0 + prof["profile"]["steps"]]
    env_rate, phys_rate = W * T / env_s, W * T / phys_s
    return {
        "worlds": W, "objects": 1, "steps": T, "physics_steps": T, "build_s": round(build_s, 2),
        "actions": label,
        "env_steps_per_s": round(env_rate), "physics_only_steps_per_s": round(phys_rate),
        "kernel_overhead": round(phys_rate / env_rate - 1.0, 4),
        "gpu_mem_mb": None if mem0 is None else round(mem1 - mem0, 1),
        "scene_overrides": scene_overrides or {},
        "contacts_per_world_mean": round(float(np.mean(contacts)), 2) if contacts else None,
        "contacts_per_world_by_20_steps": [round(c, 2) for c in contacts],
        "overflow_world_steps": int(overflow), "nan_worlds": int(nan), "guard_resets_closed_loop": int(guard),
        "closed_loop_success_fraction_at_end": round(success, 4),
        "solver_loop": solver_loop(niters, int(env.scene.cfg.iterations)),
        **prof,
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--library", type=Path, required=True, help="library with settled poses (ugt poses)")
    p.add_argument("--cases", default="1024x1,4096x1,16384x1,16384x64")
    p.add_argument("--steps", type=int, default=2000, help="full-env steps per case (NaN count over these)")
    p.add_argument("--physics-steps", type=int, default=500)
    p.add_argument("--device", default="cuda:0")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--mjx", type=int, default=0, help="also time the MJX peer at this many worlds (0: skip)")
    p.add_argument("--hand", default=None, help="hand.xml from `ugt assets hand` (default: convert here)")
    p.add_argument("--policy", type=Path, default=None,
                   help="a teacher folder (ugt teach): its mean actions on its own object instead of random ones")
    p.add_argument("--scripted", action="store_true",
                   help="the scripted top-down grasp on the one-object cases' object instead of random actions")
    p.add_argument("--object", default=None, metavar="ID",
                   help="the one-object cases' object (default: the library's first box); e.g. bowl_000, whose "
                        "16 convex pieces load the collision as a grasping teacher does")
    p.add_argument("--profile", type=int, default=0, metavar="N",
                   help="also time N eager steps per case kernel by kernel, summed by module (0: skip)")
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args(argv)
    if args.policy and args.scripted:
        p.error("--policy and --scripted are two action sources: pass one")
    if args.policy and args.object:
        p.error("--policy drives its teacher's own object: leave out --object")
    for flag, on in (("--scripted", args.scripted), ("--object", args.object), ("--policy", args.policy)):
        if on and any(c.split("/")[0].split("x")[-1] != "1" for c in args.cases.split(",")):
            p.error(f"{flag} runs one object: every case must be WORLDSx1, got --cases {args.cases}")

    import torch
    import warp as wp

    wp.config.quiet = True
    wp.config.log_level = max(wp.config.log_level, wp.LOG_WARNING)
    card = torch.cuda.get_device_name(0) if args.device.startswith("cuda") and torch.cuda.is_available() else "cpu"
    result = {
        "benchmark": "grasp env: physics + our kernels vs physics only " + (
            "(a teacher's actions, replayed)" if args.policy else "(a scripted grasp's actions, replayed)"
            if args.scripted else "(random actions, wrist wrenches on)"),
        "card": card, "date": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        "versions": {"warp": wp.__version__, "newton": __import__("newton").__version__,
                     "mujoco_warp": getattr(__import__("mujoco_warp"), "__version__", None),
                     "mujoco": __import__("mujoco").__version__, "torch": torch.__version__,
                     "python": platform.python_version()},
        "config": {"device": args.device, "steps": args.steps, "physics_steps": args.physics_steps,
                   "dt": 1 / 60, "substeps": 2, "library": str(args.library), "physics_alone": PHYSICS_ALONE},
        "cases": [],
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    for case in args.cases.split(","):
        # WORLDSxOBJECTS[/key=value...]: scene overrides for a variant, e.g. 4096x1/nconmax=96/njmax=400
        # (ENV_KEYS such as capture_step=true set the env's config instead)
        head, *kv = case.split("/")
        w, k = (int(x) for x in head.split("x"))
        over = {a: _value(b) for a, b in (x.split("=") for x in kv)}
        print(f"case {w} worlds x {k} objects ...", flush=True)
        try:
            r = run_case(args.library, w, k, args.steps, args.physics_steps, args.device, args.seed, args.hand, over,
                         args.policy, args.profile, args.scripted, args.object)
        except Exception as exc:  # record and go on: one broken case must not lose the others' numbers
            import traceback

            traceback.print_exc()
            r = {"worlds": w, "objects": k, "error": f"{type(exc).__name__}: {str(exc)[:400]}"}
        print(json.dumps(r), flush=True)
        result["cases"].append(r)
        args.out.write_text(json.dumps(result, indent=1))
    if args.mjx:
        sys.path.insert(0, str(Path(__file__).parent))
        try:  # time_mjx records a failed run itself; this also covers a peer that fails to import or to build
            from peer_mjx import time_mjx

            peer = time_mjx(args.mjx, steps=200, seed=args.seed, hand=args.hand)
        except Exception as exc:
            import traceback

            traceback.print_exc()
            peer = {"worlds": args.mjx, "error": f"{type(exc).__name__}: {str(exc)[:400]}"}
        result["peer_mjx"] = peer
        ours = [c for c in result["cases"] if c["worlds"] == args.mjx and c["objects"] == 1 and "error" not in c
                and not c.get("scene_overrides")]  # the same scene: no variant
        if ours:
            result["peer_mjx"]["ours_env_steps_per_s_same_worlds"] = ours[0]["env_steps_per_s"]
        if peer.get("steps_per_s") is not None:  # none where the peer failed (peer_mjx.error says why)
            result["peer_mjx_steps_per_s"] = peer["steps_per_s"]
    args.out.write_text(json.dumps(result, indent=1))
    print(f"{'worlds':>7} {'objs':>5} {'env/s':>11} {'physics/s':>11} {'overhead':>9} {'memMB':>8} {'nan':>5}")
    for c in result["cases"]:
        if "error" in c:
            print(f"{c['worlds']:>7} {c['objects']:>5} error: {c['error']}")
            continue
        print(f"{c['worlds']:>7} {c['objects']:>5} {c['env_steps_per_s']:>11,} {c['physics_only_steps_per_s']:>11,} "
              f"{c['kernel_overhead']:>9.3f} {str(c['gpu_mem_mb']):>8} {c['nan_worlds']:>5} {c['scene_overrides']}")
        if "profile" in c:
            print("         GPU ms/step by module:", c["profile"]["by_module_ms_per_step"])
        if c.get("env_over_physics_split"):
            print("         env's extra GPU ms/step by source:", c["env_over_physics_split"]["env_extra_ms_per_step"])
        t = c.get("timed_loop_ms_per_step")
        if t:
            print(f"         the timed loop, ms/step: {t['host_clock']} by the host clock, {t['in_step']} inside env.step "
                  f"({t['in_step_timing']})")
        s = c.get("env_loop_split") or {}
        if "physics_ms_per_step" in s:
            print(f"         the env's own loop, ms/step: physics {s['physics_ms_per_step']}, env {s['env_ms_per_step']} "
                  f"({s['env_over_physics']:+.1%} of its physics), between steps {s['between_ms_per_step']}")
        elif "step_ms_per_step" in s:
            print(f"         the env's own loop, ms/step: {s['step_ms_per_step']} (one graph, not split)")
    if "peer_mjx" in result:
        print("mjx peer:", result["peer_mjx"])
    return 0


if __name__ == "__main__":
    sys.exit(main())

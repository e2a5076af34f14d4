"""``ugt rollout``: each teacher's deterministic (mean) action from its object's rollout poses, keeping M
successful trajectories per object in the trajectory store.

Episodes are run in batches of W worlds that all start together from chosen stored poses (one pose
per world, poses not yet in the store first) and run exactly T = episode_length steps; this module,
not the env's time-out, ends them, so the state after the last action is read before any reset.
Per step t the store gets: every observation group (as the policy saw it), the action applied
(the mean, clamped to [-1, 1] by the env) and the object pose (x, y, z, qx, qy, qz, qw) at t.
With ``vision`` on, also the camera groups at t (see ``vision_store_groups``); the teacher still acts
on its state observation.

A world is successful when the object came within success_threshold of the goal at some step (the
env's sticky flag); worlds the env's guard reset mid-episode are dropped. With ``rollout.keep: held`` the
object must also still be at the goal after the last step (an object that only passed through the goal is not kept). A kept trajectory is
trimmed to steps 0..min(last success step, first success step + trim_after_success), where "success
step" t means the state after action t is within the threshold (the reference's rule).

DAgger data (``acting``, ``ugt rollout --policy``): another policy acts, a distilled student say, and each
world's teacher labels every state it visits with its mean action, which is what the store's ``action`` holds.
The student then learns what its teacher would do in the states the student itself reaches, where a store of
the teachers' own paths has nothing (the students reach the goal as often as their teachers but hold the object
far less; on the CPU the online DAgger baseline held where the offline student dropped,
docs/results/logs/dagger_hold_probe_cpu.log). Every episode the guard did not cut is kept, whole, successful
or not: the drops are the states that need labels. ``ugt distill --init`` then trains on.

Resume: the store's (object, pose) pairs are skipped and an object stops at M. Poses whose episode failed
are listed in ``<store>/rollout_failed.json`` (written after each batch, per teacher checkpoint: a
retrained teacher starts afresh) and are not tried again by the same teacher: GPU
physics is not bit-deterministic, so a retried failure sometimes succeeds, which made the data depend on
how often a run was interrupted (the session-4 H100 lease: capsule 18 -> 33 trajectories on a resume).
Delete the file to retry them.
"""

from __future__ import annotations

import json
import os
import signal
from pathlib import Path
from typing import Sequence

import numpy as np

from ugt import UgtError
from ugt.io import atomic_write_text, read_json
from ugt.sim.env import pose_env
from ugt.sim.episodes import GuardedEpisodes
from ugt.teachers.config import RolloutConfig
from ugt.teachers.train import NUM_ACTIONS, check_library_objects, file_sha256, load_policy, teacher_device

FAILED_POSES = "rollout_failed.json"  # {object id: {"teacher": sha256, "poses": [failed pose indices]}}
VISION_STORE_NAMES = ("partial_cloud", "partial_count", "vision_object_state", "vision_distance")
_FAULT_KILL = "UGT_FAULT_KILL_ROLLOUT_AFTER"  # tests: SIGKILL self after this many stored episodes


def vision_store_groups(num_points: int = 1024) -> dict:
    """The vision setting's extra store groups. partial_cloud is float16 (world frame, metres: about
    0.5 mm steps below 1 m, far under the depth noise) to halve the largest group; partial_count is int32
    (the sensor's raw kept-pixel count, which can exceed int16 at high resolutions)."""
    return {"partial_cloud": ((int(num_points), 3), "float16"), "partial_count": ((), "int32"),
            "vision_object_state": ((12,), "float32"), "vision_distance": ((36,), "float32")}


def store_groups(vision: bool = False, num_points: int = 1024) -> dict:
    """Store groups: the five teacher observation groups, the action and the object pose (+ vision's)."""
    from ugt.kernels.observations import TEACHER_LAYOUT

    g = {name: ((n,), "float32") for name, (_, n) in TEACHER_LAYOUT.items()}
    g["action"] = ((NUM_ACTIONS,), "float32")
    g["object_pose"] = ((7,), "float32")
    if vision:
        g.update(vision_store_groups(num_points))
    return g


def run_batch(env, policies, steps: int, record: bool = False, action_noise: float = 0.0, generator=None,
              acting=None, teacher_mix: float = 0.0) -> dict:
    """Run one synchronous episode batch from the current reset state.

    ``action_noise`` > 0: the applied action is the policies' plus Gaussian noise of that std (``generator``
    draws it), clamped to [-1, 1]; the recorded ``action`` is the policies' own, clamped (``RolloutConfig``).
    ``acting``: a policy bound to ``env`` (``ugt.evaluation.policies``) whose action is applied instead (the noise,
    if any, on top of it); the recorded ``action`` is still the policies' (the teachers' labels, DAgger).
    ``teacher_mix`` (with ``acting``): per world and step, with this probability the policies' action is applied
    instead of the acting one's (DAgger's beta; ``generator`` draws it, before the noise).

    ``policies``: [(slice of worlds, actor)] covering all worlds. Returns on the device:
    ``success`` [W] bool (sticky flag, guard-reset worlds False), ``success_before_guard`` [W] bool (also the
    worlds that succeeded before the guard reset them: the paper's sticky flag, which no guard clears),
    ``held`` [W] bool (the object still at the goal after the last step: held, not passed through),
    ``broken`` [W] bool, ``guard_flags`` [W]
    int32 (the guard's reasons, OR-ed over the episode: 1 non-finite, 2 too fast, 4 left the workspace),
    ``guard_object_pos`` [W, 3] (where the object was on the step before the world's first guard reset; NaN
    where there was none: which way a flung object left the workspace),
    ``contact_steps`` [W] (steps with the contact flag f_c on) and ``max_lift`` [W] (the object's highest
    rise above its start [m]): what a failing policy did get to, ``steps_at_goal`` and ``last_at_goal`` [W] int32
    (``GuardedEpisodes``: how long at the goal, the last step there or -1),
    ``hit`` [T, W] bool (state after action t within the success threshold) and, with ``record``,
    ``arrays`` {group: [T, W, ...]} as described in the module doc.
    """
    import torch
    from tensordict import TensorDict

    W, T, dev = env.num_envs, int(steps), env.torch_device
    batch = GuardedEpisodes(env)  # also ORs each world's guard flags over the episode (batch.guard_flags)
    contact = torch.zeros(W, device=dev)
    pose = env.object_pose_t()  # [W, 7], a copy (gathered from state_0); re-read once per step below
    z0 = pose[:, 2]
    lift = torch.zeros(W, device=dev)
    exit_pos = torch.full((W, 3), float("nan"), device=dev)
    f_c = env.term_names.index("f_c")
    hit = torch.zeros(T, W, dtype=torch.bool, device=dev)
    arrays = {}
    if record:
        arrays = {name: torch.empty(T, W, n, device=dev) for name, (_, n) in env.layout.items()}
        arrays["action"] = torch.empty(T, W, env.num_actions, device=dev)
        arrays["object_pose"] = torch.empty(T, W, 7, device=dev)
        if env.sensor is not None:
            # recorded in the store's dtypes already: [T, W, P, 3] float32 would be GBs on the device
            for name, (shape, dtype) in vision_store_groups(env.cfg.cameras.num_points).items():
                arrays[name] = torch.empty(T, W, *shape, dtype=getattr(torch, dtype), device=dev)
    with torch.inference_mode():
        for t in range(T):
            obs = env.obs_t
            td = TensorDict({"policy": obs}, batch_size=[W], device=dev)
            actions = torch.empty(W, env.num_actions, device=dev)
            for sl, actor in policies:
                actions[sl] = actor(td[sl])
            if record:
                for name, (a, n) in env.layout.items():
                    arrays[name][t] = obs[:, a:a + n]
                arrays["object_pose"][t] = pose  # the state the action is taken in
                if env.sensor is not None:  # the clouds rendered from the state the action is taken in
                    for name in VISION_STORE_NAMES:
                        arrays[name][t] = env.obs_group(name)
            clean = batch.guard_flags == 0  # no guard reset yet
            applied = actions if acting is None else acting.act(env)
            if acting is not None and teacher_mix > 0:
                teacher = torch.rand((W, 1), generator=generator, device=dev) < teacher_mix
                applied = torch.where(teacher, actions, applied)
            if action_noise > 0:  # on what is applied: the acting policy's action where one acts
                noise = torch.randn(actions.shape, generator=generator, device=dev)
                applied = (applied + action_noise * noise).clamp_(-1.0, 1.0)
            _, _, _, ex = batch.step(applied)
            first = (ex["guard_flags"] != 0) & clean
            # the pose before this step: a guard reset has already moved the object back to a stored pose
            exit_pos = torch.where(first[:, None], pose[:, :3], exit_pos)
            contact += env.terms_t[:, f_c]
            if record:  # the label: what the policies asked for (as the env sanitises it), not the noise or the acting
                labelled = action_noise <= 0 and acting is None
                arrays["action"][t] = env.actions_t if labelled else actions.nan_to_num(0.0).clamp(-1.0, 1.0)
            pose = env.object_pose_t()  # state_0 re-read: the scene may swap its state buffers while stepping
            pos = pose[:, :3]
            hit[t] = batch.at_goal_now  # the step's at-goal test, done once (GuardedEpisodes)
            lift = torch.maximum(lift, pos[:, 2] - z0)
    broken = batch.broken
    return {"success": batch.success(), "success_before_guard": batch.success_before_guard(), "held": batch.held(),
            "broken": broken, "guard_flags": batch.guard_flags, "guard_object_pos": exit_pos, "contact_steps": contact, "max_lift": lift,
            "steps_at_goal": batch.steps_at_goal, "last_at_goal": batch.last_at_goal,
            "hit": hit & ~broken[None], "arrays": arrays}


def kept_worlds(r: dict, hit: np.ndarray, keep: str) -> np.ndarray:
    """[W] bool: the worlds of a ``run_batch`` result whose episode is kept (``RolloutConfig.keep``): the sticky
    success flag, and with "held" the object still at the goal after the last step too. ``hit``: r["hit"] on
    the host."""
    # The env's sticky flag also counts the reset state; a kept trajectory needs a hit at t >= 0.
    ok = r["success"].cpu().numpy() & hit.any(0)
    if keep == "held":
        ok &= r["held"].cpu().numpy()
    return ok


def trim_length(hit_w: np.ndarray, window: int) -> int:
    """Steps kept of a successful episode: up to min(last hit, first hit + window), inclusive."""
    idx = np.flatnonzero(hit_w)
    if len(idx) == 0:
        return 0
    return int(min(idx[-1], idx[0] + window)) + 1


def read_failed_poses(path: Path) -> dict:
    """``rollout_failed.json`` ({object id: {"teacher": sha256, "poses": [pose indices]}}), {} where there is none;
    a damaged one is a UgtError naming it."""
    path = Path(path)
    if not path.is_file():
        return {}
    fix = "delete it to retry every pose"
    failed = read_json(path, "rollout failed-poses file", fix)
    for oid, v in failed.items():
        if not (isinstance(v, dict) and isinstance(v.get("teacher"), str) and isinstance(v.get("poses"), list)
                and all(isinstance(i, int) and not isinstance(i, bool) for i in v["poses"])):
            raise UgtError(f"{path}: the entry of '{oid}' is not {{\"teacher\": sha256, \"poses\": [indices]}}; {fix}")
    return failed


def _store_config(cfg: RolloutConfig, env_cfg, acting: dict | None = None) -> dict:
    # What makes two runs' trajectories comparable; M and W may change between resumes.
    e = env_cfg.model_dump(mode="json")
    e.pop("device", None)
    e.pop("seed", None)
    # keep and action_noise are recorded only where they are not the defaults, so that stores written before
    # them resume as they were
    noise = {"action_noise": cfg.action_noise} if cfg.action_noise else {}
    if acting is not None:  # DAgger data: whole episodes of the acting policy, labelled by the teachers
        mix = {"teacher_mix": cfg.teacher_mix} if cfg.teacher_mix else {}
        return {"kind": "dagger_rollout", "acting": acting, **mix, **noise, "env": e}
    held = {"keep": "held"} if cfg.keep == "held" else {}
    return {"kind": "teacher_rollout", "trim_after_success": cfg.trim_after_success, **held, **noise, "env": e}


def acting_policy(spec: str, s_encoder=None, device: str = "cpu", v_encoder=None):
    """(policy, record) for ``ugt rollout --policy SPEC`` (``student:CKPT``, ``dagger:DIR``: eval's specs):
    the policy that acts in a DAgger rollout, and what the store records of it (spec and checkpoint hash).
    A vision-setting student acts on the partial clouds of its own cameras (``acting_cameras``)."""
    from ugt.evaluation.policies import make_policy

    policy = make_policy(spec, s_encoder, device, v_encoder)
    ck = policy.describe().get("checkpoint")
    return policy, {"policy": spec, "sha256": file_sha256(Path(ck)) if ck else None}


def acting_cameras(cfg: RolloutConfig, student, log=print) -> RolloutConfig:
    """The rollout config for a vision-setting acting student: the cameras on, as the student's stores were
    rendered (its distill.json's ``cameras``; rollout.cameras where it records none), so that it sees the clouds
    it was trained on and the DAgger store holds the vision groups its next round trains on beside them."""
    from ugt.config import validate
    from ugt.sim.cameras import CameraConfig

    cams, record = cfg.cameras, student.file.parent / "distill.json"
    if student.cameras is not None:  # max_worlds_per_render is a memory bound, not recorded: the rollout's own
        cams = validate(CameraConfig, {**student.cameras, "max_worlds_per_render": cfg.cameras.max_worlds_per_render},
                        f"{record} [cameras]", "re-run `ugt distill` to rewrite it")
    if cfg.vision and cams != cfg.cameras:
        log(f"rollout: the vision student renders the cameras of its stores ({record}), not rollout.cameras")
    return cfg.model_copy(update={"vision": True, "cameras": cams})


def rollout_teachers(library: Path | None, teachers_dir: Path, store: Path, cfg: RolloutConfig, *,
                     objects: Sequence[str] | None = None, env_objects: dict | None = None, progress=True,
                     log=print, acting=None) -> dict:
    """Fill ``store`` with up to M successful trajectories per object. Returns per-object counts.

    ``objects``: ids (default: every finished teacher under ``teachers_dir``). ``env_objects``:
    {id: EnvObject} whose ``poses`` are the rollout poses, instead of loading them from ``library``.
    ``acting``: (policy, record) from ``acting_policy``: DAgger data (the module doc): M episodes per object of
    that policy, labelled by the teachers, each kept whole unless the guard cut it (a vision student's rollout
    renders its cameras and stores the vision groups too).
    """
    driver, driver_record = acting if acting is not None else (None, None)
    if getattr(driver, "setting", "state") == "vision":
        cfg = acting_cameras(cfg, driver, log)
    from ugt.data.store import TrajectoryWriter
    from ugt.sim.env import objects_from_library

    teachers_dir = Path(teachers_dir)
    if objects is None:
        objects = sorted(p.name for p in teachers_dir.iterdir() if (p / "done.json").is_file()) \
            if teachers_dir.is_dir() else []
    if not objects:
        raise UgtError(f"no finished teachers under {teachers_dir}; train them with `ugt teach --out {teachers_dir}`")
    # every input (device, library, failed-poses file, the first teacher) is checked before the store is opened
    device = teacher_device(cfg.device)
    if env_objects:
        missing = [o for o in objects if o not in env_objects]
        if missing:
            raise UgtError(f"no env object given for {missing[0]}; pass one per object id")
    else:
        check_library_objects(library, objects, "rollout")
    M = cfg.trajectories_per_object
    kill_after = int(os.environ.get(_FAULT_KILL, "0"))
    failed_file = Path(store) / FAILED_POSES
    failed: dict[str, dict] = read_failed_poses(failed_file)
    added_total = 0
    writer = None
    summary: dict[str, dict] = {}
    try:
        for oid in objects:
            actor, tcfg, ck = load_policy(teachers_dir / oid, device, require_done=True)
            base = cfg.env or tcfg.env
            if base.vision and not cfg.vision:
                raise UgtError(f"{oid}: the rollout env (rollout.env, else the teacher's) has vision on but "
                               "rollout.vision is false; set rollout.vision: true (cameras in rollout.cameras)")
            # rollout.vision decides: a state-trained teacher's env has the cameras off
            vis = {"vision": True, "cameras": cfg.cameras} if cfg.vision else {}
            env_cfg = base.model_copy(update={"device": device, "seed": cfg.seed, **vis})
            conf = _store_config(cfg, env_cfg, driver_record)
            if writer is None:  # opened with the first teacher's env: one store holds one env setting
                groups = store_groups(cfg.vision, cfg.cameras.num_points)
                writer = TrajectoryWriter(store, conf, groups, chunk_steps=cfg.chunk_steps)
            elif conf != writer.config:
                raise UgtError(f"teacher {teachers_dir / oid} was trained with another env config than "
                               f"{objects[0]}'s; roll it out into another --store")
            stored = writer.stored().get(oid, set())
            have = len(stored)
            if have >= M:
                summary[oid] = {"trajectories": have, "new": 0, "episodes_run": 0, "complete": True}
                continue
            obj = env_objects[oid] if env_objects else objects_from_library(Path(library), [oid], "rollout")[0]
            W = min(cfg.worlds, max(1, len(obj.poses)))
            env = pose_env([obj], [0] * W, env_cfg)
            teacher_hash = file_sha256(ck)
            # a DAgger rollout's lost poses are the acting policy's too: keyed by both checkpoints
            run_key = teacher_hash if driver is None else f"{teacher_hash}+{driver_record['sha256']}"
            if failed.get(oid, {}).get("teacher") != run_key:  # another checkpoint failed those poses
                failed[oid] = {"teacher": run_key, "poses": []}
            lost = set(failed[oid]["poses"])
            pending = [i for i in range(len(obj.poses)) if i not in stored and i not in lost]
            new = run = 0
            T = env_cfg.episode_length
            gen = None
            # one stream per object for the noise and the teacher mix, seeded by rollout.seed
            if cfg.action_noise > 0 or (cfg.teacher_mix > 0 and driver is not None):
                import torch

                gen = torch.Generator(device=env.torch_device)
                gen.manual_seed(cfg.seed)
            if driver is not None:
                driver.bind(env)
            acting_won = 0
            while have < M and pending:
                batch, pending = pending[:W], pending[W:]
                idx = batch + [batch[-1]] * (W - len(batch))  # pad; the padding worlds are ignored
                env.reset_to(idx)
                r = run_batch(env, [(slice(0, W), actor)], T, record=True, action_noise=cfg.action_noise,
                              generator=gen, acting=driver, teacher_mix=cfg.teacher_mix)
                run += len(batch)
                hit = r["hit"].cpu().numpy()
                if driver is None:
                    ok = kept_worlds(r, hit, cfg.keep)[:len(batch)]
                else:  # every episode the guard did not cut, whole
                    ok = ~r["broken"].cpu().numpy()[:len(batch)]
                    acting_won += int(r["success"].cpu().numpy()[:len(batch)].sum())
                if progress:
                    log(f"rollout {oid}: {have + min(int(ok.sum()), M - have)}/{M} kept after {run} episodes")
                now_lost = {int(i) for i, good in zip(batch, ok[:len(batch)]) if not good}
                if now_lost:  # after the batch: a kill before this line re-runs the batch, never skips a success
                    lost |= now_lost
                    failed[oid]["poses"] = sorted(lost)
                    atomic_write_text(failed_file, json.dumps(failed))
                if not ok.any():
                    continue
                host = {k: v.cpu().numpy() for k, v in r["arrays"].items()}
                for w in np.flatnonzero(ok):
                    L = T if driver is not None else trim_length(hit[:, w], cfg.trim_after_success)
                    writer.add_episode(oid, int(idx[w]), {k: v[:L, w] for k, v in host.items()}, teacher_hash)
                    have += 1
                    new += 1
                    added_total += 1
                    if kill_after and added_total >= kill_after:
                        os.kill(os.getpid(), signal.SIGKILL)  # fault injection: die mid-chunk, no cleanup
                    if have >= M:
                        break
            complete = have >= M
            summary[oid] = {"trajectories": have, "new": new, "episodes_run": run, "complete": complete,
                            "success_rate_run": round(new / run, 4) if run else None,
                            "failed_poses": len(lost)}
            if driver is not None:  # new / run is not a success rate here: the acting policy's own success is
                del summary[oid]["success_rate_run"]
                summary[oid]["acting_success_rate_run"] = round(acting_won / run, 4) if run else None
            if not complete and driver is not None:
                log(f"rollout: {oid}: only {have} of {M} DAgger episodes from its {len(obj.poses)} rollout poses "
                    f"({len(lost)} cut by the guard and not retried, see {failed_file.name}); generate more rollout "
                    "poses (`ugt poses`) or lower trajectories_per_object")
            elif not complete:
                log(f"rollout: {oid}: only {have} of {M} successful trajectories from its {len(obj.poses)} rollout "
                    f"poses ({new} of {run} episodes this run succeeded; {len(lost)} poses failed "
                    f"and are not retried, see {failed_file.name}); train the teacher longer, generate more "
                    "rollout poses (`ugt poses`) or lower trajectories_per_object")
            del env
    finally:
        if writer is not None:
            writer.close()
    return summary

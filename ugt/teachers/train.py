"""Train one PPO teacher per object with rsl-rl-lib's OnPolicyRunner (resumable, sharded by rank).

A teacher folder ``OUT/<object_id>/`` holds:
  config.json        the TeachConfig it was trained with (eval and rollout rebuild the env from it)
  events.out.*       rsl-rl's TensorBoard log (losses, reward, success, fps)
  model_<it>.pt      rsl-rl checkpoints (``runner.save`` format; ``it`` = index of the last finished
                     iteration, so model_<it> holds it + 1 iterations); written to a tmp name and
                     ``os.replace``d, so a kill never leaves a torn file; only the newest few are kept
  done.json          written once the configured iterations are reached; a run over a list skips it

Resume loads the newest checkpoint and continues to ``iterations``: the number of PPO updates a
teacher gets does not depend on where it was killed.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import time
from pathlib import Path
from typing import Sequence

from ugt import UgtError, stack_versions
from ugt.devices import matmul_precision, resolve_device
from ugt.io import atomic_torch_save, atomic_write_json, load_torch, read_json, saved_state_fits
from ugt.teachers.config import TeachConfig
from ugt.teachers.stop import GracefulStop, TeachingStopped

CKPT = re.compile(r"^model_(\d+)\.pt$")
DONE = "done.json"
CONFIG = "config.json"
OBS_DIM = 272
NUM_ACTIONS = 24
# Fields that change what a checkpoint means; a resume with other values would mix two trainings.
_IDENTITY = ("model", "ppo", "num_steps_per_env", "env")


# ------------------------------------------------------------------------------------------- devices

teacher_device = resolve_device  # cpu | cuda[:N] | auto; LOCAL_RANK under torchrun (ugt.devices)


def env_config(cfg: TeachConfig, device: str):
    """The teacher's env config with the run's device and seed."""
    return cfg.env.model_copy(update={"device": device, "seed": cfg.seed})


# ------------------------------------------------------------------------------------------ rsl-rl cfg

def runner_cfg(cfg: TeachConfig) -> dict:
    """The OnPolicyRunner train_cfg dict (rsl-rl-lib 5.x keys)."""
    m = cfg.model
    mlp = {"class_name": "rsl_rl.models.MLPModel", "hidden_dims": list(m.hidden_dims), "activation": m.activation,
           "obs_normalization": m.obs_normalization}
    actor = {**mlp, "distribution_cfg": {"class_name": "rsl_rl.modules.GaussianDistribution", "init_std": m.init_std}}
    return {
        "num_steps_per_env": cfg.num_steps_per_env,
        "save_interval": cfg.checkpoint_every,
        "obs_groups": {"actor": ["policy"], "critic": ["policy"]},
        "algorithm": {"class_name": "rsl_rl.algorithms.PPO", **cfg.ppo.model_dump()},
        "actor": actor,
        "critic": mlp,
        "multi_gpu": None,
        "logger": "tensorboard",
        "check_for_nan": True,
    }


def make_actor(cfg: TeachConfig, device: str):
    """An actor MLPModel shaped like the teacher's (for loading a checkpoint without an env)."""
    import torch
    from rsl_rl.models import MLPModel
    from tensordict import TensorDict

    c = runner_cfg(cfg)["actor"]
    kw = {k: v for k, v in c.items() if k != "class_name"}
    obs = TensorDict({"policy": torch.zeros(1, OBS_DIM)}, batch_size=[1])
    return MLPModel(obs, {"actor": ["policy"]}, "actor", NUM_ACTIONS, **kw).to(device)


# --------------------------------------------------------------------------------------- checkpoints

def checkpoints(folder: Path) -> list[tuple[int, Path]]:
    """(it, path) of every complete checkpoint, oldest first."""
    if not folder.is_dir():
        return []
    out = [(int(m.group(1)), p) for p in folder.iterdir() if (m := CKPT.match(p.name))]
    return sorted(out)


def newest_checkpoint(folder: Path) -> Path | None:
    c = checkpoints(Path(folder))
    return c[-1][1] if c else None


def save_checkpoint(state: dict, path: Path, keep: int) -> None:
    """Save atomically, then delete all but the newest ``keep``."""
    path = Path(path)
    atomic_torch_save(path, state)
    for _, old in checkpoints(path.parent)[:-keep]:
        old.unlink(missing_ok=True)


CALLS = "calls.jsonl"  # one line per call that trained the teacher: done.json covers only the finishing call


def append_call(folder: Path, record: dict, signal_name: str | None) -> None:
    """Append this call's part of a teacher's training (its iterations, seconds and loop split) to calls.jsonl,
    so that a run resumed over several calls (a GPU lease's) keeps every call's figures. A line torn by a kill
    is skipped by ``read_calls``."""
    keys = ("iterations", "iterations_this_run", "resumed_from", "seconds", "train_seconds", "batched_update",
            "loop_split_s", "setup_s", "lockstep_iterations", "together", "worlds", "device")
    line = json.dumps({**{k: record.get(k) for k in keys}, "stopped_by_signal": signal_name}, sort_keys=True)
    path = folder / CALLS
    # after a torn last line, start on a new one: appended to the torn text, this record would be lost with it
    torn = path.is_file() and path.stat().st_size > 0 and not path.read_bytes().endswith(b"\n")
    with open(path, "a") as f:
        f.write(("\n" if torn else "") + line + "\n")


def read_calls(folder: Path) -> list[dict]:
    """calls.jsonl's records, oldest first (unreadable lines skipped); [] where there is none."""
    p = Path(folder) / CALLS
    if not p.is_file():
        return []
    out = []
    for line in p.read_text().splitlines():
        try:
            rec = json.loads(line)
        except ValueError:
            continue
        if isinstance(rec, dict):
            out.append(rec)
    return out


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def write_json(path: Path, data) -> None:
    atomic_write_json(path, data, sort_keys=True)


def read_done(folder: Path) -> dict | None:
    p = Path(folder) / DONE
    if not p.is_file():
        return None
    try:
        done = json.loads(p.read_text())
    except ValueError:
        return None  # a torn marker counts as unfinished; training resumes from the checkpoint
    return done if isinstance(done, dict) else None


def is_done(folder: Path, cfg: TeachConfig) -> bool:
    """Finished: done.json holds the configured iterations, or the configured time budget was spent."""
    return done_enough(read_done(folder), cfg)


def done_enough(done: dict | None, cfg: TeachConfig) -> bool:
    if done is None:
        return False
    try:
        if int(done.get("iterations", 0)) >= cfg.iterations:
            return True
        spent = done.get("train_seconds")
        return cfg.max_minutes is not None and spent is not None and float(spent) >= 60.0 * cfg.max_minutes
    except (TypeError, ValueError):
        return False  # a damaged marker counts as unfinished, as a torn one does


def check_folder(folder: Path, cfg: TeachConfig) -> None:
    """A UgtError if ``folder`` holds checkpoints of a teacher trained with other identity fields (reads only)."""
    folder = Path(folder)
    new = cfg.model_dump(mode="json")
    path = folder / CONFIG
    if path.is_file() and checkpoints(folder):
        old = read_json(path, "teacher config", f"delete the folder {folder} and re-run to retrain it")
        for key in _IDENTITY:
            a, b = dict(old.get(key) or {}) if key == "env" else old.get(key), new[key]
            if key == "env":
                a = {k: v for k, v in a.items() if k not in ("device", "seed")}
                b = {k: v for k, v in b.items() if k not in ("device", "seed")}
            if a != b:
                raise UgtError(f"{folder} holds a teacher trained with another '{key}' config; "
                               f"use another --out, or delete that folder to retrain")


def prepare_folder(folder: Path, cfg: TeachConfig) -> None:
    """Create the teacher folder, drop tmp leftovers of a kill, and check/record the config."""
    check_folder(folder, cfg)
    folder.mkdir(parents=True, exist_ok=True)
    for p in folder.glob(".*.tmp"):
        p.unlink(missing_ok=True)
    write_json(folder / CONFIG, cfg.model_dump(mode="json"))


def _retrain_fix(folder: Path) -> str:
    folder = Path(folder)
    return (f"delete the folder {folder} and re-train it with "
            f"`ugt teach --objects {folder.name} --out {folder.parent}`")


def _checkpoint_fix(ck: Path) -> str:
    return f"delete it to fall back to an older checkpoint, or {_retrain_fix(Path(ck).parent)}"


def load_teacher_config(folder: Path) -> TeachConfig:
    from ugt.config import validate

    path = Path(folder) / CONFIG
    if not path.is_file():
        raise UgtError(f"{folder} is not a teacher folder ({CONFIG} missing); pass the --out of `ugt teach`")
    fix = _retrain_fix(folder)
    data = read_json(path, "teacher config", fix)
    return validate(TeachConfig, data, str(path), fix)


def load_checkpoint(ck: Path, device: str = "cpu", keys: Sequence[str] = ("actor_state_dict",)) -> dict:
    """A teacher checkpoint's dict (``runner.save`` format), or a UgtError naming the file where it is missing,
    truncated, not a torch file or lacks one of ``keys``."""
    ck = Path(ck)
    return load_torch(ck, "teacher checkpoint", _checkpoint_fix(ck), keys, map_location=device, weights_only=False)


def weights_fit(ck: Path, what: str = "actor", network: str | None = None):
    """A failed ``load_state_dict`` (or rsl-rl's ``alg.load``) of checkpoint ``ck`` inside the block becomes a
    UgtError naming it: its weights do not fit ``network`` (default: the one its folder's config.json describes)."""
    network = network or f"the network of {Path(ck).parent / CONFIG}"
    return saved_state_fits(ck, f"its {what} weights do not fit {network}", _checkpoint_fix(ck))


def load_into(module, state_dict, ck: Path, what: str = "actor", network: str | None = None) -> None:
    """``module.load_state_dict(state_dict)``, or a UgtError naming ``ck`` (``weights_fit``)."""
    with weights_fit(ck, what, network):
        module.load_state_dict(state_dict)


def checkpoint_progress(state: dict, ck: Path) -> tuple[int, float]:
    """(iterations completed, training seconds so far) recorded in a loaded checkpoint."""
    infos = state.get("infos")
    infos = infos if isinstance(infos, dict) else {}
    try:
        return int(infos.get("completed", int(state["iter"]) + 1)), float(infos.get("train_seconds", 0.0))
    except (KeyError, TypeError, ValueError):
        raise UgtError(f"{ck}: this teacher checkpoint has no valid iteration count; {_checkpoint_fix(ck)}") from None


_RESUME_KEYS = ("actor_state_dict", "critic_state_dict", "optimizer_state_dict", "iter")


def resume_state(folder: Path, cfg: TeachConfig, device: str) -> tuple[Path | None, dict | None]:
    """(newest checkpoint, its loaded dict) of a teacher to resume, checked before anything is written: the
    folder's config.json has the same identity fields, the checkpoint loads, has what a resume needs and its
    actor fits ``cfg``'s network. (None, None) without a checkpoint."""
    check_folder(folder, cfg)
    ck = newest_checkpoint(folder)
    if ck is None:
        return None, None
    state = load_checkpoint(ck, device, _RESUME_KEYS)
    load_into(make_actor(cfg, "cpu"), state["actor_state_dict"], ck, network="this run's teach.model network")
    checkpoint_progress(state, ck)
    return ck, state


def load_policy(folder: Path, device: str, require_done: bool = False):
    """(actor in eval mode, its TeachConfig, checkpoint path). ``actor(obs)`` gives the mean action."""
    folder = Path(folder)
    cfg = load_teacher_config(folder)
    ck = newest_checkpoint(folder)
    if ck is None:
        raise UgtError(f"{folder} has no checkpoint (model_<it>.pt); train it with `ugt teach` first")
    if require_done and not is_done(folder, cfg):
        raise UgtError(f"teacher {folder} is unfinished ({ck.name} of {cfg.iterations} iterations); "
                       "finish it with `ugt teach` (it resumes) before rollout")
    state = load_checkpoint(ck, device)
    actor = make_actor(cfg, device)
    load_into(actor, state["actor_state_dict"], ck)
    actor.eval()
    return actor, cfg, ck


def check_library_objects(library: Path | None, object_ids: Sequence[str], pose_use: str) -> None:
    """A UgtError (one line) unless ``library`` is an object library holding every id with stored poses for
    ``pose_use``: checked before a stage creates its output."""
    from ugt.assets.library import load_library
    from ugt.sim.env import NO_LIBRARY
    from ugt.sim.poses import load_poses

    if library is None:
        raise UgtError(NO_LIBRARY)
    lib = load_library(Path(library))
    for oid in object_ids:
        lib[oid]  # an unknown id: one line naming the library (every id before any poses)
    for oid in object_ids:
        if len(load_poses(Path(library), oid, pose_use)) == 0:
            raise UgtError(f"{library}: object '{oid}' has no stored {pose_use} poses; run `ugt poses --library "
                           f"{library}`")


# -------------------------------------------------------------------------------------------- runner

def _make_runner(venv, cfg: TeachConfig, folder: Path, device: str):
    from rsl_rl.runners import OnPolicyRunner

    class _Runner(OnPolicyRunner):
        """OnPolicyRunner with atomic, pruned checkpoints, captured losses and no process group.

        Teachers are independent: under torchrun each rank trains its own objects, so rsl-rl's
        gradient all-reduce (which it switches on from WORLD_SIZE) must stay off.
        """

        def _configure_multi_gpu(self) -> None:
            self.gpu_world_size, self.is_distributed = 1, False
            self.gpu_local_rank = self.gpu_global_rank = 0
            self.cfg["multi_gpu"] = None

        def save(self, path: str, infos: dict | None = None) -> None:
            state = self.alg.save()
            state["iter"] = self.current_learning_iteration
            # learn() sets current_learning_iteration to the index of the iteration just finished.
            state["infos"] = {**(infos or {}), "completed": self.current_learning_iteration + 1}
            save_checkpoint(state, Path(path), cfg.keep_checkpoints)

    runner = _Runner(venv, runner_cfg(cfg), log_dir=str(folder), device=device)
    runner.logger.git_status_repos = []  # config.json records the run; no git diff copy per object
    runner.losses = []
    runner.stop = None  # a GracefulStop: after the update it has seen a signal in, checkpoint and stop
    runner.next_it = 0  # the index of the iteration whose update runs next (set by _resume)
    update = runner.alg.update

    def _update():
        d = update()
        runner.losses.append(d)
        it, runner.next_it = runner.next_it, runner.next_it + 1
        if runner.stop is not None and runner.stop.requested:
            runner.current_learning_iteration = it  # what learn() would set next; save() records it
            runner.save(str(folder / f"model_{it}.pt"))
            raise runner.stop.stopped(f"{folder.name} at {it + 1} iterations")
        return d

    runner.alg.update = _update
    return runner


def _resume(runner, ck: Path | None, state: dict | None) -> int:
    """Load a checkpoint (``resume_state``) into the runner (as ``runner.load`` would); return how many
    iterations it holds."""
    if ck is None:
        return 0
    with weights_fit(ck, "actor, critic or optimizer"):
        runner.alg.load(state, None, True)
    completed, _ = checkpoint_progress(state, ck)
    runner.current_learning_iteration = runner.next_it = completed  # the next iteration's index
    return completed


def train_teacher(library: Path | None, object_id: str, cfg: TeachConfig, out_dir: Path, *,
                  env_object=None, stop_after: int | None = None, require_resume: bool = False) -> dict:
    """Train (or resume, or skip if done) the teacher of one object. Returns its summary.

    ``env_object``: an EnvObject to use instead of loading ``object_id`` from ``library`` (tests).
    ``stop_after``: run at most this many iterations in this call (a time-boxed job, or a test's "kill").
    """
    import torch

    from ugt.sim.env import GraspEnv, stage_objects
    from ugt.sim.vecenv import GraspVecEnv

    folder = Path(out_dir) / object_id
    done = read_done(folder)
    if done_enough(done, cfg):
        return {**done, "skipped": True}
    # A time budget needs the lockstep loop, which checks the clock per update; so does logger none, since
    # rsl-rl's runner writes its checkpoints only through its log writer.
    if cfg.max_minutes is not None or cfg.logger == "none":
        from ugt.teachers.multi import train_teachers_together

        return train_teachers_together(library, [object_id], cfg, out_dir, require_resume=require_resume,
                                       env_objects=None if env_object is None else [env_object],
                                       stop_after=stop_after)[object_id]
    if require_resume and not checkpoints(folder):
        raise UgtError(f"--resume: {folder} has no checkpoint to resume from; drop --resume to start it")
    # every input (device, object, checkpoint) is checked before the folder is created or written
    device = teacher_device(cfg.device)
    obj = stage_objects(library, [object_id], "train", None if env_object is None else [env_object])[0]
    ck, state = resume_state(folder, cfg, device)
    prepare_folder(folder, cfg)
    torch.manual_seed(cfg.seed)  # same init for every object: differences come from data, not luck
    env = GraspEnv([obj], [0] * cfg.worlds, env_config(cfg, device))
    venv = GraspVecEnv(env, success_every=cfg.num_steps_per_env)
    tdev = str(env.torch_device)
    runner = _make_runner(venv, cfg, folder, tdev)
    completed = _resume(runner, ck, state)
    del state
    todo = max(0, cfg.iterations - completed)
    if stop_after is not None:
        todo = min(todo, max(0, int(stop_after)))
    t0, started = time.perf_counter(), completed

    def this_call(done_at: int) -> dict:  # this call's part of the training, as calls.jsonl keeps it
        return {"iterations": done_at, "iterations_this_run": done_at - started, "resumed_from": started,
                "seconds": round(time.perf_counter() - t0, 3), "together": 1, "worlds": cfg.worlds, "device": tdev}

    if todo:
        with GracefulStop() as runner.stop:  # a TERM or Ctrl-C: checkpoint after this iteration's update, stop
            try:
                runner.learn(todo, init_at_random_ep_len=cfg.random_episode_start)  # resumed runs too (multi.stagger_episode_starts)
            except TeachingStopped:  # this call's part still goes on record, as the lockstep loop's does
                append_call(folder, this_call(runner.next_it), runner.stop.name)
                raise
            finally:
                if runner.logger.writer is not None:
                    runner.logger.writer.close()  # rsl-rl only stops its own writer classes; flush TensorBoard's
    seconds = time.perf_counter() - t0
    completed += todo
    steps = todo * cfg.num_steps_per_env * cfg.worlds
    last = runner.losses[-1] if runner.losses else {}
    summary = {
        "object_id": object_id, "iterations": completed, "target_iterations": cfg.iterations,
        "iterations_this_run": todo, "resumed_from": completed - todo, "seconds": round(seconds, 3),
        "env_steps": completed * cfg.num_steps_per_env * cfg.worlds, "env_steps_this_run": steps,
        "env_steps_per_s": round(steps / seconds, 2) if seconds > 0 else None,  # this run's
        "losses": last, "losses_finite": all(math.isfinite(v) for d in runner.losses for v in d.values()),
        "checkpoint": newest_checkpoint(folder).name if newest_checkpoint(folder) else None,
        "device": tdev, "worlds": cfg.worlds, "versions": stack_versions(),
    }
    if todo:
        append_call(folder, {**this_call(completed), "seconds": summary["seconds"]}, None)
    if completed >= cfg.iterations:
        write_json(folder / DONE, summary)
    return summary


# ------------------------------------------------------------------------------------------- sharding

def shard(objects: Sequence[str], rank: int | None = None, world_size: int | None = None) -> list[str]:
    """This rank's objects: ``objects[rank::world_size]`` (RANK / WORLD_SIZE from torchrun by default)."""
    rank = int(os.environ.get("RANK", "0")) if rank is None else int(rank)
    world_size = int(os.environ.get("WORLD_SIZE", "1")) if world_size is None else int(world_size)
    if world_size < 1 or not 0 <= rank < world_size:
        raise UgtError(f"RANK={rank} / WORLD_SIZE={world_size} is not a valid shard; launch with torchrun "
                       "or unset both")
    return list(objects)[rank::world_size]


def train_teachers(library: Path | None, object_ids: Sequence[str], cfg: TeachConfig, out_dir: Path, *,
                   env_objects: dict | None = None, rank: int | None = None, world_size: int | None = None,
                   require_resume: bool = False, stop_after: int | None = None, log=print) -> dict:
    """Train this rank's shard of ``object_ids``: finished ones are skipped, unfinished ones resumed.

    With ``cfg.together = K > 1`` the shard is trained K objects at a time in one env (multi.py).
    Returns ``{object_id: summary}``.
    """
    mine = shard(object_ids, rank, world_size)
    out = Path(out_dir)
    teacher_device(cfg.device)  # a bad --device or a missing GPU: one line before any folder is made
    results: dict[str, dict] = {}
    todo = []
    for oid in mine:
        if is_done(out / oid, cfg):
            results[oid] = {**read_done(out / oid), "skipped": True}
        else:
            todo.append(oid)
    if todo and not env_objects:
        check_library_objects(library, todo, "train")  # every id and its poses, before the first teacher trains
    log(f"teach: {len(mine)} objects on this rank ({len(results)} done, {len(todo)} to train), "
        f"{cfg.iterations} iterations x {cfg.num_steps_per_env} steps x {cfg.worlds} worlds each")
    # TF32 for the teachers' networks (TeachConfig.tf32) while they train: a pipeline's later stages keep theirs
    with matmul_precision("high" if cfg.tf32 else "highest"):
        if cfg.together > 1 or cfg.max_minutes is not None:
            from ugt.teachers.multi import train_teachers_together

            for i in range(0, len(todo), cfg.together):
                group = todo[i:i + cfg.together]
                objs = [env_objects[o] for o in group] if env_objects else None
                results.update(train_teachers_together(library, group, cfg, out, env_objects=objs,
                                                       stop_after=stop_after, require_resume=require_resume))
                res = [results[o] for o in group]
                log(f"teach: trained {i + len(group)}/{len(todo)} (this group: "
                    f"{sum(done_enough(r, cfg) for r in res)}/{len(group)} finished)")
        else:
            for i, oid in enumerate(todo):
                results[oid] = train_teacher(library, oid, cfg, out, stop_after=stop_after,
                                             require_resume=require_resume,
                                             env_object=env_objects[oid] if env_objects else None)
                log(f"teach: {oid} at {results[oid]['iterations']}/{cfg.iterations} iterations "
                    f"({i + 1}/{len(todo)})")
    return results

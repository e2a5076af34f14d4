"""K teachers at once: K objects x N worlds in one GraspEnv, K independent rsl-rl PPO instances.

Each PPO (its own actor, critic, optimizer and rollout storage, built by rsl-rl's
``PPO.construct_algorithm``) sees only its slice ``[k*N, (k+1)*N)`` of the worlds. One env step
serves all K: act per slice -> one ``env.step`` -> ``process_env_step`` per slice; every
``num_steps_per_env`` steps each PPO computes returns and updates. Only this lockstep loop is ours.

The point is throughput: one big Newton model keeps the GPU busy where one teacher of N worlds
would not, so K teachers cost less than K x one teacher. Checkpoints, TensorBoard logs and
done.json are per object and in the same format as ``train_teacher`` (eval and rollout do not care
how a teacher was trained). Teachers that resume at different iteration counts are fine: one that
reaches ``iterations`` first stops updating and its worlds run its mean action until the rest finish.
"""

from __future__ import annotations

import copy
import math
import time
from pathlib import Path
from typing import Sequence

import numpy as np

from ugt import UgtError, stack_versions
from ugt.gpu_timer import StepTimer
from ugt.teachers.batched import compact_state
from ugt.teachers.config import TeachConfig
from ugt.teachers.stop import GracefulStop
from ugt.teachers.train import (DONE, NUM_ACTIONS, append_call, checkpoint_progress, checkpoints, env_config,
                                newest_checkpoint, prepare_folder, done_enough, read_done, resume_state, runner_cfg,
                                save_checkpoint, teacher_device, weights_fit, write_json)


class EpisodeSums:
    """rsl-rl ``Logger.process_env_step`` for the K loggers of the lockstep loop at once, without host reads.

    Per teacher and step, rsl-rl's logger accumulates episode returns and lengths and copies the ended ones
    to the host (two synchronisations each): 2K per env step. Here the sums of all W worlds live in one
    buffer, each teacher's ended returns and lengths add up on the device, and ``flush`` (once per iteration)
    hands each logger its window's mean return and length, once per episode that ended in it (rsl-rl's
    100-episode means then weigh windows by their episodes), and the window's success rate. The episode
    counts are the env's own (``pop_episode_stats``).

    The reward terms too: each step's [K, terms] means add up on the device, and ``flush`` writes each
    teacher's window mean (what rsl-rl's logger makes of per-step extras: the mean of the step means) with
    the success rate, from the same host read. Handed to the loggers as per-step extras, the terms cost each
    teacher's log a torch.cat per term and step and a synchronisation per term (16 teachers: about 1,600
    small launches and 200 waits an iteration; session 18's log and checkpoint took 0.13 s of 1.7).
    """

    def __init__(self, num_teachers: int, worlds_per_teacher: int, device, term_names=()):
        import torch

        self.K, self.N = int(num_teachers), int(worlds_per_teacher)
        self.ret = torch.zeros(self.K * self.N, device=device)
        self.len = torch.zeros(self.K * self.N, device=device)
        self.ended = torch.zeros(2, self.K, device=device)  # rows: return sum, length sum of ended episodes
        self.term_names = [f"/reward/{n}" for n in term_names]
        self.terms = torch.zeros(len(self.term_names), self.K, device=device)  # summed step means, per teacher
        self.term_steps = 0

    def step(self, active, rewards, dones, term_means=None) -> None:
        """``term_means`` [K, terms]: this step's mean reward terms per teacher (in ``term_names`` order)."""
        if term_means is not None:
            self.terms += term_means.T
            self.term_steps += 1
        self.ret += rewards
        self.len += 1
        d = (dones > 0).to(self.ret.dtype)
        self.ended[0] += (self.ret * d).view(self.K, self.N).sum(1)
        self.ended[1] += (self.len * d).view(self.K, self.N).sum(1)
        self.ret *= 1.0 - d
        self.len *= 1.0 - d

    def flush(self, loggers, active, ended, won, its) -> None:
        """``ended``, ``won`` [K]: each teacher's ended and successful episodes of the window (the env's
        ``pop_episode_stats`` summed per teacher); ``its``: each teacher's iteration, the step of its scalars."""
        import torch

        counts = torch.stack([c.reshape(self.K).to(self.ended.dtype) for c in (ended, won)])
        rows = torch.cat([self.ended, counts, self.terms]).tolist()  # one host read
        self.ended.zero_()
        self.terms.zero_()
        steps, self.term_steps = self.term_steps, 0
        for k in active:
            r, n, count, wins = (row[k] for row in rows[:4])
            lg = loggers[k]
            if lg.writer is None:
                continue
            if steps:  # none where the loop passed no terms
                for name, row in zip(self.term_names, rows[4:]):
                    lg.writer.add_scalar(name, row[k] / steps, its[k])
            if count:
                c = int(count)
                lg.rewbuffer.extend([r / count] * min(c, lg.rewbuffer.maxlen))
                lg.lenbuffer.extend([n / count] * min(c, lg.lenbuffer.maxlen))
                lg.writer.add_scalar("/success", wins / count, its[k])


def _batched(algs):
    """A BatchedPPO for these teachers, or None (printing why) where it cannot take them."""
    from ugt.teachers.batched import BatchedPPO, supported

    why = supported(algs)
    if why is None:
        try:
            return BatchedPPO(algs)
        except ValueError as exc:
            why = str(exc)
    print(f"teach: separate rsl-rl updates ({why})", flush=True)
    return None


def _action_std(alg):
    """The actor's action std for the log (rsl-rl's ``output_std`` needs a forward of rsl-rl's own act)."""
    d = alg.actor.distribution
    if getattr(d, "std_type", None) == "scalar":
        return d.std_param.detach().clamp(d.std_range[0], d.std_range[1])
    return alg.get_policy().output_std


class SliceEnv:
    """What ``PPO.construct_algorithm`` reads from an env: the size of one teacher's slice."""

    def __init__(self, num_envs: int, device):
        self.num_envs = num_envs
        self.num_actions = NUM_ACTIONS
        self.device = device
        self.cfg = {}


def stagger_episode_starts(env) -> None:
    """Start each world's first episode at a random step of [0, T) (rsl-rl's init_at_random_ep_len), so that
    every PPO batch mixes episode phases. Done at the start of every training call, a resumed one included: its
    env is new, and with all worlds at step 0 no episode ends for T steps. Session 17's teachers, resumed at
    iteration 242 without it, logged no success for about 12 iterations and took about 20 to climb back."""
    import torch

    env.progress_t.copy_(torch.randint_like(env.progress_t, high=int(env.max_episode_length)))


def train_teachers_together(library: Path | None, object_ids: Sequence[str], cfg: TeachConfig, out_dir: Path, *,
                            env_objects=None, stop_after: int | None = None, require_resume: bool = False,
                            return_algs: bool = False) -> dict:
    """Train the teachers of ``object_ids`` together (cfg.worlds worlds each). Returns {object_id: summary}.

    Done objects are skipped; the rest resume from their newest checkpoints. ``stop_after`` bounds the
    lockstep iterations of this call; ``return_algs`` adds the PPO objects under "_algs" (tests).
    """
    import torch
    from rsl_rl.algorithms import PPO
    from rsl_rl.utils.logger import Logger
    from tensordict import TensorDict

    from ugt.sim.env import GraspEnv, stage_objects

    t_call = time.perf_counter()  # what a call spends before its loop (setup_s): a lease pays it on every call
    out = Path(out_dir)
    results: dict[str, dict] = {}
    ids, objs = [], []
    given = list(env_objects) if env_objects is not None else None
    if given is not None and len(given) != len(object_ids):
        raise UgtError(f"{len(given)} env objects given for {len(object_ids)} object ids; pass one per id")
    for i, oid in enumerate(object_ids):
        done = read_done(out / oid)
        if done_enough(done, cfg):
            results[oid] = {**done, "skipped": True}
            continue
        if require_resume and not checkpoints(out / oid):
            raise UgtError(f"--resume: {out / oid} has no checkpoint to resume from; drop --resume to start it")
        ids.append(oid)
        if given is not None:
            objs.append(given[i])
    if not ids:
        return results
    # every input (device, objects, checkpoints) is checked before a teacher folder is created or written
    device = teacher_device(cfg.device)
    objs = stage_objects(library, ids, "train", objs if given is not None else None)
    # (checkpoint, state on the host: alg.load copies it to the device) or (None, None)
    resume = {oid: resume_state(out / oid, cfg, "cpu") for oid in ids}
    for oid in ids:
        prepare_folder(out / oid, cfg)
    setup = {"objects_and_checkpoints": time.perf_counter() - t_call}

    K, N = len(ids), cfg.worlds
    t0 = time.perf_counter()
    env = GraspEnv(objs, np.repeat(np.arange(K), N), env_config(cfg, device))
    setup["env_build"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    tdev = str(env.torch_device)
    W = env.num_envs
    slices = [slice(k * N, (k + 1) * N) for k in range(K)]

    def observe():
        # A copy: rsl-rl keeps the act() observation until process_env_step (see ugt.sim.vecenv.GraspVecEnv.get_observations).
        return TensorDict({"policy": env.obs_t.clone()}, batch_size=[W], device=env.torch_device)

    obs = observe()
    algs, loggers, completed, started, spent_before = [], [], [], [], []
    base = runner_cfg(cfg)
    for k, oid in enumerate(ids):
        torch.manual_seed(cfg.seed)  # every teacher starts from the same init, as one-by-one training does
        c = copy.deepcopy(base)
        alg = PPO.construct_algorithm(obs[slices[k]], SliceEnv(N, env.torch_device), c, tdev)
        ck, state = resume.pop(oid)
        n, sec = 0, 0.0
        if ck is not None:
            with weights_fit(ck, "actor, critic or optimizer"):
                alg.load(state, None, True)
            n, sec = checkpoint_progress(state, ck)
        del state
        lg = Logger(log_dir=str(out / oid), cfg=c, env_cfg=env.cfg.model_dump(), num_envs=N, is_distributed=False,
                    gpu_world_size=1, gpu_global_rank=0, device=tdev)
        lg.git_status_repos = []  # no git diff of site-packages per object
        if cfg.logger != "none":  # none: no writer, so no TensorBoard files and no console table
            lg.init_logging_writer()
        alg.train_mode()
        algs.append(alg)
        loggers.append(lg)
        completed.append(n)
        started.append(n)
        spent_before.append(sec)
    losses: list[list[dict]] = [[] for _ in ids]
    if cfg.random_episode_start:  # fresh or resumed: a new env starts every world at step 0 either way
        stagger_episode_starts(env)
        obs = observe()

    budget = None if cfg.max_minutes is None else 60.0 * cfg.max_minutes
    saved_seconds = list(spent_before)
    t_start = time.perf_counter()
    setup["teachers_build_and_load"] = t_start - t0

    def spent(k: int, now: float) -> float:  # this teacher's training-loop seconds, over every run so far
        return spent_before[k] + now - t_start

    def training(k: int, now: float) -> bool:
        return completed[k] < cfg.iterations and (budget is None or spent(k, now) < budget)

    # One clock reading per lockstep decides both which teacher stops (and so saves its final checkpoint)
    # and which trains next: read twice, a teacher could pass its check, run out of budget during the
    # others' updates and stop unsaved, without its done.json (seen on the GPU with 16 teachers).
    now = t_start
    use_batched, batched = cfg.batched_update and K > 1, None
    episodes = EpisodeSums(K, N, env.torch_device, env.term_names)
    steps_run = 0
    lockstep = 0
    # Where this call's loop time went, summed over lockstep iterations: env.step's GPU time (physics + our
    # kernels, StepTimer), the rest of collection (policy, PPO storage, bookkeeping), update, log + checkpoint.
    # log and checkpoint apart since session 18 (one "log_and_checkpoint" before): 7% of a lease call, of unknown mix
    split = {"env_step": 0.0, "collect_other": 0.0, "update": 0.0, "log": 0.0, "checkpoint": 0.0}
    env_timer = StepTimer(env.torch_device)
    stopping = False  # read once per iteration: a signal after the checkpoint decision waits for the next one
    with GracefulStop() as stop:  # a TERM or Ctrl-C ends the loop after a checkpoint, not mid-iteration
        while any(training(k, now) for k in range(K)) and (stop_after is None or lockstep < stop_after) \
                and not stopping:
            active = [k for k in range(K) if training(k, now)]
            if use_batched and (batched is None or batched.algs != [algs[k] for k in active]):
                batched = _batched([algs[k] for k in active])  # (re)built when the active set changes
                use_batched = batched is not None
            t0 = time.perf_counter()
            # The active teachers as a device index, made once per iteration: indexing a CUDA tensor with a Python
            # list copies the list from pageable host memory each time, and that copy waits for the GPU.
            act_idx = torch.as_tensor(active, device=env.torch_device)
            with torch.inference_mode():
                for _ in range(cfg.num_steps_per_env):
                    actions = torch.empty(W, NUM_ACTIONS, device=env.torch_device)
                    if use_batched:
                        x = obs["policy"].view(K, N, -1)
                        acts = batched.act(x if len(active) == K else x.index_select(0, act_idx),
                                           [obs[slices[k]] for k in active])
                        actions.view(K, N, -1).index_copy_(0, act_idx, acts)
                    for k in range(K):
                        sl = slices[k]
                        if k not in active:
                            actions[sl] = algs[k].actor(obs[sl])  # finished: its mean action
                        elif not use_batched:
                            actions[sl] = algs[k].act(obs[sl])
                    t_env = env_timer.start()
                    _, rew, dones, extras = env.step(actions)
                    env_timer.stop(t_env)
                    obs = observe()
                    steps_run += W
                    for k in active:
                        sl = slices[k]
                        algs[k].process_env_step(obs[sl], rew[sl], dones[sl], {"time_outs": extras["time_outs"][sl]})
                    # [K, terms]: one launch, not K x terms
                    episodes.step(active, rew, dones, env.terms_t.view(K, N, -1).mean(1))
                for k in active:
                    algs[k].compute_returns(obs[slices[k]])
                # this iteration's episode means and success rates: one host read
                episodes.flush(loggers, active, *(c.view(K, N).sum(1) for c in env.pop_episode_stats()), completed)
                env_timer.read()  # the host waited just now anyway; keeps the event list short
            t_update = time.perf_counter()
            collect = (t_update - t0) / len(active)
            split["collect_other"] += t_update - t0
            if use_batched:
                t1 = time.perf_counter()
                updates = batched.update()
                learn = [(time.perf_counter() - t1) / len(active)] * len(active)
            else:
                updates, learn = [], []
                for k in active:
                    t1 = time.perf_counter()
                    updates.append(algs[k].update())
                    learn.append(time.perf_counter() - t1)
            t_log = time.perf_counter()
            split["update"] += t_log - t_update
            for k, d, lt in zip(active, updates, learn):
                losses[k].append(d)
                loggers[k].log(it=completed[k], start_it=started[k], total_it=cfg.iterations, collect_time=collect,
                               learn_time=lt, loss_dict=d, learning_rate=algs[k].learning_rate,
                               action_std=_action_std(algs[k]), rnd_weight=None, print_minimal=True)
                completed[k] += 1
            now = time.perf_counter()
            split["log"] += now - t_log
            stopping = stop.requested
            last_call = (stop_after is not None and lockstep + 1 >= stop_after) or stopping
            for k in active:
                it = completed[k] - 1
                if it % cfg.checkpoint_every == 0 or not training(k, now) or last_call:
                    state = compact_state(algs[k].save())  # batched: the tensors are views into K-teacher stacks
                    saved_seconds[k] = round(spent(k, now), 3)
                    state["iter"], state["infos"] = it, {"completed": it + 1, "train_seconds": saved_seconds[k]}
                    save_checkpoint(state, out / ids[k] / f"model_{it}.pt", cfg.keep_checkpoints)
            lockstep += 1
            split["checkpoint"] += time.perf_counter() - now
    split["env_step"] = env_timer.read()
    split["collect_other"] = max(0.0, split["collect_other"] - split["env_step"])
    seconds = time.perf_counter() - t_start
    for lg in loggers:
        lg.stop_logging_writer()
        if lg.writer is not None:
            lg.writer.close()

    versions = stack_versions()
    for k, oid in enumerate(ids):
        ran = completed[k] - started[k]
        ck = newest_checkpoint(out / oid)
        s = {"object_id": oid, "iterations": completed[k], "target_iterations": cfg.iterations,
             "iterations_this_run": ran, "resumed_from": started[k], "seconds": round(seconds, 3),
             "together": K, "env_steps": completed[k] * cfg.num_steps_per_env * N,  # all runs (train_seconds' span)
             "env_steps_this_run": ran * cfg.num_steps_per_env * N,
             "env_steps_per_s_all": round(steps_run / seconds, 2) if seconds > 0 else None,
             "losses": losses[k][-1] if losses[k] else {},
             "losses_finite": all(math.isfinite(v) for d in losses[k] for v in d.values()),
             "checkpoint": ck.name if ck else None, "device": tdev, "worlds": N, "versions": versions,
             # The newest checkpoint's clock (this call's loop may have run on after a budget-stopped teacher).
             "train_seconds": saved_seconds[k], "max_minutes": cfg.max_minutes, "batched_update": use_batched,
             "loop_split_s": {n: round(v, 3) for n, v in split.items()}, "lockstep_iterations": lockstep,
             "setup_s": {n: round(v, 3) for n, v in setup.items()}}
        if ran > 0:
            append_call(out / oid, s, stop.name if stopping else None)
        if done_enough(s, cfg):
            s["stopped_by"] = "iterations" if completed[k] >= cfg.iterations else "max_minutes"
            write_json(out / oid / DONE, s)
        results[oid] = s
    if stopping:
        raise stop.stopped(", ".join(f"{oid} at {results[oid]['iterations']} iterations" for oid in ids
                                     if not done_enough(results[oid], cfg)) or "every teacher finished")
    if return_algs:
        results["_algs"] = dict(zip(ids, algs))
    return results

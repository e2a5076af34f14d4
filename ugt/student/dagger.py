"""DAgger baseline (the paper's ablation): online distillation of the per-object teachers into one MLP student.

Built on rsl-rl-lib's ``Distillation`` algorithm and ``DistillationRunner``. The only new piece is the
teacher: ``MultiTeacher`` holds the K frozen teacher actors (one per object, as ``ugt teach`` trained
them) and answers each world with the mean action of its own object's teacher. rsl-rl builds it from
the ``teacher`` section of the runner config like any model (``class_name`` + kwargs), and its weights
go in through ``Distillation.load`` (``teacher_state_dict``), so ``teacher_loaded`` and the saved
checkpoints are rsl-rl's own.

Loop (rsl-rl's): the student acts (stochastic, so the rollout visits the student's own states, i.e.
DAgger with beta = 0), the teachers label every visited state, and each iteration fits the student to
those labels (MSE by default) over the ``num_steps_per_env`` steps just collected.

Student input: observation groups of the env (``student_obs``, default the 272-d teacher vector
"policy"), plus, with ``s_encoder`` set, the 128-d ``object_feature`` of UniGraspTransformer's student:
the S-Encoder feature of each world's posed canonical cloud, computed every step from the object poses
(``GraspVecEnv(object_feature=...)``), so the MLP baseline sees what the transformer sees. Without it
the student can tell objects apart only through the state (object pose, distances).

Run folder ``OUT/``: model_<it>.pt (rsl-rl ``runner.save``: student and optimizer state dicts, ``iter``;
not the teachers, which stay in their own folders), TensorBoard events, and dagger.json (config, object ids,
teacher checkpoints and their sha256). A TERM or Ctrl-C
checkpoints the iteration in progress and stops with a one-line error (``ugt.teachers.stop``); the same
command resumes from there.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Literal, Sequence

import numpy as np
import torch
from torch import nn
from pydantic import Field

from ugt import UgtError, stack_versions
from ugt.config import StrictModel
from ugt.devices import resolve_device
from ugt.teachers.config import Activation
from ugt.teachers.stop import GracefulStop

RUN_INFO = "dagger.json"
TEACHER_CLASS = "ugt.student.dagger:MultiTeacher"
# rsl-rl's choices (Distillation's loss_fn_dict, Logger's plain-string writers; the activations are the
# teachers' list): anything else fails inside rsl-rl, after the run folder was made.
LossType = Literal["mse", "huber"]
LoggerName = Literal["tensorboard", "wandb", "neptune"]
TEACHER_FIX = "re-train that teacher with `ugt teach` (delete its folder first)"


class DaggerConfig(StrictModel):
    """DAgger baseline settings (rsl-rl Distillation arguments keep rsl-rl's names)."""

    worlds: int = Field(64, ge=1)  # worlds per object
    iterations: int = Field(1000, ge=1)  # Distillation updates
    num_steps_per_env: int = Field(24, ge=1)
    save_interval: int = Field(100, ge=1)
    hidden_dims: list[int] = Field(default_factory=lambda: [1024, 1024, 512, 512], min_length=1)
    activation: Activation = "elu"
    init_std: float = Field(0.1, gt=0)  # exploration noise of the acting student
    obs_normalization: bool = False
    student_obs: list[str] = Field(default_factory=lambda: ["policy"], min_length=1)
    # S-Encoder checkpoint (file or run folder): adds the object_feature group to the student's input
    s_encoder: str | None = None
    learning_rate: float = Field(1e-3, gt=0)
    num_learning_epochs: int = Field(1, ge=1)
    gradient_length: int | None = Field(None, ge=1)  # steps per gradient step; None = all collected steps
    max_grad_norm: float | None = Field(1.0, gt=0)
    loss_type: LossType = "mse"
    random_episode_start: bool = True  # de-synchronises resets, so every batch mixes episode phases
    logger: LoggerName = "tensorboard"  # wandb / neptune need their package (and neptune its env vars)
    device: str = "auto"
    seed: int = 0


# ------------------------------------------------------------------------------------------- teacher

class MultiTeacher(nn.Module):
    """K frozen teacher actors; world w is answered by ``actors[world_objects[w]]`` (its mean action).

    Constructor signature is rsl-rl's model one (obs, obs_groups, obs_set, output_dim, **cfg), so
    ``Distillation.construct_algorithm`` can build it from ``{"class_name": TEACHER_CLASS, ...}``.
    Weights are not loaded here: call ``Distillation.load`` with ``teacher_state_dicts(folders)``
    (or use ``from_folders``).
    """

    is_recurrent = False

    def __init__(self, obs, obs_groups: dict, obs_set: str, output_dim: int, folders: Sequence[str],
                 world_objects: Sequence[int]) -> None:
        from ugt.teachers.train import NUM_ACTIONS, OBS_DIM, load_teacher_config, make_actor

        super().__init__()
        if list(obs_groups[obs_set]) != ["policy"]:
            # The teachers were trained on the 272-d "policy" vector; anything else would feed them garbage.
            raise UgtError(f"the DAgger teacher reads ['policy'], got obs_groups['{obs_set}'] = "
                           f"{obs_groups[obs_set]}; drop the 'teacher' entry from obs_groups")
        if output_dim != NUM_ACTIONS or obs["policy"].shape[-1] != OBS_DIM:
            raise UgtError(f"teachers take {OBS_DIM}-d obs and give {NUM_ACTIONS} actions; the env has "
                           f"{obs['policy'].shape[-1]} and {output_dim}")
        wo = torch.as_tensor(np.asarray(world_objects, np.int64))
        K = len(folders)
        if wo.numel() != obs.batch_size[0] or (wo.numel() and (int(wo.min()) < 0 or int(wo.max()) >= K)):
            raise UgtError(f"world_objects must give each of the {obs.batch_size[0]} worlds an index into "
                           f"the {K} teachers")
        # Architecture from each teacher's own config.json, so teachers of different sizes mix.
        self.actors = nn.ModuleList(make_actor(load_teacher_config(Path(f)), "cpu") for f in folders)
        for p in self.parameters():
            p.requires_grad_(False)
        self.num_worlds = wo.numel()
        # Worlds of each teacher; non-persistent: the mapping belongs to the env, not to the weights.
        for k in range(K):
            self.register_buffer(f"_idx{k}", torch.nonzero(wo == k).flatten(), persistent=False)
        self.eval()

    @classmethod
    def from_folders(cls, folders: Sequence[Path], world_objects: Sequence[int], device: str = "cpu"):
        """A loaded MultiTeacher without an env or runner (evaluation, tests)."""
        from tensordict import TensorDict

        from ugt.teachers.train import NUM_ACTIONS, OBS_DIM

        W = len(world_objects)
        obs = TensorDict({"policy": torch.zeros(W, OBS_DIM)}, batch_size=[W])
        m = cls(obs, {"teacher": ["policy"]}, "teacher", NUM_ACTIONS, [str(f) for f in folders], world_objects)
        sd, paths = teacher_state_dicts(folders)
        load_teachers(lambda: m.load_state_dict(sd), paths)
        return m.to(device).eval()

    def forward(self, obs, masks=None, hidden_state=None, stochastic_output: bool = False):
        if obs.batch_size[0] != self.num_worlds:
            raise UgtError(f"MultiTeacher was built for {self.num_worlds} worlds, got {obs.batch_size[0]} "
                           "observations")
        out = None
        # One forward per teacher over its worlds (K is small for a baseline); teachers never sample.
        for k, actor in enumerate(self.actors):
            idx = getattr(self, f"_idx{k}")
            if idx.numel() == 0:
                continue
            a = actor(obs[idx])
            if out is None:
                out = torch.empty(self.num_worlds, a.shape[-1], dtype=a.dtype, device=a.device)
            out[idx] = a
        return out

    # rsl-rl's model interface around recurrence: teachers are MLPs, so all no-ops.
    def reset(self, dones=None, hidden_state=None) -> None:
        pass

    def get_hidden_state(self):
        return None

    def detach_hidden_state(self, dones=None) -> None:
        pass

    def update_normalization(self, obs) -> None:
        pass  # frozen


def teacher_state_dicts(folders: Sequence[Path]) -> tuple[dict, list[str]]:
    """(MultiTeacher state dict from each folder's newest checkpoint's actor, those checkpoint paths)."""
    from ugt.teachers.train import load_checkpoint, newest_checkpoint

    sd, paths = {}, []
    for k, f in enumerate(folders):
        ck = newest_checkpoint(Path(f))
        if ck is None:
            raise UgtError(f"teacher {f} has no checkpoint (model_<it>.pt); train it with `ugt teach` first")
        state = load_checkpoint(ck, "cpu")
        if not isinstance(state["actor_state_dict"], dict):
            raise UgtError(f"{ck}: its actor_state_dict is not a state dict; {TEACHER_FIX}")
        sd.update({f"actors.{k}.{n}": v for n, v in state["actor_state_dict"].items()})
        paths.append(str(ck))
    return sd, paths


def load_teachers(load, paths: Sequence[str]) -> None:
    """Run ``load()`` (a strict load of the MultiTeacher state dict); a checkpoint that does not fit its
    teacher's config.json becomes a one-line UgtError naming the checkpoint."""
    import re

    from ugt.io import error_detail

    try:
        load()
    except (RuntimeError, KeyError, ValueError, TypeError) as exc:
        m = re.search(r"actors\.(\d+)\.", str(exc))
        which = paths[int(m.group(1))] if m and int(m.group(1)) < len(paths) else ", ".join(map(str, paths))
        raise UgtError(f"{which}: the teacher checkpoint does not fit its config.json "
                       f"({error_detail(exc) or type(exc).__name__}); {TEACHER_FIX}") from None


def check_logger(cfg: DaggerConfig) -> None:
    """The logger's package (and credentials) are there: rsl-rl would fail on them mid-start otherwise."""
    import importlib.util
    import os

    if cfg.logger == "tensorboard":
        return
    if importlib.util.find_spec(cfg.logger) is None:
        raise UgtError(f"logger: {cfg.logger} needs the {cfg.logger} package (pip install {cfg.logger}); "
                       "install it or use logger: tensorboard")
    need = {"neptune": ("NEPTUNE_API_TOKEN", "NEPTUNE_USERNAME")}.get(cfg.logger, ())
    missing = [v for v in need if v not in os.environ]
    if missing:
        raise UgtError(f"logger: {cfg.logger} needs the environment variable(s) {', '.join(missing)}; set them "
                       "or use logger: tensorboard")


# -------------------------------------------------------------------------------------------- runner

def student_groups(cfg: DaggerConfig) -> list[str]:
    """The student's observation groups: ``student_obs``, plus ``object_feature`` with an S-Encoder."""
    groups = list(cfg.student_obs)
    if "object_feature" in groups and cfg.s_encoder is None:
        raise UgtError("student_obs names object_feature but no s_encoder is set; pass --s-encoder CKPT")
    if cfg.s_encoder is not None and "object_feature" not in groups:
        groups.append("object_feature")
    return groups


def runner_cfg(cfg: DaggerConfig, folders: Sequence[Path], world_objects: Sequence[int]) -> dict:
    """The DistillationRunner train_cfg (rsl-rl-lib 5.x keys)."""
    total = cfg.num_learning_epochs * cfg.num_steps_per_env
    return {
        "num_steps_per_env": cfg.num_steps_per_env,
        "save_interval": cfg.save_interval,
        "obs_groups": {"student": student_groups(cfg), "teacher": ["policy"]},
        "algorithm": {"class_name": "rsl_rl.algorithms.Distillation", "learning_rate": cfg.learning_rate,
                      "num_learning_epochs": cfg.num_learning_epochs,
                      "gradient_length": cfg.gradient_length or total, "max_grad_norm": cfg.max_grad_norm,
                      "loss_type": cfg.loss_type},
        # The learning loop logs the acting policy's std, so the student needs a distribution head.
        "student": {"class_name": "rsl_rl.models.MLPModel", "hidden_dims": list(cfg.hidden_dims),
                    "activation": cfg.activation, "obs_normalization": cfg.obs_normalization,
                    "distribution_cfg": {"class_name": "rsl_rl.modules.GaussianDistribution",
                                         "init_std": cfg.init_std}},
        "teacher": {"class_name": TEACHER_CLASS, "folders": [str(f) for f in folders],
                    "world_objects": [int(i) for i in world_objects]},
        "multi_gpu": None,
        "logger": cfg.logger,
        "wandb_project": "ugt-dagger", "neptune_project": "ugt-dagger",  # read by rsl-rl for those loggers
        "check_for_nan": True,
    }


def _env_cfg(folders: Sequence[Path], cfg: DaggerConfig, device: str):
    """The teachers' env config (they must agree: the obs they were trained on must be the obs they get)."""
    from ugt.teachers.train import load_teacher_config

    envs = [load_teacher_config(Path(f)).env for f in folders]
    strip = lambda e: e.model_dump(mode="json", exclude={"device", "seed"})  # noqa: E731
    for f, e in zip(folders, envs):
        if strip(e) != strip(envs[0]):
            raise UgtError(f"teacher {f} was trained in another env config than {folders[0]}; "
                           "DAgger runs all teachers in one env, so train them with the same env: section")
    return envs[0].model_copy(update={"device": device, "seed": cfg.seed})


def build_runner(library: Path | None, teachers_dir: Path, object_ids: Sequence[str], cfg: DaggerConfig,
                 out_dir: Path | None, *, env_objects=None):
    """(DistillationRunner with the teachers loaded, world->object index). ``env_objects``: tests.

    Every input (teachers, library, device, S-Encoder, logger) is read and checked before anything is
    built, and nothing is written: the run folder is made by the caller once this returned."""
    import torch
    from rsl_rl.runners import DistillationRunner

    from ugt.sim.env import GraspEnv, objects_from_library
    from ugt.sim.vecenv import GraspVecEnv

    if not object_ids:
        raise UgtError("DAgger needs at least one object id")
    folders = [Path(teachers_dir) / o for o in object_ids]
    for o, f in zip(object_ids, folders):
        if not (f / "config.json").is_file():
            raise UgtError(f"no teacher for object {o!r} in {teachers_dir} ({f / 'config.json'} missing); "
                           f"train it with `ugt teach`, or drop it from --objects")
    if env_objects is None and library is None:
        raise UgtError("DAgger needs --library (the objects' assets and poses)")
    # The cheap checks first, the library's meshes and poses last.
    device = resolve_device(cfg.device)
    env_cfg = _env_cfg(folders, cfg, device)
    sd, paths = teacher_state_dicts(folders)
    if out_dir is not None:
        check_logger(cfg)
    encoder = None
    if cfg.s_encoder is not None:
        from ugt.student.distill import encoder_file
        from ugt.student.features import load_encoder_of_kind

        encoder = load_encoder_of_kind(encoder_file(cfg.s_encoder), device)
    if env_objects is not None:
        objs = list(env_objects)
        if len(objs) != len(object_ids):
            raise UgtError(f"{len(objs)} env objects given for {len(object_ids)} object ids; pass one per id")
    else:
        objs = objects_from_library(Path(library), list(object_ids), "train")
    world_objects = np.repeat(np.arange(len(objs)), cfg.worlds)  # worlds grouped by object
    env = GraspEnv(objs, world_objects, env_cfg)
    feature = None
    if encoder is not None:
        from ugt.student.features import env_featurizer

        feature = env_featurizer(env, encoder[0].to(env.torch_device), encoder[1])
    venv = GraspVecEnv(env, object_feature=feature, success_every=cfg.num_steps_per_env)
    torch.manual_seed(cfg.seed)
    runner = DistillationRunner(venv, runner_cfg(cfg, folders, world_objects),
                                log_dir=str(out_dir) if out_dir is not None else None, device=str(env.torch_device))
    runner.logger.git_status_repos = []  # dagger.json records the run
    # rsl-rl's own teacher-loading path: sets teacher_loaded, which DistillationRunner.learn checks.
    load_teachers(lambda: runner.alg.load({"teacher_state_dict": sd}, {"teacher": True}, strict=True), paths)
    runner.teacher_checkpoints = paths
    alg_save = runner.alg.save

    def save_student_only() -> dict:
        # rsl-rl saves the teacher beside the student; ours are K frozen actors already on disk (dagger.json
        # names them and their sha256) and a resume reloads them from there. Session 35's 15 teachers made
        # each checkpoint 155 MB, too large to bring home from a lease, around a 20 MB student.
        d = alg_save()
        d.pop("teacher_state_dict", None)
        return d

    runner.alg.save = save_student_only
    return runner, world_objects


def train_dagger(library: Path | None, teachers_dir: Path, object_ids: Sequence[str], cfg, out_dir: Path, *,
                 env_objects=None, stop_after: int | None = None) -> dict:
    """Run DAgger (rsl-rl DistillationRunner) to ``cfg.iterations``; resumes from OUT's newest checkpoint.

    ``cfg``: a DaggerConfig or a dict of its fields. Returns a summary (losses, checkpoint, timing).
    """
    from ugt.config import validate
    from ugt.io import load_torch, make_out_folder, out_folder, read_json, saved_state_fits
    from ugt.teachers.train import file_sha256, newest_checkpoint

    cfg = cfg if isinstance(cfg, DaggerConfig) else validate(DaggerConfig, dict(cfg or {}), "dagger config")
    out = out_folder(out_dir)
    info = {"config": cfg.model_dump(mode="json"), "object_ids": list(object_ids)}
    old = out / RUN_INFO
    ck = newest_checkpoint(out)
    fix = f"use another --out, or delete {out} to start over"
    if ck is not None and old.is_file():
        prev = read_json(old, "DAgger run record", fix)
        prev_cfg = prev.get("config") if isinstance(prev.get("config"), dict) else {}
        if prev.get("object_ids") != info["object_ids"] or prev_cfg.get("hidden_dims") != list(cfg.hidden_dims) \
                or prev_cfg.get("s_encoder") != cfg.s_encoder:
            raise UgtError(f"{out} holds a DAgger run over other objects, another student size or another "
                           f"S-Encoder; {fix}")
        if isinstance(prev.get("last_run"), dict):  # kept until a call trains again (a no-op resume keeps it)
            info["last_run"] = prev["last_run"]
    saved = None
    if ck is not None:  # read before anything is built: a damaged checkpoint is named, not a traceback
        ck_fix = "delete it to resume from the run's previous checkpoint, or pass another --out"
        saved = load_torch(ck, "DAgger checkpoint", ck_fix, ["student_state_dict", "optimizer_state_dict", "iter"],
                           map_location="cpu", weights_only=False)
    runner, world_objects = build_runner(library, teachers_dir, object_ids, cfg, out, env_objects=env_objects)
    losses: list[dict] = []
    update = runner.alg.update
    stop = GracefulStop()  # a TERM (a lease call's deadline, a scheduler) or Ctrl-C: checkpoint this iteration
    next_it = [0]  # the index of the iteration whose update runs next (set after the resume below)

    def _update():  # keep every iteration's losses for the summary (rsl-rl only logs them)
        d = update()
        losses.append(d)
        it, next_it[0] = next_it[0], next_it[0] + 1
        if stop.requested:  # learn() would set this after the update; save() records it as the checkpoint's iter
            runner.current_learning_iteration = it
            runner.save(str(out / f"model_{it}.pt"))
            raise stop.stopped(f"{out} at {it + 1} of {cfg.iterations} iterations", "dagger")
        return d

    runner.alg.update = _update
    completed = 0
    if saved is not None:
        # Student, optimizer and iteration from the run; the teachers stay as just loaded from their folders.
        with saved_state_fits(ck, "the DAgger checkpoint does not fit this config", fix):
            runner.alg.load(saved, {"student": True, "optimizer": True, "iteration": True}, strict=True)
            runner.current_learning_iteration = int(saved["iter"])
        completed = runner.current_learning_iteration + 1
        runner.current_learning_iteration = completed  # learn() starts at this index
    next_it[0] = completed
    todo = max(0, cfg.iterations - completed)
    if stop_after is not None:
        todo = min(todo, max(0, int(stop_after)))
    info["teacher_checkpoints"] = runner.teacher_checkpoints
    info["teacher_sha256"] = [file_sha256(Path(p)) for p in runner.teacher_checkpoints]
    info["worlds_per_object"] = cfg.worlds
    from ugt.io import atomic_write_json

    make_out_folder(out)  # every input was read and checked above: only now the run folder
    atomic_write_json(out / RUN_INFO, info, sort_keys=True)
    t0 = time.perf_counter()
    if todo:
        with stop:
            try:
                runner.learn(todo, init_at_random_ep_len=cfg.random_episode_start and completed == 0)
            finally:
                if runner.logger.writer is not None:
                    runner.logger.writer.close()  # flush TensorBoard's events
    seconds = time.perf_counter() - t0
    completed += todo
    last = newest_checkpoint(out)
    summary = {
        "iterations": completed, "iterations_this_run": todo, "resumed_from": completed - todo,
        "losses": losses, "behavior": losses[-1]["behavior"] if losses else float("nan"),
        "losses_finite": all(math.isfinite(v) for d in losses for v in d.values()),
        "checkpoint": str(last) if last else None, "seconds": round(seconds, 3),
        "env_steps": todo * cfg.num_steps_per_env * len(world_objects), "device": str(runner.device),
        "objects": len(object_ids), "worlds": len(world_objects), "versions": stack_versions(),
    }
    if todo:  # the run record keeps what this call trained (a lease's results read it; the losses stay in TensorBoard)
        info["last_run"] = {k: v for k, v in summary.items() if k != "losses"}
        atomic_write_json(out / RUN_INFO, info, sort_keys=True)
    return summary


# ------------------------------------------------------------------------------------------------ cli

class DaggerPolicy:
    """The DAgger student as an evaluation policy (``ugt eval --policy dagger:DIR``): the MLP's mean action
    on the observation groups it was trained on, with the object feature of its run's S-Encoder if it had one."""

    def __init__(self, run_dir: str | Path, device="cpu"):
        from rsl_rl.models import MLPModel
        from tensordict import TensorDict

        from ugt.config import validate
        from ugt.io import load_torch, read_json, require_keys, saved_state_fits
        from ugt.kernels.observations import TEACHER_DIM, TEACHER_LAYOUT
        from ugt.teachers.train import NUM_ACTIONS, newest_checkpoint

        self.dir = Path(run_dir)
        record = self.dir / RUN_INFO
        ck = newest_checkpoint(self.dir)
        if not record.is_file() or ck is None:
            raise UgtError(f"--policy dagger:{run_dir}: no dagger.json and model_<it>.pt there; pass the --out "
                           "folder of `ugt dagger`")
        fix = "pass the --out folder of `ugt dagger` (re-run it into a fresh --out if this one is damaged)"
        self.record = require_keys(read_json(record, "DAgger run record", fix), ["config"], record,
                                   "DAgger run record", fix)
        if not isinstance(self.record["config"], dict):
            raise UgtError(f"{record}: its 'config' is not a mapping; {fix}")
        cfg = validate(DaggerConfig, self.record["config"], f"{record} [config]", fix)
        self.groups = student_groups(cfg)
        self.s_encoder = cfg.s_encoder
        self._feature = self._encoder = None
        sizes = {"policy": TEACHER_DIM, **{g: n for g, (_, n) in TEACHER_LAYOUT.items()}}
        if self.s_encoder is not None:  # loaded once; bind() moves it to each env's device
            from ugt.student.distill import encoder_file
            from ugt.student.features import load_encoder_of_kind

            self._encoder = load_encoder_of_kind(encoder_file(self.s_encoder))
            sizes["object_feature"] = int(self._encoder[0].feature_dim)
        obs = TensorDict({g: torch.zeros(1, sizes[g]) for g in self.groups}, batch_size=[1])
        kw = {k: v for k, v in runner_cfg(cfg, [], [])["student"].items() if k != "class_name"}
        self.model = MLPModel(obs, {"student": self.groups}, "student", NUM_ACTIONS, **kw)
        ck_fix = f"delete it to use the run's previous checkpoint, or {fix}"
        saved = load_torch(ck, "DAgger checkpoint", ck_fix, ["student_state_dict"], map_location="cpu",
                           weights_only=False)
        with saved_state_fits(ck, "the student weights do not fit the run's dagger.json", ck_fix):
            self.model.load_state_dict(saved["student_state_dict"])
        self.model.eval()
        self.checkpoint, self.iteration = ck, int(saved.get("iter", 0))
        self.device = torch.device(device)
        self.name = f"dagger:{self.dir}"

    def bind(self, env) -> None:
        self.device = env.torch_device
        self.model.to(self.device)
        if self._encoder is not None:
            from ugt.student.features import env_featurizer

            model, ckpt = self._encoder
            self._feature = env_featurizer(env, model.to(self.device), ckpt)

    @torch.no_grad()
    def act(self, env) -> torch.Tensor:
        from tensordict import TensorDict

        if self.s_encoder is not None and self._feature is None:
            raise UgtError("DaggerPolicy.act before bind(env); the evaluator binds each env first")
        obs = TensorDict({g: env.obs_t if g == "policy" else self._feature(env) if g == "object_feature"
                          else env.obs_group(g) for g in self.groups},
                         batch_size=[env.num_envs], device=self.device)
        return self.model(obs).float().clamp_(-1.0, 1.0)

    def describe(self) -> dict:
        return {"kind": "dagger", "checkpoint": str(self.checkpoint), "iteration": self.iteration,
                "objects": self.record.get("object_ids"), "groups": self.groups}


class TeachersPolicy:
    """The per-object teachers as one evaluation policy (``ugt eval --policy teachers:DIR``): each world is
    answered by its own object's teacher (the MultiTeacher above); objects without a teacher are refused."""

    def __init__(self, teachers_dir: str | Path, device="cpu"):
        self.dir = Path(teachers_dir)
        if not self.dir.is_dir():
            raise UgtError(f"--policy teachers:{teachers_dir}: no such folder; pass the --out folder of `ugt teach`")
        self.device = torch.device(device)
        self.model = None
        self.name = f"teachers:{self.dir}"

    def bind(self, env) -> None:
        ids = [o.asset.id for o in env.objects]
        missing = [i for i in ids if not (self.dir / i / "config.json").is_file()]
        if missing:
            raise UgtError(f"no teacher for {', '.join(missing)} in {self.dir}; evaluate teachers on their own "
                           "(train) objects: --splits train --objects ...")
        self.device = env.torch_device
        self.model = MultiTeacher.from_folders([self.dir / i for i in ids], env.world_objects, str(self.device))

    @torch.no_grad()
    def act(self, env) -> torch.Tensor:
        from tensordict import TensorDict

        obs = TensorDict({"policy": env.obs_t}, batch_size=[env.num_envs], device=self.device)
        return self.model(obs).float().clamp_(-1.0, 1.0)

    def describe(self) -> dict:
        return {"kind": "teachers", "folder": str(self.dir)}


def register(sub) -> None:
    """``ugt dagger``: the DAgger baseline (registered from ugt.student.cli)."""
    p = sub.add_parser("dagger", help="DAgger baseline: online distillation of the teachers into an MLP student",
                       description="Runs rsl-rl's DistillationRunner on one env holding every object (--worlds "
                                   "each); each world is labelled by its own object's teacher from --teachers.")
    p.add_argument("--library", type=Path, required=True, help="the object library (assets and train poses)")
    p.add_argument("--teachers", type=Path, required=True, help="the --out of `ugt teach` (one folder per object)")
    p.add_argument("--objects", nargs="+", default=None, help="object ids (default: every teacher folder)")
    p.add_argument("--out", type=Path, required=True, help="run folder (model_<it>.pt, TensorBoard, dagger.json)")
    p.add_argument("--config", type=Path, default=None, help="YAML mapping of DaggerConfig fields")
    p.add_argument("--iterations", type=int, default=None, help="override iterations")
    p.add_argument("--worlds", type=int, default=None, help="override worlds per object")
    p.add_argument("--s-encoder", default=None,
                   help="S-Encoder checkpoint: the student also gets the object feature, as the transformer does")
    p.add_argument("--device", default=None, help="override device (auto | cpu | cuda[:N])")
    p.set_defaults(func=_cli)


def read_dagger_config(path) -> dict:
    """The DaggerConfig keys in ``--config``: a YAML file of those keys. Not a preset name, nor a pipeline config
    (the presets have no DAgger section), so neither is looked up or merged: each is refused in one line."""
    from ugt.config import PRESETS, SECTIONS, read_yaml

    what = f"dagger's --config is a YAML file of DaggerConfig keys ({', '.join(DaggerConfig.model_fields)})"
    p = Path(path)
    if not p.is_file():
        hint = (f" ('{path}' is a preset of the pipeline stages, which has no DAgger settings)"
                if str(path) in PRESETS else "")
        raise UgtError(f"--config {path}: no such file{hint}; {what}; or leave --config out for the defaults")
    _, data = read_yaml(p.resolve() if str(path) in PRESETS else p)  # a file named like a preset is that file
    sections = sorted(k for k in data if k in SECTIONS)
    if sections:
        raise UgtError(f"--config {path} is a pipeline config (sections {', '.join(sections)}), not a DAgger one; "
                       f"{what}")
    return dict(data)


def _cli(args) -> int:
    from ugt.config import validate

    body = read_dagger_config(args.config) if args.config else {}
    body.update({k: v for k, v in (("iterations", args.iterations), ("worlds", args.worlds),
                                   ("s_encoder", str(Path(args.s_encoder).resolve()) if args.s_encoder else None),
                                   ("device", args.device)) if v is not None})
    cfg = validate(DaggerConfig, body, str(args.config or "dagger"))
    if not Path(args.teachers).is_dir():
        raise UgtError(f"--teachers {args.teachers} is not a folder; pass the --out of `ugt teach`")
    ids = args.objects or sorted(p.name for p in Path(args.teachers).iterdir() if (p / "config.json").is_file())
    if not ids:
        raise UgtError(f"no teacher folders in {args.teachers}; pass the --out of `ugt teach`")
    s = train_dagger(args.library, args.teachers, ids, cfg, args.out)
    print(f"dagger: {s['iterations']} iterations ({s['iterations_this_run']} this run) over {s['objects']} objects "
          f"x {cfg.worlds} worlds on {s['device']}, behavior loss {s['behavior']:.4g}; {s['checkpoint']}")
    return 0

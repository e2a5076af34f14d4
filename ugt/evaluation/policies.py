"""Policies the evaluator can run: a small protocol, the student, the DAgger student and the teachers.

A policy is bound to each GraspEnv the evaluator builds (one per batch of objects) and then asked for the
deterministic action of every world each step. It reads what it needs from the env itself (observation
groups, object poses), so the evaluator stays policy-agnostic.

``--policy`` specs: ``student:CKPT`` (a ``ugt distill`` checkpoint file or run folder, state or vision setting;
a policy may adapt the EnvConfig it is evaluated in with ``adapt_env_config(env_cfg)``, which ``run_eval``
calls when present), ``dagger:DIR``
(the ``ugt dagger`` baseline's run folder) and
``teachers:DIR`` (the per-object PPO teachers of ``ugt teach``, each world answered by its own object's
teacher).
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Protocol, runtime_checkable

import torch

from ugt import UgtError
from ugt.io import saved_state_fits


@runtime_checkable
class Policy(Protocol):
    """What the evaluator needs of a policy."""

    name: str

    def bind(self, env) -> None:
        """Prepare for ``env`` (its objects, world -> object map, device); called once per env."""

    def act(self, env) -> torch.Tensor:
        """The deterministic action [W, 24] for the env's current state (no grad, on env.torch_device)."""

    def describe(self) -> dict:
        """JSON-able facts recorded in eval.json (checkpoint, step, setting, ...)."""


class StudentPolicy:
    """The distilled UniGraspTransformer, in the setting it was distilled in (its ``distill.json``).

    State: the env's observation groups plus the S-Encoder feature of the posed cloud, computed each step
    from the env's object poses. Vision: the env must render the cameras (``env.vision``; ``run_eval``
    turns them on with the cameras the student's stores were rendered with, see ``adapt_env_config``); each
    step the feature is the V-Encoder's of the world's partial cloud (``partial_features``: the same
    preparation as distillation, a zero feature for an empty cloud) and the student's object_state /
    hand_object_distance are read from the env's ``vision_object_state`` / ``vision_distance``: the
    student -> env group map is distillation's ``SOURCES[setting]`` (store group = env group name).
    """

    def __init__(self, checkpoint: str | Path, s_encoder: str | Path | None = None, device="cpu",
                 v_encoder: str | Path | None = None):
        from ugt.config import validate
        from ugt.encoders import load_encoder
        from ugt.student.distill import SOURCES, encoder_file, file_sha256, read_distill_record
        from ugt.student.train import StudentConfig, build_model, load_checkpoint, student_file

        self.file = student_file(checkpoint)
        fix = "pass --policy student:CKPT with the checkpoint.pt (or run folder) `ugt distill` wrote"
        saved = load_checkpoint(self.file, fix=fix)
        if "model" not in saved or not isinstance(saved.get("config"), dict):
            raise UgtError(f"{self.file}: not a student checkpoint (no model/config); {fix}")
        self.cfg = validate(StudentConfig, saved["config"], f"{self.file} [config]", fix)
        self.step = int(saved.get("step", 0))
        record = read_distill_record(self.file) or {}
        self.setting = record.get("setting", "state")
        if self.setting not in SOURCES:
            raise UgtError(f"{self.file}: distill.json names setting {self.setting!r}; expected state or vision")
        vision = self.setting == "vision"
        kind, flag = ("v", "--v-encoder") if vision else ("s", "--s-encoder")
        if vision and s_encoder is not None:
            raise UgtError(f"{self.file} is a vision-setting student (V-Encoder features of partial clouds); "
                           f"drop --s-encoder, pass --v-encoder CKPT or nothing (its distill.json names one)")
        if not vision and v_encoder is not None:
            raise UgtError(f"{self.file} is a state-setting student; --v-encoder is for vision students: "
                           f"drop it (pass --s-encoder CKPT or nothing)")
        given = v_encoder if vision else s_encoder
        enc_rec = record.get("encoder", {})
        if enc_rec.get("kind", kind) != kind:
            raise UgtError(f"{self.file}: distill.json records a {enc_rec.get('kind')!r}-encoder for a "
                           f"{self.setting} student; re-run `ugt distill`")
        path = given if given is not None else enc_rec.get("path")
        if path is None:
            raise UgtError(f"{self.file} records no encoder; pass {flag} CKPT (the one it was distilled with)")
        enc_file = encoder_file(path)
        if enc_rec.get("sha256") and file_sha256(enc_file) != enc_rec["sha256"]:
            how = f"{flag} {path} is not" if given is not None else f"the encoder at {path} is no longer"
            raise UgtError(f"{how} the encoder {self.file} was distilled with ({enc_rec.get('path')}, "
                           f"sha256 {enc_rec['sha256'][:12]}...); pass that one with {flag}")
        self.device = torch.device(device)
        self.encoder, self.enc_ckpt = load_encoder(enc_file, self.device)
        if self.enc_ckpt.get("kind") != kind:
            want = "V-Encoder (`ugt encoder train --kind v`)" if vision else "S-Encoder"
            raise UgtError(f"{flag} {path} is a {self.enc_ckpt.get('kind')!r}-encoder checkpoint; pass the "
                           f"{want} the student was distilled with")
        self.model = build_model(self.cfg)
        with saved_state_fits(self.file, "the student weights do not fit its config", fix):
            self.model.load_state_dict(saved["model"])
        self.model.to(self.device).eval()  # eval: dropout off, so the action is deterministic
        self.groups = list(self.model.groups)
        self.sources = dict(record.get("sources") or SOURCES[self.setting])  # student group -> env group
        for g in self.groups:
            if g != "object_feature" and g not in self.sources:
                raise UgtError(f"{self.file}: the student reads group {g!r}, which distill.json's sources do "
                               f"not map to an env group; re-run `ugt distill`")
        self.cameras = record.get("cameras") if vision else None
        self.store_env = record.get("store_env")  # the env its trajectories were recorded in (None: not recorded)
        self.stores = list(record.get("stores") or [])  # its trajectory stores (whose teachers ugt eval can name)
        self.encoder_path = str(enc_file)
        self.name = f"student:{self.file}"
        self._featurizer = None
        self._bound = False

    def adapt_env_config(self, env_cfg):
        """The EnvConfig to evaluate this student in (``run_eval`` calls it): unchanged for a state student; a
        vision student needs the cameras on, rendered as its training stores were (``cameras`` of its
        distill.json; only ``max_worlds_per_render``, a memory bound that does not change the clouds, stays
        the env config's). Without recorded cameras (stores not written by ``ugt rollout``) the env
        config's ``cameras`` are used, and ``describe`` says so."""
        if self.setting != "vision":
            return env_cfg
        from ugt.sim.cameras import CameraConfig

        upd = {"vision": True}
        if self.cameras is not None:
            upd["cameras"] = CameraConfig(**{**self.cameras,
                                             "max_worlds_per_render": env_cfg.cameras.max_worlds_per_render})
        return env_cfg.model_copy(update=upd)

    def bind(self, env) -> None:
        from ugt.sim.env import VISION_GROUPS
        from ugt.student.features import env_featurizer

        if env.torch_device != self.device:  # the env decides where things run
            self.device = env.torch_device
            self.model.to(self.device)
            self.encoder.to(self.device)
        if self.setting == "vision" and env.sensor is None:
            raise UgtError(f"{self.file} is a vision-setting student but the env renders no cameras; build it "
                           f"with env.vision: true (`ugt eval` does so for a vision student)")
        have = set(env.layout) | (set(VISION_GROUPS) if env.sensor is not None else set())
        unknown = [self.sources[g] for g in self.groups if g != "object_feature" and self.sources[g] not in have]
        if unknown:
            raise UgtError(f"the student reads groups {unknown} that the env does not provide "
                           f"(it has {', '.join(sorted(have))}); distil it with the env's groups")
        if self.setting == "state":
            self._featurizer = env_featurizer(env, self.encoder, self.enc_ckpt)
        self._bound = True

    @torch.no_grad()
    def object_feature(self, env) -> torch.Tensor:
        """[W, feature_dim]: the feature the student gets for the env's current state (state: S-Encoder of
        the posed canonical cloud; vision: V-Encoder of the partial cloud, as distillation computes it)."""
        if not self._bound:
            raise UgtError("StudentPolicy used before bind(env); the evaluator binds each env first")
        if self.setting == "vision":
            from ugt.student.features import partial_features

            return partial_features(self.encoder, self.enc_ckpt, env.obs_group("partial_cloud"),
                                    env.obs_group("partial_count"))
        return self._featurizer(env)

    @torch.no_grad()
    def act(self, env) -> torch.Tensor:
        if not self._bound:
            raise UgtError("StudentPolicy.act before bind(env); the evaluator binds each env first")
        feature = env.obs_group("object_feature")
        feature.copy_(self.object_feature(env))
        obs = {g: feature if g == "object_feature" else env.obs_group(self.sources[g]) for g in self.groups}
        bf16 = self.cfg.bf16 and self.device.type == "cuda"  # as trained (train_student's autocast)
        with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=bf16):
            action = self.model(obs)
        return action.float().clamp_(-1.0, 1.0)

    def describe(self) -> dict:
        out = {"kind": "student", "checkpoint": str(self.file), "step": self.step, "setting": self.setting,
               "parameters": self.model.count_parameters(), "groups": dict(self.model.groups)}
        if self.setting == "vision":
            out.update({"v_encoder": self.encoder_path, "sources": self.sources,
                        "cameras": self.cameras, "cameras_from": "distill.json" if self.cameras else "env config"})
        else:
            out["s_encoder"] = self.encoder_path
        return out


def _dagger_module():
    # The teachers' and the DAgger student's policies live with the DAgger baseline (they share its
    # MultiTeacher); imported on use so that `ugt eval --policy student:...` needs no rsl-rl import.
    from ugt.student import dagger

    return dagger


# kind -> factory(path, s_encoder, device[, v_encoder=]); other stages may add theirs (v_encoder is passed
# only when given, and only the student takes it).
POLICIES: dict[str, Callable[..., Policy]] = {
    "student": lambda path, s_encoder, device, v_encoder=None: StudentPolicy(path, s_encoder, device, v_encoder),
    "teachers": lambda path, s_encoder, device: _dagger_module().TeachersPolicy(path, device),
    "dagger": lambda path, s_encoder, device: _dagger_module().DaggerPolicy(path, device),
}


def make_policy(spec: str, s_encoder=None, device="cpu", v_encoder=None) -> Policy:
    """A policy from ``KIND:PATH`` (``student:CKPT``, ``dagger:DIR`` or ``teachers:DIR``)."""
    kind, sep, path = str(spec).partition(":")
    if not sep or kind not in POLICIES or not path:
        raise UgtError(f"--policy {spec!r}: write KIND:PATH with KIND one of {', '.join(POLICIES)} "
                       f"(e.g. student:runs/student/checkpoint.pt)")
    if v_encoder is not None and kind != "student":
        raise UgtError(f"--v-encoder is for a vision-setting student (student:CKPT), not --policy {kind}:...; drop it")
    policy = POLICIES[kind](path, s_encoder, device, **({"v_encoder": v_encoder} if v_encoder is not None else {}))
    if not isinstance(policy, Policy):
        raise UgtError(f"--policy {spec}: the {kind} factory returned {type(policy).__name__}, not a Policy")
    return policy


__all__ = ["Policy", "StudentPolicy", "POLICIES", "make_policy"]

"""Policies the evaluator can run: a small protocol, the student, the DAgger student and the teachers.

A policy is bound to each GraspEnv the evaluator builds (one per batch of objects) and then asked for the
deterministic action of every world each step. It reads what it needs from the env itself (observation
groups, object poses), so the evaluator stays policy-agnostic.

``--policy`` specs: ``student:CKPT`` (a ``ugt distill`` checkpoint file or run folder), ``dagger:DIR``
(the ``ugt dagger`` baseline's run folder) and
``teachers:DIR`` (the per-object PPO teachers of ``ugt teach``, each world answered by its own object's
teacher).
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Protocol, runtime_checkable

import torch

from ugt import UgtError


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


def _student_file(path: str | Path) -> Path:
    from ugt.student.train import CHECKPOINT

    p = Path(path)
    f = p / CHECKPOINT if p.is_dir() else p
    if not f.is_file():
        raise UgtError(f"no student checkpoint at {f}: pass the checkpoint.pt (or the run folder) `ugt distill` wrote")
    return f


class StudentPolicy:
    """The distilled UniGraspTransformer: the env's observation groups plus the object feature of the posed
    cloud, computed each step from the env's object poses with the encoder the student was distilled with."""

    def __init__(self, checkpoint: str | Path, s_encoder: str | Path | None = None, device="cpu"):
        from ugt.encoders import load_encoder
        from ugt.student.distill import file_sha256, read_distill_record
        from ugt.student.train import StudentConfig, build_model, load_checkpoint

        self.file = _student_file(checkpoint)
        saved = load_checkpoint(self.file)
        if not isinstance(saved, dict) or "model" not in saved or "config" not in saved:
            raise UgtError(f"{self.file}: not a student checkpoint (no model/config); pass the one `ugt distill` wrote")
        self.cfg = StudentConfig(**saved["config"])
        self.step = int(saved.get("step", 0))
        record = read_distill_record(self.file) or {}
        self.setting = record.get("setting", "state")
        if self.setting != "state":
            raise UgtError(f"{self.file} is a {self.setting}-setting student; evaluating it needs the vision "
                           f"rollout (partial clouds each step), which is not built yet")
        enc_rec = record.get("encoder", {})
        if s_encoder is None:
            s_encoder = enc_rec.get("path")
            if s_encoder is None:
                raise UgtError(f"{self.file} records no encoder; pass --s-encoder CKPT (the one it was distilled with)")
        from ugt.student.distill import encoder_file

        enc_file = encoder_file(s_encoder)
        if enc_rec.get("sha256") and file_sha256(enc_file) != enc_rec["sha256"]:
            raise UgtError(f"--s-encoder {s_encoder} is not the encoder {self.file} was distilled with "
                           f"({enc_rec.get('path')}); pass that one")
        self.device = torch.device(device)
        self.encoder, self.enc_ckpt = load_encoder(enc_file, self.device)
        if self.enc_ckpt.get("kind") != "s":
            raise UgtError(f"--s-encoder {s_encoder} is a V-Encoder; pass the S-Encoder the student was distilled with")
        self.model = build_model(self.cfg)
        self.model.load_state_dict(saved["model"])
        self.model.to(self.device).eval()  # eval: dropout off, so the action is deterministic
        self.groups = list(self.model.groups)
        self.encoder_path = str(enc_file)
        self.name = f"student:{self.file}"
        self._featurizer = None

    def bind(self, env) -> None:
        import warp as wp

        from ugt.student.features import ObjectFeaturizer, stack_clouds

        if env.torch_device != self.device:  # the env decides where things run
            self.device = env.torch_device
            self.model.to(self.device)
            self.encoder.to(self.device)
        unknown = [g for g in self.groups if g != "object_feature" and g not in env.layout]
        if unknown:
            raise UgtError(f"the student reads groups {unknown} that the env does not provide "
                           f"(it has {', '.join(env.layout)}); distil it with the env's groups")
        self._featurizer = ObjectFeaturizer(self.encoder, self.enc_ckpt, stack_clouds([o.cloud for o in env.objects]))
        self._world_object = torch.as_tensor(env.world_objects, dtype=torch.long, device=self.device)
        self._obj_body = wp.to_torch(env.scene.obj_body).long()

    def object_pose(self, env) -> torch.Tensor:
        """[W, 7] (x, y, z, qx, qy, qz, qw) of each world's object, read on the device (no host copy)."""
        import warp as wp

        return wp.to_torch(env.scene.state_0.body_q)[self._obj_body]  # state_0 is re-read: the scene may swap it

    @torch.no_grad()
    def act(self, env) -> torch.Tensor:
        if self._featurizer is None:
            raise UgtError("StudentPolicy.act before bind(env); the evaluator binds each env first")
        feature = env.obs_group("object_feature")
        feature.copy_(self._featurizer(self._world_object, self.object_pose(env)))
        obs = {g: env.obs_group(g) for g in self.groups}
        bf16 = self.cfg.bf16 and self.device.type == "cuda"  # as trained (train_student's autocast)
        with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=bf16):
            action = self.model(obs)
        return action.float().clamp_(-1.0, 1.0)

    def describe(self) -> dict:
        return {"kind": "student", "checkpoint": str(self.file), "step": self.step, "setting": self.setting,
                "s_encoder": self.encoder_path, "parameters": self.model.count_parameters(),
                "groups": dict(self.model.groups)}


def _dagger_module():
    # The teachers' and the DAgger student's policies live with the DAgger baseline (they share its
    # MultiTeacher); imported on use so that `ugt eval --policy student:...` needs no rsl-rl import.
    from ugt.student import dagger

    return dagger


# kind -> factory(path, s_encoder, device); other stages may add theirs.
POLICIES: dict[str, Callable[..., Policy]] = {
    "student": lambda path, s_encoder, device: StudentPolicy(path, s_encoder, device),
    "teachers": lambda path, s_encoder, device: _dagger_module().TeachersPolicy(path, device),
    "dagger": lambda path, s_encoder, device: _dagger_module().DaggerPolicy(path, device),
}


def make_policy(spec: str, s_encoder=None, device="cpu") -> Policy:
    """A policy from ``KIND:PATH`` (``student:CKPT`` or ``teachers:DIR``)."""
    kind, sep, path = str(spec).partition(":")
    if not sep or kind not in POLICIES or not path:
        raise UgtError(f"--policy {spec!r}: write KIND:PATH with KIND one of {', '.join(POLICIES)} "
                       f"(e.g. student:runs/student/checkpoint.pt)")
    policy = POLICIES[kind](path, s_encoder, device)
    if not isinstance(policy, Policy):
        raise UgtError(f"--policy {spec}: the {kind} factory returned {type(policy).__name__}, not a Policy")
    return policy


__all__ = ["Policy", "StudentPolicy", "POLICIES", "make_policy"]

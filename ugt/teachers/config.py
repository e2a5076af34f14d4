"""The ``teach:`` and ``rollout:`` config sections (defaults = the paper's teacher, reference.md "Teachers")."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from ugt.config import StrictModel
from ugt.sim.cameras import CameraConfig
from ugt.sim.env import EnvConfig


# The activations rsl-rl's MLPs take (rsl_rl.utils.resolve_nn_activation, rsl-rl-lib 5.x).
Activation = Literal["elu", "selu", "relu", "crelu", "lrelu", "tanh", "sigmoid", "softplus", "gelu", "swish", "mish",
                     "identity"]


class ModelConfig(StrictModel):
    """Actor and critic MLPs (same hidden sizes); the actor has a 24-d Gaussian head."""

    hidden_dims: list[int] = Field(default_factory=lambda: [1024, 1024, 512, 512], min_length=1)
    activation: Activation = "elu"
    init_std: float = Field(0.8, gt=0)
    obs_normalization: bool = False


class PPOConfig(StrictModel):
    """rsl-rl PPO arguments (names as rsl_rl.algorithms.PPO takes them)."""

    learning_rate: float = Field(3e-4, gt=0)
    schedule: Literal["adaptive", "fixed"] = "adaptive"
    desired_kl: float = Field(0.016, gt=0)
    gamma: float = Field(0.96, gt=0, le=1)
    lam: float = Field(0.95, ge=0, le=1)
    num_learning_epochs: int = Field(5, ge=1)
    num_mini_batches: int = Field(4, ge=1)
    clip_param: float = Field(0.2, gt=0)
    max_grad_norm: float = Field(1.0, gt=0)
    value_loss_coef: float = Field(1.0, ge=0)
    entropy_coef: float = Field(0.0, ge=0)  # the paper gives none; rsl-rl's 0.01 default would differ silently
    use_clipped_value_loss: bool = True


class TeachConfig(StrictModel):
    """The ``teach`` section: one PPO teacher per object, trained on that object's training poses."""

    worlds: int = Field(1000, ge=1)  # worlds per teacher
    iterations: int = Field(10_000, ge=1)  # PPO updates; env steps = iterations * num_steps_per_env * worlds
    # Wall-clock budget per teacher (minutes of its own training loop, summed over resumes); None = none.
    # A teacher that spends it is finished (done.json says so) even below ``iterations``: a lease-sized run.
    max_minutes: float | None = Field(None, gt=0)
    num_steps_per_env: int = Field(16, ge=1)
    checkpoint_every: int = Field(500, ge=1)  # iterations between checkpoints (the last one is always saved)
    keep_checkpoints: int = Field(2, ge=1)  # older model_<it>.pt files are deleted (about 60 MB each at paper size)
    together: int = Field(1, ge=1)  # K: objects trained at once in one env (K independent policies)
    # K teachers together: one batched PPO update for all K (ugt.teachers.batched: rsl-rl's PPO.update, term by
    # term, K at once) instead of K separate rsl-rl updates, which left the GPU waiting on the host.
    batched_update: bool = True
    # TF32 tensor-core matmuls for the teachers' networks on Ampere or newer GPUs (torch's "high" float32
    # matmul precision); off by default until measured (tools/bench_ppo_update.py times both).
    tf32: bool = False
    # rsl-rl's init_at_random_ep_len: each world's first episode starts at a random step, so every PPO batch
    # mixes episode phases instead of all 1,024 worlds sitting at the same step. The authors' dedicated
    # teachers do this (dedicated_policy.yaml `random_time: True`: their first reset draws the progress in [0, T)).
    # Every training call does it, a resumed one too (its new env would start all worlds at step 0).
    random_episode_start: bool = True
    model: ModelConfig = Field(default_factory=ModelConfig)
    ppo: PPOConfig = Field(default_factory=PPOConfig)
    logger: Literal["tensorboard", "none"] = "tensorboard"  # none: no TensorBoard files (checkpoints still are)
    eval_episodes: int = Field(1000, ge=1)  # `ugt teach eval`: episodes per object on its evaluation poses
    eval_worlds: int = Field(1000, ge=1)
    device: str = "auto"  # auto = cuda if available, else cpu
    seed: int = 0
    env: EnvConfig = Field(default_factory=EnvConfig)  # device/seed here are replaced by the two above


class RolloutConfig(StrictModel):
    """The ``rollout`` section: teachers' deterministic actions from the rollout poses into the store."""

    trajectories_per_object: int = Field(1000, ge=1)  # M successful trajectories kept per object
    worlds: int = Field(1000, ge=1)
    trim_after_success: int = Field(60, ge=0)  # keep steps up to min(last success, first success + this)
    # Which episodes count as successful: "success", the sticky flag (the paper's and its code's: the object
    # reached the goal at some step), or "held", also still at the goal after the last step (session 21: every
    # kept trajectory of the 100% box teacher left the goal within 32 steps, the box carried above it and back
    # down to the table, and a student learns that from them). The default is the paper's.
    keep: Literal["success", "held"] = "success"
    # Gaussian noise (std, in action units) added to the teacher's mean action before it is applied; the clean
    # mean action is what is stored (DART, Laskey et al. 2017). A student trained on the teacher's own path only
    # never sees how to come back from a small error of its own: session 23's students kept a hold the teacher
    # handed them for ~100 steps and lost it (tools/student_handover.py). 0, the paper's: no noise.
    action_noise: float = Field(0.0, ge=0.0, le=1.0)
    # DAgger's beta (Ross et al. 2011) for a DAgger rollout (ugt rollout --policy): each world and step, with this
    # probability the teacher's action is applied instead of the acting policy's (drawn from rollout.seed); the
    # label stays the teacher's. 0: the acting policy alone (beta = 0). Without an acting policy the teachers act
    # anyway: it changes nothing there (so one preset serves the pipeline's teacher rollout and its DAgger rounds).
    teacher_mix: float = Field(0.0, ge=0.0, le=1.0)
    chunk_steps: int = Field(8192, ge=1)  # store chunk size in steps (a chunk holds whole episodes)
    device: str = "auto"
    seed: int = 0
    # None: the teacher's own env config (from its config.json); given: used instead (e.g. tests).
    env: EnvConfig | None = None
    # Vision setting: render the cameras during rollout and also store partial_cloud, partial_count,
    # vision_object_state and vision_distance per step (the V-Encoder's pairs and the vision student's
    # inputs). The teacher still acts on its state observation. This flag, not env.vision, decides.
    vision: bool = False
    cameras: CameraConfig = Field(default_factory=CameraConfig)

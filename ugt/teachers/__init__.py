"""Per-object PPO teachers (rsl-rl-lib): training (one at a time or K in one env), evaluation, rollout.

``train_teacher`` / ``train_teachers_together`` write ``OUT/<object_id>/`` (config.json, TensorBoard
events, model_<it>.pt checkpoints, done.json); ``evaluate_teachers`` and ``rollout_teachers`` read it.
"""

from ugt.teachers.config import ModelConfig, PPOConfig, RolloutConfig, TeachConfig

__all__ = ["ModelConfig", "PPOConfig", "RolloutConfig", "TeachConfig"]

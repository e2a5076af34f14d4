"""The universal student policy (UniGraspTransformer) and its offline trainer.

The model imports torch only; the trainer (pydantic config, checkpoints) loads on first use so that
``from ugt.student import UniGraspTransformer`` works where only torch is installed (the GPU bench).
"""

from ugt.student.model import (
    ACTION_DIM,
    STATE_GROUPS,
    VISION_GROUPS,
    Block,
    TorchEncoderStudent,
    UniGraspTransformer,
    copy_from_torch_encoder,
)

_TRAIN = ("StudentConfig", "build_model", "train_student", "synthetic_batches", "student_loss", "load_checkpoint")

__all__ = ["ACTION_DIM", "STATE_GROUPS", "VISION_GROUPS", "Block", "TorchEncoderStudent", "UniGraspTransformer",
           "copy_from_torch_encoder", *_TRAIN]


def __getattr__(name):
    if name in _TRAIN:
        from ugt.student import train

        return getattr(train, name)
    raise AttributeError(f"module 'ugt.student' has no attribute {name!r}")

"""The training library (layer 3): one trainer over any recipe."""

from torchrl_cdc.training.config import TrainConfig
from torchrl_cdc.training.trainer import Trainer

__all__ = ["TrainConfig", "Trainer"]

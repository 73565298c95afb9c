"""The training library (layer 3): one trainer over any recipe."""

from torchrl_cdc.training.config import TrainConfig
from torchrl_cdc.training.run_loader import LoadedRun, load_run, load_run_configs, make_run_env
from torchrl_cdc.training.trainer import Trainer

__all__ = ["LoadedRun", "TrainConfig", "Trainer", "load_run", "load_run_configs", "make_run_env"]

"""Loss modules: :class:`CDCLoss` (paper Section 3.4)."""

from torchrl_cdc.objectives.cdc_loss import CDCLoss

__all__ = ["CDCLoss"]

"""Loss modules: :class:`CDCLoss` (paper Section 3.4)."""

from torchrl_cdc.objectives.cdc_loss import CDCLoss
from torchrl_cdc.objectives.flags import broadcast_root_flags

__all__ = ["CDCLoss", "broadcast_root_flags"]

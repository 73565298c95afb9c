"""Float32 islands inside a mixed-precision update (``TrainConfig.precision="bfloat16"``).

Under ``torch.autocast`` with bfloat16 (8 bits of mantissa), a value near 2 is rounded to steps
of about 0.008. Two outputs are too fine for that and are computed in float32 from their
(autocast) inputs: the critic's Q read-out (Eq. 8), whose TD errors late in training are of
that size, and the connectivity strengths ``s_uv`` (Eq. 2), on which the heat kernel's stable
times (Eq. 5) depend, so that an update sees the kernel the collecting policy saw.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn


def in_float32(module: nn.Module, inputs: Tensor) -> Tensor:
    """``module(inputs)`` in float32 with autocast disabled around it; outside autocast, plain
    ``module(inputs)`` (so a float64 module keeps float64)."""
    if not torch.is_autocast_enabled(inputs.device.type):
        return module(inputs)
    with torch.autocast(inputs.device.type, enabled=False):
        return module(inputs.float())


__all__ = ["in_float32"]

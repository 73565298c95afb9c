"""The communication layer's settings (paper Eqs. 1-6), shared by the recipes that communicate.

:class:`CommunicationConfig` is mixed into :class:`~torchrl_cdc.algorithms.CDCConfig` and
:class:`~torchrl_cdc.algorithms.IPPOHeatKernelConfig`, so both read, check and record the
graph builder's and the weighting's settings the same way.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

from torchrl_cdc.modules import DEFAULT_DELTA, DEFAULT_TIME_STEP, WEIGHTINGS, default_times

# Which weighting reads each setting; the others leave it without effect.
_READERS = {"delta": "heat", "time_step": "heat", "fixed_time": "heat_fixed"}


@dataclass
class CommunicationConfig:
    """phi_c's message size, phi_s's hidden layers and how the messages are weighted.

    A mixin: list it before the recipe's own config class (``class C(CommunicationConfig,
    RecipeConfig)``), whose ``validate`` and ``unused_settings`` it extends.
    """

    message_dim: int = 64
    # phi_s's hidden layers; () is one linear layer on c_uv (the paper's text: (64, 64)).
    strength_hidden_sizes: tuple[int, ...] = ()
    weighting: str = "heat"
    delta: float = DEFAULT_DELTA
    # Spacing of the P = 300 diffusion times searched for the stable time (Eq. 5). The paper
    # gives P but not the spacing: 0.2 searches p in (0, 60]; 0.05 (the earlier default) makes
    # H_uu = 0.95 on every graph; 1.0 reads its "p = 1 to P" as integer times, which reach the
    # stationary kernel on a connected graph.
    time_step: float = DEFAULT_TIME_STEP
    fixed_time: float = 1.0
    # What a run saved before these fields existed was trained with, so it loads as it was.
    LEGACY_VALUES: ClassVar[dict[str, Any]] = {"strength_hidden_sizes": (64, 64), "time_step": 0.05}

    def weighting_kwargs(self) -> dict[str, Any]:
        """The keyword arguments of :class:`~torchrl_cdc.modules.MessageWeighting` these
        settings give: ``delta`` and the stable-time grid for ``"heat"``, the diffusion time
        for ``"heat_fixed"``, nothing for the rest."""
        if self.weighting == "heat":
            return {"delta": self.delta, "times": default_times(step=self.time_step)}
        if self.weighting == "heat_fixed":
            return {"p": self.fixed_time}
        return {}

    def unused_settings(self) -> dict[str, str]:
        unused = {
            name: f"only weighting {reader!r} reads it, not {self.weighting!r}"
            for name, reader in _READERS.items()
            if reader != self.weighting
        }
        return {**super().unused_settings(), **unused}  # type: ignore[misc]

    def validate(self) -> None:
        super().validate()  # type: ignore[misc]
        if self.weighting not in WEIGHTINGS:
            raise ValueError(f"weighting must be one of {WEIGHTINGS}, got {self.weighting!r}")
        if not 0.0 < self.delta < 1.0:
            raise ValueError(f"delta must be in (0, 1), got {self.delta}")
        if not self.time_step > 0.0:
            raise ValueError(f"time_step must be positive, got {self.time_step}")
        if self.message_dim <= 0:
            raise ValueError(f"message_dim must be positive, got {self.message_dim}")
        if any(size <= 0 for size in self.strength_hidden_sizes):
            raise ValueError(
                f"strength_hidden_sizes must be positive sizes, got {self.strength_hidden_sizes}"
            )

"""Message weighting of CDC: ``m_u = sum_v W_uv c_uv`` (paper Eq. 6), with W the heat kernel.

The default weighting is the stable heat kernel ``W_uv = H(p_hat_uv)_uv`` of the communication
graph (paper Eqs. 3-5, see :mod:`torchrl_cdc.modules.heat_kernel`). The paper's ablations,
adapted to Eq. 6's interface (they weight messages, where the paper's average observations), a
fixed-time variant and a no-communication reference sit behind the same interface:

``"heat"``
    the stable heat kernel (Eq. 5 selects ``p_hat`` per pair, Eq. 4 evaluates ``H``).
``"heat_fixed"``
    ``H(p)`` at one given diffusion time ``p`` (Eq. 4).
``"softmax"``
    ``softmax_v(S_uv)`` over the present agents, ``v = u`` included.
``"mean"``
    ``1 / n`` for every pair of present agents, ``v = u`` included (global average).
``"knn"``
    ``1 / k'`` on the ``k'`` strongest neighbours ``v != u`` (largest ``S_uv``; the paper's 2-NN
    takes the spatially nearest), with
    ``k' = min(k, n - 1)``; an agent with no other agent present falls back to its own message.
``"self"``
    the identity: each agent keeps only its self message ``c_uu`` (no communication, not one of
    the paper's ablations), the reference against which any communication must pay off.

The sum of Eq. 6 runs over all present agents, ``v = u`` included. Absent agents (``mask``
False) neither send nor receive: their rows and columns of ``W`` are 0, hence their message is 0.
Only ``heat``, ``heat_fixed`` and ``softmax`` pass gradients to the strengths; ``mean``,
``knn`` and ``self`` weights are constants.

:class:`MessageWeighting` is the plain :class:`torch.nn.Module`;
:class:`HeatKernelAttention` wraps it as a :class:`tensordict.nn.TensorDictModule` with
configurable keys. Neither knows anything of CDC's actor or loss.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torch import Tensor, nn

from torchrl_cdc.keys import AGENTS
from torchrl_cdc.modules.heat_kernel import (
    DEFAULT_DELTA,
    _as_times,
    _stable_heat_kernel,
    check_strength,
    fixed_time_heat_kernel,
)

__all__ = [
    "WEIGHTINGS",
    "HeatKernelAttention",
    "MessageWeighting",
]

WEIGHTINGS = ("heat", "heat_fixed", "softmax", "mean", "knn", "self")


DEFAULT_IN_KEYS: tuple[NestedKey, NestedKey] = (
    AGENTS.pairwise_message,
    AGENTS.connectivity,
)
DEFAULT_OUT_KEYS: tuple[NestedKey] = (AGENTS.message,)

# Relative tolerance of the symmetry check on the strengths.
_SYMMETRY_RTOL = 1e-5


class MessageWeighting(nn.Module):
    """Weights ``W`` (..., N, N) from connectivity strengths and the messages of Eq. 6.

    Args:
        weighting: one of :data:`WEIGHTINGS`.

    Keyword Args:
        delta: threshold of Eq. 5 (``"heat"``).
        times: 1-D grid of diffusion times (``"heat"``); defaults to 0.2, 0.4, ..., 60.0.
        p: diffusion time (``"heat_fixed"``).
        k: number of neighbours (``"knn"``).
        check_values: check that the strengths are finite, non-negative and symmetric, and raise
            ValueError otherwise. Costs a device synchronisation; shapes are always checked.
    """

    def __init__(
        self,
        weighting: str = "heat",
        *,
        delta: float = DEFAULT_DELTA,
        times: Tensor | Sequence[float] | None = None,
        p: float = 1.0,
        k: int = 2,
        check_values: bool = True,
    ) -> None:
        super().__init__()
        if weighting not in WEIGHTINGS:
            raise ValueError(f"unknown weighting {weighting!r}; expected one of {WEIGHTINGS}")
        if not delta > 0:
            raise ValueError(f"delta must be positive, got {delta}")
        if not (math.isfinite(p) and p >= 0):
            raise ValueError(f"p must be finite and non-negative, got {p}")
        if isinstance(k, bool) or not isinstance(k, int) or k < 1:
            raise ValueError(f"k must be a positive integer, got {k!r}")
        grid = _as_times(times, torch.device("cpu"))
        self.weighting = weighting
        self.delta = float(delta)
        self.p = float(p)
        self.k = k
        self.check_values = check_values
        # A buffer follows .to(device); not persistent, so state dicts stay empty.
        self.register_buffer("times", grid.detach().clone(), persistent=False)

    def _apply(self, fn, recurse=True):
        # The stable-time search runs in float64: a cast of the module (.half(), .bfloat16(),
        # .to(dtype)) moves the grid with it but keeps it float64, where bfloat16 would round
        # 0.2 ... 60 onto repeated points that the ratio test then reads as stable.
        grid = self.times
        super()._apply(fn, recurse)
        self.times = grid.to(self.times.device)
        return self

    def extra_repr(self) -> str:
        extra = {"heat": f"delta={self.delta}", "heat_fixed": f"p={self.p}", "knn": f"k={self.k}"}
        return ", ".join(filter(None, [repr(self.weighting), extra.get(self.weighting, "")]))

    def weights(self, strength: Tensor, mask: Tensor | None = None) -> Tensor:
        """The weight matrix ``W`` (..., N, N) for strengths (..., N, N) and mask (..., N)."""
        self._check_strength(strength, mask)
        return self._weights(strength, mask)

    def _weights(self, strength: Tensor, mask: Tensor | None) -> Tensor:
        if self.weighting == "heat":
            return _stable_heat_kernel(strength, self.times, self.delta, mask)
        if self.weighting == "heat_fixed":
            return fixed_time_heat_kernel(strength, self.p, mask=mask)
        present = self._present(strength, mask)
        pair = present.unsqueeze(-1) & present.unsqueeze(-2)
        if self.weighting == "softmax":
            logits = strength.masked_fill(~pair, torch.finfo(strength.dtype).min)
            return torch.softmax(logits, dim=-1) * pair
        if self.weighting == "mean":
            count = present.sum(-1, keepdim=True).clamp_min(1).unsqueeze(-1)
            return pair.to(strength.dtype) / count
        if self.weighting == "self":
            eye = torch.eye(strength.shape[-1], dtype=torch.bool, device=strength.device)
            return (pair & eye).to(strength.dtype)
        return self._knn(strength.detach(), present, pair)

    def forward(
        self, messages: Tensor, strength: Tensor, mask: Tensor | None = None
    ) -> tuple[Tensor, Tensor]:
        """Messages ``m_u = sum_v W_uv c_uv`` (..., N, F) and the weights ``W`` (..., N, N).

        Args:
            messages: pairwise messages ``c`` (..., N, N, F); ``c[..., u, v, :]`` is ``c_uv``.
            strength: connectivity strengths ``S`` (..., N, N), symmetric and non-negative.
            mask: optional (..., N) bool, False for absent agents (broadcastable to the batch).
        """
        self._check_strength(strength, mask)
        self._check_messages(messages, strength)
        weights = self._weights(strength, mask)
        message = torch.einsum("...uv,...uvf->...uf", weights.to(messages.dtype), messages)
        return message, weights

    def _knn(self, strength: Tensor, present: Tensor, pair: Tensor) -> Tensor:
        n = strength.shape[-1]
        eye = torch.eye(n, dtype=torch.bool, device=strength.device)
        neighbour = pair & ~eye
        k = min(self.k, n - 1)
        chosen = torch.zeros_like(neighbour)
        if k > 0:
            scores = strength.masked_fill(~neighbour, float("-inf"))
            top = scores.topk(k, dim=-1).indices
            chosen = chosen.scatter(-1, top, True) & neighbour
        count = chosen.sum(-1, keepdim=True)
        # No neighbour present: the agent keeps its own message, as every other weighting does.
        alone = (count == 0) & present.unsqueeze(-1)
        chosen = chosen | (alone & eye)
        return chosen.to(strength.dtype) / chosen.sum(-1, keepdim=True).clamp_min(1)

    @staticmethod
    def _present(strength: Tensor, mask: Tensor | None) -> Tensor:
        if mask is None:
            return torch.ones(strength.shape[:-1], dtype=torch.bool, device=strength.device)
        return mask.expand(strength.shape[:-1])

    def _check_strength(self, strength: Tensor, mask: Tensor | None) -> None:
        check_strength(strength, mask)
        if not self.check_values:
            return
        values = strength.detach()
        scale = values.abs().amax(dim=(-2, -1), keepdim=True)
        problems = torch.stack(
            [
                ~torch.isfinite(values).all(),
                (values < 0).any(),
                ((values - values.mT).abs() > _SYMMETRY_RTOL * scale).any(),
            ]
        )
        # One device sync per forward; which check failed is looked up only when one did.
        if not bool(problems.any()):
            return
        if problems[0]:
            raise ValueError("strength contains NaN or Inf")
        if problems[1]:
            raise ValueError("strength must be non-negative (connectivity weights in [0, 1])")
        raise ValueError("strength must be symmetric: S_uv == S_vu")

    @staticmethod
    def _check_messages(messages: Tensor, strength: Tensor) -> None:
        if messages.dim() != strength.dim() + 1 or messages.shape[:-1] != strength.shape:
            raise ValueError(
                f"messages must have shape (..., N, N, F) matching strength "
                f"{tuple(strength.shape)}, got {tuple(messages.shape)}"
            )


class _KeyedWeighting(nn.Module):
    """Adapts :class:`MessageWeighting` to the positional in/out keys of a TensorDictModule."""

    def __init__(self, weighting: MessageWeighting, return_weights: bool) -> None:
        super().__init__()
        self.weighting = weighting
        self.return_weights = return_weights

    def forward(
        self, messages: Tensor, strength: Tensor, mask: Tensor | None = None
    ) -> Tensor | tuple[Tensor, Tensor]:
        message, weights = self.weighting(messages, strength, mask)
        return (message, weights) if self.return_weights else message


class HeatKernelAttention(TensorDictModule):
    """CDC's heat-kernel attention as a TensorDictModule: reads ``c`` and ``S``, writes ``m``.

    Reads pairwise messages (..., N, N, F) and connectivity strengths (..., N, N) from
    ``in_keys``, writes the agents' messages ``m_u = sum_v W_uv c_uv`` (..., N, F) to
    ``out_keys`` (Eq. 6) and, if ``weights_key`` is set, the weight matrix ``W`` (..., N, N).
    See :class:`MessageWeighting` for the weightings and their arguments.

    Args:
        weighting: ``"heat"`` (default), ``"heat_fixed"``, ``"softmax"``, ``"mean"``, ``"knn"``
            or ``"self"``.

    Keyword Args:
        in_keys: (messages key, strengths key). Defaults to
            ``(("agents", "pairwise_message"), ("agents", "connectivity"))``.
        out_keys: (message key,). Defaults to ``(("agents", "message"),)``.
        weights_key: where to also write ``W`` (e.g. ``("agents", "heat_kernel")``); not
            written if None.
        mask_key: key of an optional (..., N) bool mask of present agents; all agents are
            present if None or if the key is missing from the input.
        delta, times, p, k, check_values: see :class:`MessageWeighting`.

    Example:
        >>> from tensordict import TensorDict
        >>> module = HeatKernelAttention(weights_key=("agents", "heat_kernel"))
        >>> s = torch.rand(8, 4, 4)
        >>> td = TensorDict(
        ...     {
        ...         "agents": {
        ...             "pairwise_message": torch.randn(8, 4, 4, 16),
        ...             "connectivity": s + s.mT,
        ...         }
        ...     },
        ...     batch_size=[8],
        ... )
        >>> module(td)["agents", "message"].shape
        torch.Size([8, 4, 16])
    """

    def __init__(
        self,
        weighting: str = "heat",
        *,
        in_keys: Sequence[NestedKey] = DEFAULT_IN_KEYS,
        out_keys: Sequence[NestedKey] = DEFAULT_OUT_KEYS,
        weights_key: NestedKey | None = None,
        mask_key: NestedKey | None = None,
        delta: float = DEFAULT_DELTA,
        times: Tensor | Sequence[float] | None = None,
        p: float = 1.0,
        k: int = 2,
        check_values: bool = True,
    ) -> None:
        in_keys, out_keys = list(in_keys), list(out_keys)
        if len(in_keys) != 2:
            raise ValueError(f"in_keys must be (messages key, strengths key), got {in_keys}")
        if len(out_keys) != 1:
            raise ValueError(f"out_keys must be (message key,), got {out_keys}")
        core = MessageWeighting(
            weighting, delta=delta, times=times, p=p, k=k, check_values=check_values
        )
        if mask_key is not None:
            in_keys.append(mask_key)
        if weights_key is not None:
            out_keys.append(weights_key)
        super().__init__(
            _KeyedWeighting(core, return_weights=weights_key is not None),
            in_keys=in_keys,
            out_keys=out_keys,
        )

    @property
    def weighting(self) -> MessageWeighting:
        """The underlying :class:`MessageWeighting`."""
        return self.module.weighting

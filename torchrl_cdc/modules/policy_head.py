"""Action selector ``a_u = phi_p(m_u)`` (paper Eq. 7), shared by all agents.

Continuous actions are deterministic and bounded to the action spec (a scaled ``tanh``); the
collector adds exploration noise with TorchRL's ``AdditiveGaussianModule`` or
``OrnsteinUhlenbeckProcessModule``. Discrete actions are one-hot: under exploration (and in the
loss, as in the paper) they are straight-through Gumbel-softmax samples, so gradients reach the
logits; under ``ExplorationType.DETERMINISTIC``, ``MODE`` or ``MEAN`` (the types under which
TorchRL's noise modules add no noise) they are the greedy one-hot. They are floating point, for
the straight-through gradient, where VMAS's ``OneHot`` spec is integer: ``spec.is_in`` says
no to them, while the VMAS envs take them as they are.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torch import nn
from torch.nn import functional as F
from torchrl.data import Bounded, OneHot
from torchrl.envs.utils import ExplorationType, exploration_type
from torchrl.modules import MLP

from torchrl_cdc.keys import AGENTS


class _MLPHead(nn.Module):
    """``phi_p``: an MLP from the message ``m_u`` to ``outputs`` values."""

    def __init__(
        self,
        message_dim: int,
        outputs: int,
        hidden_sizes: Sequence[int],
        activation: type[nn.Module],
    ) -> None:
        super().__init__()
        self.net = MLP(
            in_features=message_dim,
            out_features=outputs,
            num_cells=list(hidden_sizes),
            activation_class=activation,
        )


class ContinuousHead(_MLPHead):
    """Deterministic bounded action ``low + (tanh(x) + 1) / 2 * (high - low)``, and ``x`` itself.

    ``x`` (the pre-activation) is returned so that a loss can keep it out of ``tanh``'s flat
    tails, where the actor's gradient vanishes (see ``CDCLoss(action_penalty=...)``).
    """

    def __init__(
        self,
        message_dim: int,
        action_dim: int,
        low: torch.Tensor | float,
        high: torch.Tensor | float,
        hidden_sizes: Sequence[int] = (64, 64),
        activation: type[nn.Module] = nn.ReLU,
    ) -> None:
        super().__init__(message_dim, action_dim, hidden_sizes, activation)
        self.register_buffer("low", torch.as_tensor(low, dtype=torch.float32).reshape(-1))
        self.register_buffer("high", torch.as_tensor(high, dtype=torch.float32).reshape(-1))

    def forward(self, message: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        preactivation = self.net(message)
        unit = 0.5 * (torch.tanh(preactivation) + 1.0)
        return self.low + unit * (self.high - self.low), preactivation


class DiscreteHead(_MLPHead):
    """One-hot actions from logits; Gumbel-softmax (straight-through) when exploring."""

    def __init__(
        self,
        message_dim: int,
        n_actions: int,
        hidden_sizes: Sequence[int] = (64, 64),
        activation: type[nn.Module] = nn.ReLU,
        temperature: float = 1.0,
    ) -> None:
        super().__init__(message_dim, n_actions, hidden_sizes, activation)
        self.temperature = temperature

    def forward(self, message: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        logits = self.net(message)
        if exploration_type() in _GREEDY:
            action = F.one_hot(logits.argmax(-1), logits.shape[-1]).to(logits.dtype)
        else:
            action = F.gumbel_softmax(logits, tau=self.temperature, hard=True)
        return action, logits


_GREEDY = (ExplorationType.DETERMINISTIC, ExplorationType.MODE, ExplorationType.MEAN)


def per_agent_bounds(action_spec: Bounded) -> tuple[torch.Tensor, torch.Tensor]:
    """One agent's ``(low, high)`` of a ``Bounded`` spec whose leading dims are batch/agents.

    The head's parameters are shared by every agent (any team size), so every agent must have
    the same bounds; a spec where they differ is refused rather than clipped to agent 0's."""
    low, high = action_spec.space.low, action_spec.space.high
    flat_low, flat_high = low.reshape(-1, low.shape[-1]), high.reshape(-1, high.shape[-1])
    if not (bool((flat_low == flat_low[0]).all()) and bool((flat_high == flat_high[0]).all())):
        raise ValueError(
            "the action spec gives the agents different bounds; one shared policy head needs "
            f"the same per agent (low {low.tolist()}, high {high.tolist()})"
        )
    return flat_low[0], flat_high[0]


class PolicyHead(TensorDictModule):
    """``a_u = phi_p(m_u)`` as a TensorDictModule; the action type follows the env's action spec.

    Args:
        message_dim: size of ``m_u``.
        action_spec: the per-agent action spec (``env.full_action_spec["agents", "action"]``); a
            ``Bounded`` spec gives continuous actions, a ``OneHot`` spec gives discrete
            ones. ``Categorical`` specs are not supported: build the env with
            one-hot actions (``categorical_actions=False`` in VMAS) so the critic sees vectors.
        logits_key, preactivation_key: where discrete heads write their logits and continuous
            heads the pre-``tanh`` output.
        extra_in_keys, extra_in_features: further inputs concatenated to ``m_u`` (e.g. the
            agent's own observation, a variant outside the paper's Eq. 7) and their total size.
    """

    def __init__(
        self,
        message_dim: int,
        action_spec,
        hidden_sizes: Sequence[int] = (64, 64),
        *,
        activation: type[nn.Module] = nn.ReLU,
        in_key: NestedKey = AGENTS.message,
        action_key: NestedKey = AGENTS.action,
        logits_key: NestedKey = AGENTS.logits,
        preactivation_key: NestedKey = AGENTS.action_preactivation,
        extra_in_keys: Sequence[NestedKey] = (),
        extra_in_features: int = 0,
    ) -> None:
        in_features = message_dim + extra_in_features
        if isinstance(action_spec, OneHot):
            module: nn.Module = DiscreteHead(
                in_features, action_spec.shape[-1], hidden_sizes, activation
            )
            out_keys = [action_key, logits_key]
            is_discrete = True
        elif isinstance(action_spec, Bounded):
            low, high = per_agent_bounds(action_spec)
            module = ContinuousHead(
                in_features, action_spec.shape[-1], low, high, hidden_sizes, activation
            )
            out_keys = [action_key, preactivation_key]
            is_discrete = False
        else:
            raise ValueError(
                f"PolicyHead supports Bounded (continuous) and OneHot (discrete) action specs, got "
                f"{type(action_spec).__name__}. "
                "For VMAS discrete actions pass categorical_actions=False."
            )
        if extra_in_keys:
            module = _Concatenated(module)
        super().__init__(module, in_keys=[in_key, *extra_in_keys], out_keys=out_keys)
        self.is_discrete = is_discrete
        # What a penalty on the head's raw output reads (CDCLoss's ``action_penalty``).
        self.preactivation_key = logits_key if is_discrete else preactivation_key


class _Concatenated(nn.Module):
    """Runs ``head`` on its inputs concatenated along the feature dimension."""

    def __init__(self, head: nn.Module) -> None:
        super().__init__()
        self.head = head

    def forward(self, *inputs: torch.Tensor):
        return self.head(torch.cat(inputs, dim=-1))

"""How fast each shape of the recurrent critic (Eq. 8) fits the value of a fixed behaviour.

The critic's input encoder and its Q head decide whether CDC leaves the reward plateau within the
paper's budget (the learning-efficiency screen). This isolates the critic from the rest of the
learning loop: transitions from a fixed behaviour policy, each labelled with its Monte-Carlo
return ``G_t = sum_{k < H} gamma^k r_{t+k}`` over the same number ``H`` of steps ahead, and
each critic shape regressed on them from the same initialisation seeds, with Adam at the paper's
critic learning rate. Reported: the held-out mean squared error over the variance of ``G`` (1
is the error of predicting the mean) after a number of steps.

Regression on Monte-Carlo returns is not TD learning: it measures how fast a shape can
represent the value, not the bootstrapped targets' own dynamics.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase
from torchrl.objectives.value.functional import reward2go

from torchrl_cdc.keys import AGENTS
from torchrl_cdc.modules.critic import RecurrentQNetwork

CRITIC_SHAPES: dict[str, dict] = {
    "encoder + linear head (default)": {"input_encoder": True, "head_sizes": ()},
    "encoder + Tanh head": {"input_encoder": True, "head_sizes": (64,)},
    "raw input + linear head": {"input_encoder": False, "head_sizes": ()},
    "raw input + Tanh head (earlier default)": {"input_encoder": False, "head_sizes": (64,)},
}


@dataclass
class ValueDataset:
    """Joint observations ``[M, N, obs]``, actions ``[M, N, act]`` and returns ``[M]``, ordered
    episode-major, ``episode_length`` rows per episode."""

    observation: torch.Tensor
    action: torch.Tensor
    value: torch.Tensor
    episode_length: int = 1

    def split(self, held_out: float) -> tuple[ValueDataset, ValueDataset]:
        """The last ``held_out`` share of the episodes, whole, against the rest."""
        episodes = len(self.value) // self.episode_length
        cut = round(episodes * (1 - held_out)) * self.episode_length
        return self._rows(slice(None, cut)), self._rows(slice(cut, None))

    def _rows(self, rows: slice) -> ValueDataset:
        return ValueDataset(
            self.observation[rows], self.action[rows], self.value[rows], self.episode_length
        )


def returns_to_go(reward: torch.Tensor, gamma: float) -> torch.Tensor:
    """``G_t = r_t + gamma G_{t+1}`` along the last dimension (time), zero after the end."""
    done = torch.zeros_like(reward, dtype=torch.bool)
    done[..., -1] = True
    return reward2go(reward.unsqueeze(-1), done.unsqueeze(-1), gamma, time_dim=-2).squeeze(-1)


def collect_values(
    env: EnvBase,
    policy: Callable[[TensorDictBase], TensorDictBase] | None,
    steps: int,
    gamma: float,
    keep: int,
) -> ValueDataset:
    """``steps``-long episodes of ``policy`` (uniform random actions if ``None``); the first
    ``keep`` steps of each, labelled with the discounted team reward of the ``steps - keep``
    steps from it, ``G_t - gamma^H G_{t+H}`` with ``H = steps - keep``.

    Every label sees the same horizon (the critic does not see the time, so a return cut
    shorter for later steps would be noise to it); with ``gamma^H`` small it is close to the
    infinite one the TD-trained critic bootstraps to.
    """
    if not 0 < keep < steps:
        raise ValueError(
            f"keep must be in 1..{steps - 1} (steps are left to look ahead), got {keep}"
        )
    rollout = env.rollout(steps, policy, break_when_any_done=False)
    reward = rollout.get(("next", *AGENTS.reward))[..., 0, 0]  # [B, T]: the team's reward
    to_go = returns_to_go(reward, gamma)
    window = steps - keep
    value = to_go[:, :keep] - gamma**window * to_go[:, window : window + keep]
    observation = rollout.get(AGENTS.observation)[:, :keep]
    action = rollout.get(AGENTS.action)[:, :keep]
    return ValueDataset(observation.flatten(0, 1), action.flatten(0, 1), value.flatten(), keep)


def fit_critic(
    critic: RecurrentQNetwork,
    train: ValueDataset,
    test: ValueDataset,
    *,
    steps: int,
    report_at: Sequence[int],
    batch_size: int = 1024,
    lr: float = 1e-3,
    seed: int = 0,
) -> dict[int, float]:
    """Regress ``critic`` on ``train`` with Adam; the held-out normalised MSE at ``report_at``."""
    generator = torch.Generator().manual_seed(seed)
    optimiser = torch.optim.Adam(critic.parameters(), lr=lr)
    variance = test.value.var()
    errors = {}
    for step in range(1, steps + 1):
        rows = torch.randint(len(train.value), (batch_size,), generator=generator)
        predicted = critic(train.observation[rows], train.action[rows])[..., 0, 0]
        loss = (predicted - train.value[rows]).pow(2).mean()
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        if step in report_at:
            with torch.no_grad():
                predicted = critic(test.observation, test.action)[..., 0, 0]
            errors[step] = float((predicted - test.value).pow(2).mean() / variance)
    return errors


def compare_critic_shapes(
    train: ValueDataset,
    test: ValueDataset,
    *,
    steps: int,
    report_at: Sequence[int],
    seeds: Sequence[int],
    hidden_size: int = 64,
) -> dict[str, dict[int, list[float]]]:
    """Every shape of :data:`CRITIC_SHAPES` fitted from each seed's initialisation."""
    observation_dim, action_dim = train.observation.shape[-1], train.action.shape[-1]
    results: dict[str, dict[int, list[float]]] = {}
    for name, shape in CRITIC_SHAPES.items():
        per_step: dict[int, list[float]] = {step: [] for step in report_at}
        for seed in seeds:
            torch.manual_seed(seed)
            critic = RecurrentQNetwork(observation_dim, action_dim, hidden_size, **shape)
            errors = fit_critic(critic, train, test, steps=steps, report_at=report_at, seed=seed)
            for step, error in errors.items():
                per_step[step].append(error)
        results[name] = per_step
    return results


__all__ = [
    "CRITIC_SHAPES",
    "ValueDataset",
    "collect_values",
    "compare_critic_shapes",
    "fit_critic",
    "returns_to_go",
]

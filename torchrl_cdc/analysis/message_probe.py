"""Whether the messages tell a Line agent where its slot is: a probe of ``m_u`` (Eq. 6).

A Line agent observes its own velocity and position and the two landmarks, nothing of the
others; which of the evenly spaced targets is its own depends on where the others are, and
only its weighted message sum ``m_u = sum_v H_uv c_uv`` (Eq. 6) carries that. A small network
(the probe) is fitted on a run's greedy rollouts to predict each agent's displacement to its
matched target, once from the observation alone and once from the observation and ``m_u``.
Their errors bound what the policy head ``phi_p`` (Eq. 7) can know: the gap between them is
what the messages say about the spacing, and the error with ``m_u`` against the success
distance (0.05) says whether it is enough to succeed. A third probe, given instead the
agent's rank along the segment (which no agent observes), shows what counting the others
would tell it. A probe error near success distance, with a policy still missing it, points
at the policy's training, not at the messages.

Held-out rows are whole episodes (the probe is scored on episodes it never saw).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from torchrl_cdc.analysis.rollout import CommunicationRollout
from torchrl_cdc.analysis.shortfall import SETTLE_STEPS
from torchrl_cdc.envs.base import check_positive_int
from torchrl_cdc.envs.formation import SUCCESS_DISTANCE, assignment_outcome
from torchrl_cdc.keys import AGENTS

PROBE_HIDDEN = 128


def line_targets(landmarks: Tensor, n_agents: int) -> Tensor:
    """Line's targets (..., N, 2): ``N`` evenly spaced points from ``L0`` to ``L1`` inclusive,
    for landmarks (..., 2, 2), as the scenario places them at reset."""
    fractions = torch.linspace(0, 1, n_agents, dtype=landmarks.dtype, device=landmarks.device)
    start, end = landmarks[..., :1, :], landmarks[..., 1:2, :]
    return start + fractions.view(-1, 1) * (end - start)


def probe_data(rollout: CommunicationRollout) -> dict[str, Tensor]:
    """Per agent and step (rows ``E * T * N``): the observation, ``m_u``, the displacement to
    the matched target, the agent's rank along the segment, the episode each row comes from and
    whether it is one of the episode's last steps (``late``, where the shortfall is measured)."""
    if rollout.scenario != "line":
        raise ValueError(f"the message probe covers line runs, not {rollout.scenario!r}")
    if AGENTS.message not in rollout.rollout.keys(True):
        raise ValueError("the rollout was recorded without the messages (messages=True)")
    if not bool((rollout.lengths == rollout.lengths[0]).all()):
        raise ValueError("the probe needs full-length episodes (no termination on success)")
    episodes, steps, n_agents = rollout.n_episodes, int(rollout.lengths[0]), rollout.n_agents
    positions = rollout.positions[:, :steps]  # where each step's observation was taken
    targets = line_targets(rollout.landmarks[:, :steps], n_agents)
    flat_positions = positions.reshape(-1, n_agents, 2)
    flat_targets = targets.reshape(-1, n_agents, 2)
    assignment = assignment_outcome(flat_positions, flat_targets)["assignment"]
    matched = flat_targets.gather(1, assignment.unsqueeze(-1).expand(-1, -1, 2))
    # Privileged, for the reference probe: each agent's rank along the segment (0 at L0, 1 at
    # L1), what counting the others ahead of it would give.
    start, end = rollout.landmarks[:, :steps, :1], rollout.landmarks[:, :steps, 1:2]
    along = ((positions - start) * (end - start)).sum(-1)
    rank = along.argsort(-1).argsort(-1).float() / max(n_agents - 1, 1)
    observation = rollout.rollout[AGENTS.observation][:, :steps]
    message = rollout.rollout[AGENTS.message][:, :steps]
    episode = torch.arange(episodes).view(-1, 1, 1).expand(episodes, steps, n_agents)
    step = torch.arange(steps).view(1, -1, 1).expand(episodes, steps, n_agents)
    return {
        "observation": observation.reshape(-1, observation.shape[-1]).float(),
        "message": message.reshape(-1, message.shape[-1]).float(),
        "rank": rank.reshape(-1, 1),
        "displacement": (matched - flat_positions).reshape(-1, 2).float(),
        "episode": episode.reshape(-1),
        "late": (step >= steps - SETTLE_STEPS).reshape(-1),
    }


def fit_probe(
    train_inputs: Tensor,
    train_targets: Tensor,
    test_inputs: Tensor,
    test_targets: Tensor,
    *,
    steps: int,
    seed: int,
    batch_size: int = 1024,
) -> Tensor:
    """Fit an MLP (two hidden layers) with Adam on standardised inputs; returns the held-out
    error of each test row (the distance between predicted and true displacement)."""
    generator = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    mean, std = train_inputs.mean(0), train_inputs.std(0).clamp_min(1e-6)
    probe = nn.Sequential(
        nn.Linear(train_inputs.shape[-1], PROBE_HIDDEN),
        nn.ReLU(),
        nn.Linear(PROBE_HIDDEN, PROBE_HIDDEN),
        nn.ReLU(),
        nn.Linear(PROBE_HIDDEN, train_targets.shape[-1]),
    )
    optimiser = torch.optim.Adam(probe.parameters(), lr=1e-3)
    scaled = (train_inputs - mean) / std
    for _ in range(steps):
        rows = torch.randint(len(scaled), (batch_size,), generator=generator)
        loss = (probe(scaled[rows]) - train_targets[rows]).pow(2).sum(-1).mean()
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    with torch.no_grad():
        predicted = probe((test_inputs - mean) / std)
    return torch.linalg.vector_norm(predicted - test_targets, dim=-1)


def message_probe(
    rollout: CommunicationRollout, *, steps: int = 3000, held_out: float = 0.2, seed: int = 0
) -> dict[str, float]:
    """Probe errors without and with ``m_u``, on held-out episodes of ``rollout``.

    Returns, over every held-out step and (suffix ``_late``) over the last
    :data:`~torchrl_cdc.analysis.shortfall.SETTLE_STEPS` of each episode: the mean error
    (distance units) of the displacement to the matched target predicted from the observation
    alone (``error_observation``) and from the observation and ``m_u``
    (``error_with_message``) and, for reference, from the observation and the agent's rank
    along the segment (``error_with_rank``, privileged: no agent observes it), the error of
    predicting no displacement (``error_none``, the mean matched distance), and the share of
    rows each probe places within the success distance of the target (``within_success_*``).
    """
    check_positive_int("steps", steps)
    if not 0 < held_out < 1:
        raise ValueError(f"held_out must be in (0, 1), got {held_out}")
    data = probe_data(rollout)
    episodes = rollout.n_episodes
    tested = max(1, round(held_out * episodes))
    if tested >= episodes:
        raise ValueError(f"{episodes} episodes leave none to fit the probe on")
    test = data["episode"] >= episodes - tested
    target = data["displacement"]
    windows = {"": torch.ones_like(data["late"][test]), "_late": data["late"][test]}
    errors = {"none": target[test].norm(dim=-1)}
    inputs = {
        "observation": data["observation"],
        "with_message": torch.cat((data["observation"], data["message"]), dim=-1),
        "with_rank": torch.cat((data["observation"], data["rank"]), dim=-1),
    }
    for name, features in inputs.items():
        errors[name] = fit_probe(
            features[~test], target[~test], features[test], target[test], steps=steps, seed=seed
        )
    result = {}
    for suffix, rows in windows.items():
        for name, error in errors.items():
            result[f"error_{name}{suffix}"] = float(error[rows].mean())
            if name != "none":
                within = (error[rows] < SUCCESS_DISTANCE).double().mean()
                result[f"within_success_{name}{suffix}"] = float(within)
    return result

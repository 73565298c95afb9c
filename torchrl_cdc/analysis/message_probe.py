"""Whether the messages tell a Line agent where its slot is: a probe of ``m_u`` (Eq. 6).

A Line agent observes its own velocity and position and the two landmarks, nothing of the
others; which of the evenly spaced targets is its own depends on where the others are, and
only its weighted message sum ``m_u = sum_v H_uv c_uv`` (Eq. 6) carries that. Small networks
(probes) are fitted on a run's greedy rollouts to predict each agent's displacement to its
matched target from:

* ``position``: its position and the landmark offsets, what it knows without communication
  (its velocity is left out: it integrates the earlier actions, which ``m_u`` chose);
* ``message``: ``m_u`` alone, the policy head's input (Eq. 7);
* ``with_message``: the position inputs and ``m_u``;
* ``with_rank``: the position inputs and its rank along the segment, which no agent observes
  (what counting the others behind it would give), for reference.

``gain_message`` (position minus with_message) is what the messages say about the target
beyond the agent's own view; ``with_rank`` shows how much the spacing would need. Each probe is
scored on episodes it never saw: the episodes are split into folds, each held out once, so
every episode is predicted by a probe fitted on the others; the gain's spread is over folds.

:func:`rank_capacity` asks whether messages of Eq. 1's shape *could* carry the rank: a fresh
``phi_c`` (:class:`~torchrl_cdc.modules.PairwiseGraph`), the mean of ``c_uv`` over ``v`` and a
head are trained on the rank itself (supervised, on the rollouts' observations), with
symmetric messages ``c_uv = c_vu`` as in the paper or directed ones, the head reading the mean
alone (Eq. 7) or beside the agent's own observation. A symmetric message is the
same number for both agents of a pair, so it cannot say which of the two is ahead; counting the
agents behind one has to be decoded from sums over the others' positions instead.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from torchrl_cdc.analysis.rollout import CommunicationRollout
from torchrl_cdc.analysis.shortfall import SETTLE_STEPS
from torchrl_cdc.envs.base import check_positive_int
from torchrl_cdc.envs.formation import SUCCESS_DISTANCE, assignment_outcome
from torchrl_cdc.envs.line import line_targets
from torchrl_cdc.keys import AGENTS
from torchrl_cdc.modules import PairwiseGraph

PROBE_HIDDEN = 128
# Line's observation is [vel, pos, L0 - pos, L1 - pos]: the probes' own view drops vel.
OWN_VIEW = slice(2, 8)
PROBES = ("position", "message", "with_message", "with_rank")


def line_rank(rollout: CommunicationRollout) -> Tensor:
    """(E, T, N): each agent's rank along the segment at every step, 0 nearest ``L0`` and 1
    nearest ``L1``, where the step's observation was taken (Line runs whose episodes all run
    to the end)."""
    if rollout.scenario != "line":
        raise ValueError(f"the message probe covers line runs, not {rollout.scenario!r}")
    steps = rollout.rollout.shape[1]
    if not bool((rollout.lengths == steps).all()):
        raise ValueError(f"the probe needs episodes of all {steps} steps (none ending early)")
    positions = rollout.positions[:, :steps]
    start, end = rollout.landmarks[:, :steps, 0], rollout.landmarks[:, :steps, 1]
    along = ((positions - start.unsqueeze(2)) * (end - start).unsqueeze(2)).sum(-1)
    return along.argsort(-1).argsort(-1).float() / max(rollout.n_agents - 1, 1)


def probe_data(rollout: CommunicationRollout) -> dict[str, Tensor]:
    """Per agent and step (rows ``E * T * N``): the agent's own view (position and landmark
    offsets), ``m_u``, its rank along the segment (0 nearest ``L0``, 1 nearest ``L1``), the
    displacement to its matched target, the episode each row comes from and whether it is one
    of the episode's last steps (``late``, where the shortfall is measured)."""
    if AGENTS.message not in rollout.rollout.keys(True):
        raise ValueError("the rollout was recorded without the messages (messages=True)")
    rank = line_rank(rollout)
    episodes, steps, n_agents = rank.shape
    positions = rollout.positions[:, :steps]  # where each step's observation was taken
    start, end = rollout.landmarks[:, :steps, 0], rollout.landmarks[:, :steps, 1]
    targets = line_targets(start, end - start, n_agents).reshape(-1, n_agents, 2)
    flat_positions = positions.reshape(-1, n_agents, 2)
    assignment = assignment_outcome(flat_positions, targets)["assignment"]
    matched = targets.gather(1, assignment.unsqueeze(-1).expand(-1, -1, 2))
    observation = rollout.rollout[AGENTS.observation]
    message = rollout.rollout[AGENTS.message]
    episode = torch.arange(episodes).view(-1, 1, 1).expand(episodes, steps, n_agents)
    step = torch.arange(steps).view(1, -1, 1).expand(episodes, steps, n_agents)
    return {
        "own_view": observation[..., OWN_VIEW].reshape(-1, OWN_VIEW.stop - OWN_VIEW.start).float(),
        "message": message.reshape(-1, message.shape[-1]).float(),
        "rank": rank.reshape(-1, 1),
        "displacement": (matched - flat_positions).reshape(-1, 2).float(),
        "episode": episode.reshape(-1),
        "late": (step >= steps - SETTLE_STEPS).reshape(-1),
    }


def probe_network(inputs: int, outputs: int) -> nn.Sequential:
    """The probes' MLP: two hidden layers of :data:`PROBE_HIDDEN` with ReLU."""
    return nn.Sequential(
        nn.Linear(inputs, PROBE_HIDDEN),
        nn.ReLU(),
        nn.Linear(PROBE_HIDDEN, PROBE_HIDDEN),
        nn.ReLU(),
        nn.Linear(PROBE_HIDDEN, outputs),
    )


def fit_probe(
    train_inputs: Tensor,
    train_targets: Tensor,
    test_inputs: Tensor,
    *,
    steps: int,
    seed: int,
    batch_size: int = 1024,
) -> Tensor:
    """Fit an MLP (two hidden layers) with Adam on standardised inputs; returns its
    predictions for ``test_inputs``. Torch's global generator is left as it was."""
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        mean, std = train_inputs.mean(0), train_inputs.std(0).clamp_min(1e-6)
        probe = probe_network(train_inputs.shape[-1], train_targets.shape[-1])
        optimiser = torch.optim.Adam(probe.parameters(), lr=1e-3)
        scaled = (train_inputs - mean) / std
        for _ in range(steps):
            rows = torch.randint(len(scaled), (batch_size,))
            loss = (probe(scaled[rows]) - train_targets[rows]).pow(2).sum(-1).mean()
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
        with torch.no_grad():
            return probe((test_inputs - mean) / std)


def probe_inputs(data: dict[str, Tensor]) -> dict[str, Tensor]:
    """The inputs of each of :data:`PROBES`."""
    own, message = data["own_view"], data["message"]
    return {
        "position": own,
        "message": message,
        "with_message": torch.cat((own, message), dim=-1),
        "with_rank": torch.cat((own, data["rank"]), dim=-1),
    }


def message_probe(
    rollout: CommunicationRollout, *, steps: int = 2000, folds: int = 5, seed: int = 0
) -> dict[str, float]:
    """Held-out errors of :data:`PROBES` on ``rollout``'s episodes.

    Returns, over every step and (suffix ``_late``) over the last
    :data:`~torchrl_cdc.analysis.shortfall.SETTLE_STEPS` of each episode: ``error_<probe>``,
    the mean distance between the predicted and the true displacement to the matched target;
    ``error_none``, that of predicting no displacement (the mean matched distance);
    ``within_success_<probe or none>``, the share of rows placed within the success distance
    of the target; and ``gain_message`` with ``gain_message_std``, the mean over folds of
    ``error_position - error_with_message`` and its spread.
    """
    check_positive_int("steps", steps)
    if folds < 2:
        raise ValueError(f"folds must be at least 2, got {folds}")
    if rollout.n_episodes < folds:
        raise ValueError(f"{rollout.n_episodes} episodes cannot make {folds} folds")
    data = probe_data(rollout)
    target = data["displacement"]
    fold = data["episode"] * folds // rollout.n_episodes  # whole episodes per fold
    errors = {"none": target.norm(dim=-1)}
    for name, features in probe_inputs(data).items():
        predicted = torch.empty_like(target)
        for held_out in range(folds):
            test = fold == held_out
            predicted[test] = fit_probe(
                features[~test], target[~test], features[test], steps=steps, seed=seed + held_out
            )
        errors[name] = (predicted - target).norm(dim=-1)
    result = {}
    for suffix, rows in {"": torch.ones_like(data["late"]), "_late": data["late"]}.items():
        for name, error in errors.items():
            result[f"error_{name}{suffix}"] = float(error[rows].mean())
            within = (error[rows] < SUCCESS_DISTANCE).double().mean()
            result[f"within_success_{name}{suffix}"] = float(within)
        gains = torch.stack(
            [
                (errors["position"] - errors["with_message"])[rows & (fold == k)].mean()
                for k in range(folds)
            ]
        )
        result[f"gain_message{suffix}"] = float(gains.mean())
        result[f"gain_message{suffix}_std"] = float(gains.std(correction=0))
    return result


# name -> (messages, whether the head also reads the agent's own observation): the policy
# shapes of train_cdc.py's defaults, --policy-sees-observation, --directed-messages and both.
CAPACITY_MODELS: dict[str, tuple[str | None, bool]] = {
    "own_view": (None, True),
    "symmetric": ("symmetric", False),
    "symmetric_own_view": ("symmetric", True),
    "directed": ("directed", False),
    "directed_own_view": ("directed", True),
}


class RankNetwork(nn.Module):
    """An agent's rank along the segment (..., N) from the team's observations (..., N, obs):
    ``phi_c`` of CDC's default shape, the uniform mean of ``c_uv`` over ``v``, and an MLP head
    on it and, with ``sees_observation``, the agent's own observation (``messages=None``: the
    head on the agent's own observation alone)."""

    def __init__(
        self, observation_dim: int, messages: str | None, sees_observation: bool = False
    ) -> None:
        super().__init__()
        if messages not in (None, "symmetric", "directed"):
            raise ValueError(f"messages must be None, 'symmetric' or 'directed', got {messages!r}")
        self.graph = (
            None
            if messages is None
            else PairwiseGraph(observation_dim, directed=messages == "directed")
        )
        self.sees_observation = sees_observation or self.graph is None
        width = (0 if self.graph is None else self.graph.message_dim) + (
            observation_dim if self.sees_observation else 0
        )
        self.head = probe_network(width, 1)

    def forward(self, observation: Tensor) -> Tensor:
        features = [] if self.graph is None else [self.graph(observation)[0].mean(-2)]
        if self.sees_observation:
            features.append(observation)
        return self.head(torch.cat(features, -1)).squeeze(-1)


def slot_scores(predicted: Tensor, rank: Tensor) -> dict[str, float]:
    """Of ranks predicted for (..., N) agents against the true ``rank`` (0 to 1): the mean
    error in slots, the share of agents whose nearest slot is theirs, and the share of steps
    where every agent's is."""
    slots = rank.shape[-1] - 1
    right = (predicted * slots).round() == (rank * slots).round()
    return {
        "slot_error": float(((predicted - rank).abs() * slots).mean()),
        "right_slot": float(right.double().mean()),
        "all_right": float(right.all(-1).double().mean()),
    }


def rank_capacity(
    rollout: CommunicationRollout,
    *,
    steps: int = 10_000,
    held_out: int = 10,
    seed: int = 0,
    batch_size: int = 256,
) -> dict[str, dict[str, float]]:
    """Train a :class:`RankNetwork` of each of :data:`CAPACITY_MODELS` on every step of the
    rollout's episodes but the last ``held_out`` (Adam, ``steps`` batches of ``batch_size``
    steps, the squared error of the rank) and score it on those with :func:`slot_scores`
    (``train_loss``: the last batch's). Observations are standardised on the training steps."""
    check_positive_int("steps", steps)
    check_positive_int("held_out", held_out)
    if held_out >= rollout.n_episodes:
        raise ValueError(f"{held_out} held-out episodes leave none of {rollout.n_episodes}")
    rank = line_rank(rollout)
    observation = rollout.rollout[AGENTS.observation].float()  # (E, T, N, obs)
    n_agents, observation_dim = observation.shape[-2:]
    train = rollout.n_episodes - held_out
    train_x = observation[:train].reshape(-1, n_agents, observation_dim)
    test_x = observation[train:].reshape(-1, n_agents, observation_dim)
    train_y, test_y = rank[:train].reshape(-1, n_agents), rank[train:].reshape(-1, n_agents)
    mean, std = train_x.mean((0, 1)), train_x.std((0, 1)).clamp_min(1e-6)
    train_x, test_x = (train_x - mean) / std, (test_x - mean) / std
    result = {}
    for name in CAPACITY_MODELS:
        with torch.random.fork_rng():
            torch.manual_seed(seed)
            network = RankNetwork(observation_dim, *CAPACITY_MODELS[name])
            optimiser = torch.optim.Adam(network.parameters(), lr=1e-3)
            for _ in range(steps):
                rows = torch.randint(len(train_x), (batch_size,))
                loss = (network(train_x[rows]) - train_y[rows]).pow(2).mean()
                optimiser.zero_grad()
                loss.backward()
                optimiser.step()
        with torch.no_grad():
            result[name] = {**slot_scores(network(test_x), test_y), "train_loss": float(loss)}
    return result

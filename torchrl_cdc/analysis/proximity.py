"""Whether the message weights favour near agents: ``H_uv`` (Eq. 6) by how near ``v`` is to ``u``.

Agent ``u`` reads ``m_u = sum_v H_uv c_uv`` (Eq. 6). The pairwise message ``c_uv`` itself sees
both observations, so a near agent's message can say "about to collide" or "my neighbour on
the ring"; whether ``u`` hears it above the others is what the weights decide. For every step
and agent, the others are ranked by distance (nearest first), and the share of ``u``'s weight
on the others that goes to its ``k``-th nearest is averaged; a kernel blind to distance gives
every rank ``1 / (N - 1)``. The same for the edge strengths ``s_uv`` (Eq. 2), and the
correlation of ``H_uv`` with the distance over a step's pairs.
"""

from __future__ import annotations

import torch

from torchrl_cdc.analysis.rollout import CommunicationRollout
from torchrl_cdc.keys import AGENTS


def correlation(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Pearson correlation of ``x`` and ``y`` over their last dimension, one per leading index
    (0 where either is constant)."""
    x = x - x.mean(-1, keepdim=True)
    y = y - y.mean(-1, keepdim=True)
    return (x * y).sum(-1) / (x.norm(dim=-1) * y.norm(dim=-1)).clamp_min(1e-12)


def weight_by_distance(rollout: CommunicationRollout) -> dict:
    """The mean self-weight ``H_uu``; the mean share of each agent's off-diagonal weight
    ``H_uv`` on its ``k``-th nearest other agent (``share_by_rank``, nearest first;
    ``uniform_share`` is ``1 / (N - 1)``); the mean strength ``s_uv`` by the same rank; the
    mean within-step correlation of ``H_uv`` with the distance ``|x_u - x_v|`` over the pairs
    (negative: nearer agents weigh more); and the mean distance to the nearest and the
    farthest other agent. Steps after an episode's end do not count; the positions are those
    ``H^t`` was built at.
    """
    if rollout.heat_kernel is None:
        raise ValueError("this rollout was recorded without the communication graph")
    n = rollout.n_agents
    if n < 3:
        raise ValueError(f"ranking the others by distance needs 3 agents or more, got {n}")
    within = rollout.steps_within()
    heat = rollout.heat_kernel[within].double()  # (steps, N, N)
    strength = rollout.rollout.get(AGENTS.connectivity)[within].double()
    positions = rollout.positions[:, :-1][within].double()
    distance = torch.cdist(positions, positions)
    self_pair = torch.eye(n, dtype=torch.bool, device=distance.device)
    # Nearest first; the agent itself, at infinity, is left out as the last.
    nearest_first = distance.masked_fill(self_pair, float("inf")).argsort(-1)[..., : n - 1]
    heat_by_rank = heat.gather(-1, nearest_first)
    share = heat_by_rank / heat_by_rank.sum(-1, keepdim=True).clamp_min(1e-12)
    upper = torch.triu(torch.ones(n, n, dtype=torch.bool, device=distance.device), 1)
    ranked_distance = distance.gather(-1, nearest_first)
    return {
        "steps": heat.shape[0],
        "self_weight": float(heat.diagonal(dim1=-2, dim2=-1).mean()),
        "uniform_share": 1 / (n - 1),
        "share_by_rank": share.mean((0, 1)).tolist(),
        "strength_by_rank": strength.gather(-1, nearest_first).mean((0, 1)).tolist(),
        "corr_H_with_distance": float(correlation(heat[:, upper], distance[:, upper]).mean()),
        "nearest_distance": float(ranked_distance[..., 0].mean()),
        "farthest_distance": float(ranked_distance[..., -1].mean()),
    }

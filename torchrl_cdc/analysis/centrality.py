"""Centrality of the learned communication graph (paper Section 4.4, Table 3 and Fig. 6).

The graph at step ``t`` has the agents as nodes and the message weights ``H^t_uv`` (the stable
heat kernel, Eq. 5) as edge weights; the diagonal ``H^t_uu`` is an agent's own heat, not a
connection, so both measures below leave it out.

* Degree centrality (Table 3): the weighted degree ``d_v = sum_{u != v} H_uv``. The paper
  describes it as "the number of connections of each agent"; with real-valued heat every pair
  is connected, so the weighted degree (networkx's ``G.degree(weight="weight")``) is the
  quantity whose spread across nodes can change over an episode. Table 3 reports its mean and
  standard deviation across nodes at the first and the last step of the episodes.
* Eigenvector centrality (Fig. 6): the Perron eigenvector of the episode-averaged
  ``(sum_t H^t) / T``, non-negative with unit Euclidean norm (networkx's convention).

``H_uv`` is how much agent ``u`` takes of ``v``'s message (Eq. 6), so both measures count what the
others take from an agent: the column sums and the left eigenvector (networkx's in-edges of a
directed graph). For the heat kernel, which is symmetric, rows and columns agree; the ablations'
weights (softmax, k-NN, mean) are not symmetric, and their rows sum to a constant.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import Tensor

from torchrl_cdc.analysis.rollout import CommunicationRollout
from torchrl_cdc.envs.metrics import mean_std

__all__ = [
    "degree_centrality",
    "degree_statistics",
    "degree_table_markdown",
    "eigenvector_centrality",
]

TASK_TITLES = {
    "navigation": "Navigation Control",
    "formation": "Formation Control",
    "line": "Line Control",
    "pack": "Dynamic Pack Control",
}


def _off_diagonal(weights: Tensor) -> Tensor:
    if weights.dim() < 2 or weights.shape[-1] != weights.shape[-2]:
        raise ValueError(f"expected (..., N, N) weights, got {tuple(weights.shape)}")
    eye = torch.eye(weights.shape[-1], dtype=torch.bool, device=weights.device)
    return weights.masked_fill(eye, 0.0)


def degree_centrality(weights: Tensor) -> Tensor:
    """Weighted degrees ``d_v = sum_{u != v} W_uv`` (..., N) of graphs ``W`` (..., N, N): what
    the others take from each agent."""
    return _off_diagonal(weights).sum(-2)


def eigenvector_centrality(weights: Tensor) -> Tensor:
    """Eigenvector centrality (..., N) of non-negative graphs ``W`` (..., N, N).

    The left eigenvector of the largest eigenvalue of ``W`` without its diagonal (``W^T x =
    lambda x``), made non-negative and of unit norm. A graph without edges gets the uniform
    vector ``1 / sqrt(N)``.
    """
    adjacency = _off_diagonal(weights).double()
    if torch.equal(adjacency, adjacency.mT):
        _, vectors = torch.linalg.eigh(adjacency)
        principal = vectors[..., -1]
    else:
        values, vectors = torch.linalg.eig(adjacency.mT)
        largest = values.real.argmax(-1, keepdim=True).unsqueeze(-2)
        largest = largest.expand(*vectors.shape[:-1], 1)
        principal = vectors.gather(-1, largest).squeeze(-1).real
    # The Perron vector has one sign; eigh may return either.
    principal = principal * torch.where(principal.sum(-1, keepdim=True) < 0, -1.0, 1.0)
    principal = principal.clamp_min(0.0)
    norm = torch.linalg.vector_norm(principal, dim=-1, keepdim=True)
    uniform = torch.full_like(principal, 1.0 / math.sqrt(principal.shape[-1]))
    empty = adjacency.abs().amax(dim=(-2, -1)).unsqueeze(-1) == 0
    result = torch.where(empty | (norm == 0), uniform, principal / norm.clamp_min(1e-300))
    return result.to(weights.dtype)


def degree_statistics(rollout: CommunicationRollout) -> dict[str, Any]:
    """Degree centrality at the first and the last step of each episode (paper Table 3).

    Returns a JSON-ready dict with, for ``"first_step"`` and ``"last_step"``:

    * ``mean``/``std``: over all nodes of all episodes (the table's entries);
    * ``within_episode_std``: the std across the nodes of one graph, averaged over episodes
      (the spread that signals clusters, free of differences between episodes);
    * ``per_episode``: every episode's node degrees.
    """
    graphs = {
        "first_step": rollout.heat_kernel[:, 0],
        "last_step": rollout.at_last_step(rollout.heat_kernel),
    }
    result: dict[str, Any] = {
        "scenario": rollout.scenario,
        "n_agents": rollout.n_agents,
        "episodes": rollout.n_episodes,
        "definition": "weighted degree d_v = sum_{u != v} H_uv of the message weights H^t "
        "(what the others take from agent v)",
    }
    for name, graph in graphs.items():
        degrees = degree_centrality(graph)  # (E, N)
        result[name] = {
            **mean_std(degrees),
            "within_episode_std": float(degrees.std(dim=-1, correction=0).mean()),
            "per_episode": degrees.tolist(),
        }
    return result


def degree_table_markdown(rows: list[dict[str, Any]], digits: int = 2) -> str:
    """Table 3's layout for one or more :func:`degree_statistics` results."""
    lines = [
        "| Environment | Beginning of episode | End of episode |",
        "|---|---|---|",
    ]
    for row in rows:
        title = TASK_TITLES.get(row["scenario"], row["scenario"])
        cells = [
            f"{row[step]['mean']:.{digits}f} ± ({row[step]['std']:.{digits}f})"
            for step in ("first_step", "last_step")
        ]
        lines.append(f"| {title} N = {row['n_agents']} | {cells[0]} | {cells[1]} |")
    return "\n".join(lines) + "\n"

"""Batched exact minimum-cost assignment (the Hungarian step of Formation and Line Control).

Agarwal, Kumar & Sycara (2019) match agents to formation targets with
``scipy.optimize.linear_sum_assignment`` on every step of every environment. Our scenarios run
that step over thousands of vectorised environments, so this module solves a batch of square
``N x N`` assignment problems at once, exactly, with three interchangeable methods:

* ``"brute_force"``: evaluate all ``N!`` permutations in one gather (cheapest for tiny ``N``);
* ``"dp"``: dynamic programming over subsets of targets (Held-Karp style), ``N * 2^(N-1)``
  work per problem, vectorised over the batch and run as ``N`` tensor layers;
* ``"scipy"``: ``linear_sum_assignment`` per problem (any ``N``, a Python loop over the batch).

``"auto"`` picks, on the CPU, brute force for ``N <= 4``, the subset DP for ``N <= 6`` and
scipy beyond: the DP's ``N * 2^(N-1)`` work outgrows scipy's ``N^3`` past that, while for small
``N`` one batched gather beats a Python loop over problems (``benchmarks/env_throughput.py``
measures the three; its results are in ``benchmarks/results/``). On other devices ``"auto"``
uses the subset DP up to ``N = 10`` so the step never leaves the device; that choice is not
measured here. All methods are exact; with ties, or float32
near-ties in the brute force and DP (which sum in float32), they may return a different optimal
permutation than scipy, with the same total cost up to rounding.
"""

from __future__ import annotations

import itertools
from functools import cache
from typing import Literal

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment

AssignmentMethod = Literal["auto", "brute_force", "dp", "scipy"]

BRUTE_FORCE_MAX_N = 4
CPU_DP_MAX_N = 6
DEVICE_DP_MAX_N = 10


def min_cost_assignment(cost: torch.Tensor, method: AssignmentMethod = "auto") -> torch.Tensor:
    """Solve a batch of square assignment problems exactly.

    Args:
        cost: ``[..., N, N]`` costs, ``cost[..., i, j]`` for giving row (agent) ``i`` column
            (target) ``j``.
        method: see the module docstring.

    Returns:
        ``[..., N]`` long tensor: the column assigned to each row, minimising the total cost.
    """
    if cost.dim() < 2 or cost.shape[-1] != cost.shape[-2]:
        raise ValueError(f"cost must be [..., N, N], got shape {tuple(cost.shape)}")
    n = cost.shape[-1]
    batch_shape = cost.shape[:-2]
    flat = cost.reshape(-1, n, n)
    if method == "auto":
        method = _auto_method(n, cost.device)
    if method == "brute_force":
        cols = _brute_force(flat)
    elif method == "dp":
        cols = _subset_dp(flat)
    elif method == "scipy":
        cols = _scipy(flat)
    else:
        raise ValueError(f"unknown assignment method {method!r}")
    return cols.reshape(*batch_shape, n)


def _auto_method(n: int, device: torch.device) -> AssignmentMethod:
    if n <= BRUTE_FORCE_MAX_N:
        return "brute_force"
    if n <= (CPU_DP_MAX_N if device.type == "cpu" else DEVICE_DP_MAX_N):
        return "dp"
    return "scipy"


def matched_costs(cost: torch.Tensor, cols: torch.Tensor) -> torch.Tensor:
    """``[..., N]`` cost of each row under ``cols``, as returned by :func:`min_cost_assignment`."""
    return cost.gather(-1, cols.unsqueeze(-1)).squeeze(-1)


@cache
def _permutations(n: int, device: torch.device) -> torch.Tensor:
    return torch.tensor(list(itertools.permutations(range(n))), dtype=torch.long, device=device)


def _brute_force(cost: torch.Tensor) -> torch.Tensor:
    n = cost.shape[-1]
    perms = _permutations(n, cost.device)  # [P, N]
    flat_index = (perms + n * torch.arange(n, device=cost.device)).flatten()
    totals = cost.flatten(1).index_select(1, flat_index).view(-1, *perms.shape).sum(-1)
    return perms[totals.argmin(-1)]


@cache
def _dp_tables(
    n: int, device: torch.device
) -> list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
    """Per layer k = 1..n: the masks with k bits, their k predecessors and the removed column."""
    layers = []
    for k in range(1, n + 1):
        masks, prevs, cols = [], [], []
        for combo in itertools.combinations(range(n), k):
            mask = sum(1 << j for j in combo)
            masks.append(mask)
            prevs.append([mask ^ (1 << j) for j in combo])
            cols.append(list(combo))
        layers.append(
            (
                torch.tensor(masks, dtype=torch.long, device=device),
                torch.tensor(prevs, dtype=torch.long, device=device),
                torch.tensor(cols, dtype=torch.long, device=device),
            )
        )
    return layers


def _subset_dp(cost: torch.Tensor) -> torch.Tensor:
    # best[b, mask]: least cost of giving rows 0..popcount(mask)-1 exactly the columns in mask.
    batch, n, _ = cost.shape
    best = cost.new_zeros(batch, 1 << n)
    choice = torch.zeros(batch, 1 << n, dtype=torch.long, device=cost.device)
    for k, (masks, prevs, cols) in enumerate(_dp_tables(n, cost.device)):
        shape = (batch, *prevs.shape)  # [B, M_k, k + 1]
        candidates = best.index_select(1, prevs.flatten()).view(shape)
        candidates += cost[:, k].index_select(1, cols.flatten()).view(shape)
        value, arg = candidates.min(-1)
        best.index_copy_(1, masks, value)
        choice.index_copy_(
            1, masks, cols.expand(batch, -1, -1).gather(2, arg.unsqueeze(-1)).squeeze(-1)
        )
    assigned = torch.empty(batch, n, dtype=torch.long, device=cost.device)
    mask = torch.full((batch, 1), (1 << n) - 1, dtype=torch.long, device=cost.device)
    for row in range(n - 1, -1, -1):
        col = choice.gather(1, mask)
        assigned[:, row] = col.squeeze(1)
        mask = mask ^ (1 << col)
    return assigned


def _scipy(cost: torch.Tensor) -> torch.Tensor:
    array = cost.detach().cpu().double().numpy()
    cols = np.empty(array.shape[:2], dtype=np.int64)
    for b in range(array.shape[0]):
        cols[b] = linear_sum_assignment(array[b])[1]
    return torch.from_numpy(cols).to(cost.device)

"""The unordered agent pairs ``{u, v}`` on which the symmetric pairwise quantities live.

Eq. 1's messages are symmetric, ``c_uv = c_vu``, and so is the heat kernel: both are computed
once per unordered pair and read back per ordered one. Pair ``k`` is ``(rows[k], cols[k])`` with
``rows[k] <= cols[k]``, the ``N`` diagonal pairs ``(u, u)`` first, then the ``N (N - 1) / 2``
off-diagonal ones; ``pair_id[u, v] = pair_id[v, u]`` is the pair of ``(u, v)``.
"""

from __future__ import annotations

import functools

import torch
from torch import Tensor


@functools.cache
def unordered_pairs(n: int, device: torch.device) -> tuple[Tensor, Tensor, Tensor]:
    """``(rows, cols, pair_id)`` for a team of ``n`` (cached per team size and device)."""
    # Built outside inference mode whatever the caller's mode: a first call under
    # torch.inference_mode() would otherwise cache inference tensors, which autograd refuses to
    # save in every later training forward.
    with torch.inference_mode(False), torch.no_grad():
        diagonal = torch.arange(n, device=device)
        upper = torch.triu_indices(n, n, offset=1, device=device)
        rows = torch.cat([diagonal, upper[0]])
        cols = torch.cat([diagonal, upper[1]])
        pair_id = torch.empty(n, n, dtype=torch.long, device=device)
        ids = torch.arange(rows.numel(), device=device)
        pair_id[rows, cols] = ids
        pair_id[cols, rows] = ids
    return rows, cols, pair_id

"""A slow, obviously correct float64 reference of the stable heat kernel (paper Eqs. 3-5):
P separate matrix exponentials, the definition followed literally.

Shared by tests/test_heat_kernel.py and benchmarks/heat_kernel.py (which times the fast path
against it); it needs torch only.
"""

from __future__ import annotations

import torch

from torchrl_cdc.modules import default_times

F64 = torch.float64


def reference_laplacian(strength: torch.Tensor) -> torch.Tensor:
    """L = I - D^-1/2 S D^-1/2, with zero row and column for isolated nodes (the convention)."""
    s = strength.to(F64)
    s = 0.5 * (s + s.mT)
    degree = s.sum(-1)
    inv_sqrt = torch.where(degree > 0, degree.clamp_min(1e-300) ** -0.5, torch.zeros_like(degree))
    eye = torch.diag_embed((degree > 0).to(F64))
    return eye - inv_sqrt.unsqueeze(-1) * s * inv_sqrt.unsqueeze(-2)


def reference_heat_all(strength: torch.Tensor, times: torch.Tensor) -> torch.Tensor:
    """(P, ..., N, N): H(p) = matrix_exp(-p L), one call per grid time (differentiable)."""
    laplacian = reference_laplacian(strength)
    return torch.stack([torch.matrix_exp(-float(p) * laplacian) for p in times])


def reference_stable_heat_kernel(
    strength: torch.Tensor,
    times: torch.Tensor | None = None,
    delta: float = 0.05,
    return_index: bool = False,
):
    """H(p_hat_uv)_uv with p_hat_uv the first p_k with |H(p_k+1) - H(p_k)| / |H(p_k)| < delta.

    0/0 and x/0 give NaN and Inf, which are not < delta: a zero H(p_k) never qualifies.
    Gradients flow through the selected H(p_hat) (the selection itself is constant).
    """
    times = default_times() if times is None else times
    heat = reference_heat_all(strength, times)
    with torch.no_grad():
        ratio = ((heat[1:] - heat[:-1]) / heat[:-1]).abs()
        ok = ratio < delta
        hit = ok.any(0)
        first = ok.to(torch.uint8).argmax(0)
    value = heat.gather(0, first.unsqueeze(0)).squeeze(0)
    value = torch.where(hit, value, torch.zeros_like(value))
    if return_index:
        return value, torch.where(hit, first, torch.full_like(first, -1)), ratio
    return value

"""Heat kernel of the communication graph and its stable-time selection (CDC paper, Eqs. 3-5).

For a symmetric, non-negative matrix of connectivity strengths ``S`` (..., N, N) this module
computes

* the degrees ``d_u = sum_v S_uv`` and the normalised Laplacian
  ``L = I - D^{-1/2} S D^{-1/2}`` (:func:`normalized_laplacian`);
* the heat kernel ``H(p) = expm(-p L)``, the solution of the heat equation
  ``dH/dp = -L H`` (Eq. 3), evaluated through the eigen-decomposition
  ``H(p)_uv = sum_i exp(-lambda_i p) phi_i(u) phi_i(v)`` (Eq. 4) (:func:`fixed_time_heat_kernel`);
* the stable heat kernel of Eq. 5: for each pair ``(u, v)`` the first grid time ``p_k``
  (k = 0 ... P-2) with ``|H(p_{k+1})_uv - H(p_k)_uv| / |H(p_k)_uv| < delta`` (``p_hat_uv``), and
  the matrix ``H_uv = H(p_hat_uv)_uv``, 0 where no grid time qualifies
  (:func:`stable_heat_kernel`). This is the weight matrix of the message of Eq. 6.

Conventions (the paper leaves these cases open):

* Isolated nodes (``d_u = 0``): ``D^{-1/2}_uu = 0`` and ``L_uu = 0``, so the node's row and
  column of ``L`` are zero. An isolated node keeps its own heat (``H(p)_uu = 1`` for all
  ``p``, hence a stable value of 1) and exchanges none (``H_uv = 0``). The gradient with
  respect to its (zero) edges is defined as 0, since the true derivative is unbounded there.
* Zero heat: a grid time with ``H(p_k)_uv == 0`` never qualifies, whatever the numerator
  (including 0/0). Pairs whose heat is identically zero, i.e. pairs in different connected
  components of the graph, therefore get exactly 0 and a zero gradient. Such pairs are found
  up front from the sparsity pattern of ``S`` (not from the round-off polluted spectrum), which
  also lets the search stop early on graphs with isolated nodes.
* Heat below resolution: entries of ``H`` are computed to about 1e-14 absolute (all entries lie
  in [0, 1]), so ``|H(p_k)_uv| <= 1e-12`` counts as zero and never qualifies. Without this rule,
  round-off on a vanishing entry (e.g. the two ends of a long path at small ``p``, true value
  ~1e-19 and changing fast) can look stable and be selected, where the exact definition selects
  a later time with a meaningful value. The effect on the output is below about 1e-11.
* ``strength`` is symmetrised as ``(S + S^T) / 2`` (a no-op on valid input), so that the
  function and its gradient are defined for every square input. The diagonal of ``S`` is used
  as given (a self-loop adds to the degree, as in ``d_u = sum_v S_uv``).
* ``L`` is invariant to a rescaling of ``S``; ``S`` is divided by its largest entry per graph
  before the degrees are formed, so huge or tiny weights neither overflow nor underflow. A
  graph whose largest weight is below 2.2e-308 (a float64 subnormal) counts as empty. The
  gradient scales as ``1 / max(S)``: for float32 strengths below about 1e-38 it overflows to
  ``inf`` in float32 (never NaN).

Numerics: the eigen-decomposition, the search for ``p_hat`` and the evaluation of ``H`` run in
float64 whatever the input dtype, and the result is cast back. With a float32 decomposition,
entries of ``H`` are only resolved to about 1e-7, and on random sigmoid graphs about 1 entry in
30,000 then gets a different ``p_hat`` than the exact definition (an error of up to one grid
step, ~5e-3 in ``H``); in float64 the selection matches a matrix-exponential reference and the
decomposition costs about the same on CPU. A device without float64 (Apple's MPS) cannot run it.

Gradients are exact for the selected times ``p_hat`` held constant (the selection is piecewise
constant in ``S``). Back-propagation through ``torch.linalg.eigh`` is not used: it is undefined at
repeated eigenvalues, which every uniform graph has (e.g. all weights 0.5 at initialisation). The
backward pass instead uses the Daleckii-Krein formula with divided differences of
``f(lambda) = exp(-p lambda)``, evaluated by a Taylor series for near-equal eigenvalues, and
costs O(N^3) per graph. Double backward is not supported.
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import torch
from torch import Tensor

from torchrl_cdc.modules.pairs import unordered_pairs

__all__ = [
    "DEFAULT_DELTA",
    "DEFAULT_TIME_STEP",
    "default_times",
    "fixed_time_heat_kernel",
    "normalized_laplacian",
    "stable_heat_kernel",
]

DEFAULT_DELTA = 0.05
_DEFAULT_NUM_TIMES = 300
# The paper gives P but not the grid's spacing. With 0.05 the diagonal of H is "stable" at the
# first time for every graph (H_uu = 0.95 whatever S is), so the kernel cannot redistribute
# messages; 0.2 lets the stable time, and with it the self-weight, vary with S
# (benchmarks/results/heat_kernel_weights.json and connectivity_*.json).
DEFAULT_TIME_STEP = 0.2

# Pairs of eigenvalues with p_max * |lambda_i - lambda_j| below this use a Taylor series for the
# divided difference instead of the quotient. Series truncation error ~ x^4 / 120 ~ 4e-14 at the
# switch; quotient cancellation error ~ eps / |lambda_i - lambda_j| ~ 1e-11 at p_max = 60.
_CLOSE_EIGENVALUES = 1.5e-3
_SERIES_TERMS = 4

# |H(p_k)_uv| at or below this counts as zero in the search (see the module docstring).
_HEAT_FLOOR = 1e-12

# Grid times examined by the first step of the p_hat search. On the default grid every entry of
# random and of trained N = 4 graphs stabilises within it (at grid indices 4-20, diagonal and
# off-diagonal alike), so one step decides them and the full grid is rarely built. Trained
# N = 10 graphs stabilise just beyond it (indices 22-33), so the next step is half as long,
# and only the steps after it double (see _chunk_sizes).
_FIRST_CHUNK = 24
# On CPU, graphs are processed in blocks of about this many float64 work elements (1 MiB),
# which keeps the element-wise work in cache (faster than whole-batch tensors at batch 1024, see
# benchmarks/heat_kernel.py). Other devices take the whole batch at once.
_BLOCK_ELEMENTS = 2**17


def _block_size(per_graph: int, device: torch.device, batch: int) -> int:
    if device.type != "cpu":
        return max(1, batch)
    return max(1, _BLOCK_ELEMENTS // per_graph)


def default_times(
    dtype: torch.dtype = torch.float64,
    device: torch.device | str | None = None,
    *,
    step: float = DEFAULT_TIME_STEP,
    num_times: int = _DEFAULT_NUM_TIMES,
) -> Tensor:
    """The uniform diffusion-time grid ``step, 2 step, ..., num_times * step``.

    The default is P = 300 points 0.2, 0.4, ..., 60.0; ``step=1.0`` gives 1, 2, ..., 300.
    """
    if not step > 0:
        raise ValueError(f"step must be positive, got {step}")
    if num_times < 2:
        raise ValueError(f"the search needs at least 2 times, got num_times={num_times}")
    steps = torch.arange(1, num_times + 1, dtype=torch.float64, device=device)
    return (steps * step).to(dtype)


def check_strength(strength: Tensor, mask: Tensor | None = None) -> None:
    """Raise ``ValueError`` unless ``strength`` is a floating (..., N, N) tensor with N >= 1 and
    ``mask`` (if given) a bool (..., N) tensor that broadcasts to ``strength``'s (..., N)."""
    if strength.dim() < 2 or strength.shape[-1] != strength.shape[-2]:
        raise ValueError(
            f"strength must have shape (..., N, N) with square last two dimensions, "
            f"got {tuple(strength.shape)}"
        )
    if strength.shape[-1] == 0:
        raise ValueError("strength must describe at least one agent (N >= 1), got N = 0")
    if not strength.is_floating_point():
        raise ValueError(f"strength must be a floating-point tensor, got {strength.dtype}")
    if mask is not None:
        if mask.dtype != torch.bool:
            raise ValueError(f"mask must be a bool tensor, got {mask.dtype}")
        batch = strength.shape[:-1]
        fits = all(m in (1, b) for m, b in zip(reversed(mask.shape), reversed(batch)))
        if mask.dim() > len(batch) or mask.shape[-1:] != batch[-1:] or not fits:
            raise ValueError(
                f"mask must have shape (..., N) broadcastable to {tuple(batch)}, "
                f"got {tuple(mask.shape)}"
            )


def _prepare_strength(strength: Tensor, mask: Tensor | None) -> Tensor:
    """Float64, symmetrised, masked and rescaled copy of ``strength`` (still differentiable)."""
    s = strength.to(torch.float64)
    s = 0.5 * (s + s.mT)
    if mask is not None:
        present = mask.to(torch.float64)
        s = s * (present.unsqueeze(-1) * present.unsqueeze(-2))
    # L is scale-invariant, so detaching the scale leaves the gradient exact.
    scale = s.detach().abs().amax(dim=(-2, -1), keepdim=True)
    # Graphs whose largest weight is a float64 subnormal count as empty: 1 / scale would
    # overflow, and with it the gradient.
    usable = scale >= torch.finfo(torch.float64).tiny
    return torch.where(usable, s / torch.where(usable, scale, 1.0), 0.0)


def normalized_laplacian(strength: Tensor, mask: Tensor | None = None) -> Tensor:
    """Normalised Laplacian ``L = I - D^{-1/2} S D^{-1/2}`` with ``D = diag(sum_v S_uv)``.

    Isolated nodes (zero degree, or absent under ``mask``) get a zero row and column, including
    ``L_uu = 0``. The computation is differentiable with plain autograd; it returns the dtype of
    ``strength``.

    Args:
        strength: (..., N, N) symmetric non-negative connectivity strengths.
        mask: optional (..., N) bool, False for absent agents (treated as isolated).
    """
    check_strength(strength, mask)
    return _normalized_laplacian(_prepare_strength(strength, mask)).to(strength.dtype)


def _inverse_sqrt_degree(s: Tensor) -> tuple[Tensor, Tensor]:
    """``(d^-1/2, d > 0)`` per node, 0 for an isolated one (the forward's and the backward's
    shared convention)."""
    degree = s.sum(-1)
    connected = degree > 0
    # clamp keeps rsqrt finite at d = 0; its gradient there is 0, the documented convention.
    inv_sqrt = torch.where(connected, degree.clamp_min(1e-300).rsqrt(), torch.zeros_like(degree))
    return inv_sqrt, connected


def _normalized_laplacian(s: Tensor) -> Tensor:
    inv_sqrt, connected = _inverse_sqrt_degree(s)
    adjacency = inv_sqrt.unsqueeze(-1) * s * inv_sqrt.unsqueeze(-2)
    adjacency = 0.5 * (adjacency + adjacency.mT)
    return torch.diag_embed(connected.to(s.dtype)) - adjacency


def _components(s: Tensor) -> Tensor:
    """(..., N, N) bool: u and v are in the same connected component of the graph ``s > 0``."""
    n = s.shape[-1]
    edges = s > 0
    if bool(edges.all()):
        return edges
    eye = torch.eye(n, dtype=torch.bool, device=s.device)
    reach = (edges | eye).to(torch.float32)
    for _ in range(max(1, math.ceil(math.log2(max(n, 2))))):
        reach = (reach @ reach).clamp_max(1.0)
    return reach > 0


def _heat_at(evals: Tensor, evecs: Tensor, times: Tensor) -> Tensor:
    """``[expm(-T_uv L)]_uv`` for per-entry times ``T`` (..., N, N), from ``eigh(L)``."""
    phi = torch.exp(-times.unsqueeze(-1) * evals.unsqueeze(-2).unsqueeze(-2))
    return (evecs.unsqueeze(-2) * evecs.unsqueeze(-3) * phi).sum(-1)


class _HeatAtTimes(torch.autograd.Function):
    """Identity on ``heat = [expm(-T_uv L(s))]_uv`` with the gradient with respect to ``s``.

    ``s`` is the prepared (symmetric, float64) strength matrix, ``evals``, ``evecs`` are
    ``torch.linalg.eigh(L(s))`` and ``heat`` is the value at the per-entry times ``T``
    (constant); they are computed outside so that the search for ``p_hat`` and the evaluation
    share one decomposition. The gradient with respect to ``L`` is the Daleckii-Krein gradient of
    the matrix function, exact for symmetric perturbations of ``L`` (the only ones a symmetric
    ``s`` produces) and finite at repeated eigenvalues; it is then taken through
    ``L = I - D^{-1/2} s D^{-1/2}`` in closed form. Double backward is not supported.
    """

    @staticmethod
    def forward(
        ctx, strength: Tensor, evals: Tensor, evecs: Tensor, times: Tensor, heat: Tensor
    ) -> Tensor:
        ctx.save_for_backward(strength, evals, evecs, times)
        return heat.clone()

    @staticmethod
    def backward(ctx, grad_heat: Tensor):
        # The engine enables grad mode exactly when create_graph=True. Refuse it rather than
        # return a graph that silently lacks the second-order terms of this function.
        if torch.is_grad_enabled():
            raise RuntimeError(
                "the heat kernel does not support double backward (create_graph=True)"
            )
        strength, evals, evecs, times = ctx.saved_tensors
        grad_laplacian = _laplacian_grad(evals, evecs, times, grad_heat)
        return _strength_grad(strength, grad_laplacian), None, None, None, None


def _strength_grad(s: Tensor, grad_laplacian: Tensor) -> Tensor:
    """Gradient with respect to ``s`` through ``L = I - A``, ``A_uv = r_u s_uv r_v``, r = d^-1/2.

    With ``dr_u = -r_u^3 dd_u / 2`` and a symmetric ``G = dF/dL``:
    ``dF/ds_ab = -G_ab r_a r_b + r_a^2 sum_v G_av A_av``. Every edge of an isolated node gets 0
    (the module's convention): the formula would keep the term through the other end's degree.
    """
    inv_sqrt, connected = _inverse_sqrt_degree(s)
    outer = inv_sqrt.unsqueeze(-1) * inv_sqrt.unsqueeze(-2)
    scaled = grad_laplacian * outer
    grad = (inv_sqrt.square() * (scaled * s).sum(-1)).unsqueeze(-1) - scaled
    return grad * (connected.unsqueeze(-1) & connected.unsqueeze(-2))


def _laplacian_grad(evals: Tensor, evecs: Tensor, times: Tensor, grad_heat: Tensor) -> Tensor:
    """Gradient with respect to ``L`` of ``sum_uv G_uv [expm(-T_uv L)]_uv``, in blocks of graphs."""
    n = evals.shape[-1]
    flat = [t.reshape(-1, *t.shape[len(evals.shape) - 1 :]) for t in (evals, evecs, times)]
    grad_flat = grad_heat.reshape(-1, n, n)
    out = torch.empty_like(grad_flat)
    block_size = _block_size(n**3, grad_flat.device, grad_flat.shape[0])
    for first in range(0, out.shape[0], block_size):
        block = slice(first, first + block_size)
        out[block] = _laplacian_grad_block(*(t[block] for t in flat), grad_flat[block])
    return out.reshape(grad_heat.shape)


def _laplacian_grad_block(evals: Tensor, evecs: Tensor, times: Tensor, grad_heat: Tensor) -> Tensor:
    """``dL = U M U^T``, ``M_ij = sum_uv G_uv U_ui U_vj f_uv[l_i, l_j]``, ``f_uv = exp(-T_uv .)``.

    With ``X^(n)_ij = sum_uv U_ui [G_uv (-T_uv)^n exp(-T_uv l_i)] U_vj`` (O(N^3) each):
    ``M_ij = (X^(0)_ij - X^(0)_ji) / (l_i - l_j)`` for separated eigenvalues, and the Taylor
    series ``M_ij = sum_n X^(n+1)_ij (l_j - l_i)^n / (n + 1)!`` for near-equal ones (diagonal
    included), which is continuous through repeated eigenvalues.
    """
    grad = 0.5 * (grad_heat + grad_heat.mT)
    neg_t = -times
    # (u, v) innermost keeps the element-wise work vectorised.
    phi = torch.exp(evals[:, :, None, None] * neg_t.unsqueeze(1))
    phi *= evecs.mT.unsqueeze(-1)  # now phi[b, i, u, v] = U_ui exp(-T_uv l_i)

    def reduce_u(weight: Tensor) -> Tensor:
        """``Q[b, i, v] = sum_u U_ui weight_uv exp(-T_uv l_i)``."""
        return (weight.unsqueeze(1) * phi).sum(-2)

    x0 = reduce_u(grad) @ evecs
    gap = evals.unsqueeze(-2) - evals.unsqueeze(-1)  # gap[i, j] = l_j - l_i
    t_max = times.amax(dim=(-2, -1), keepdim=True)
    close = (gap.abs() * t_max) < _CLOSE_EIGENVALUES
    safe_gap = torch.where(close, torch.ones_like(gap), gap)
    inner = torch.where(close, torch.zeros_like(gap), (x0.mT - x0) / safe_gap)
    # The diagonal is f'(l_i) = X^(1)_ii, which needs no matrix product.
    weighted = grad * neg_t
    inner = inner + torch.diag_embed((reduce_u(weighted) * evecs.mT).sum(-1))
    off_close = close & ~torch.eye(close.shape[-1], dtype=torch.bool, device=close.device)
    graphs = off_close.flatten(1).any(1).nonzero().squeeze(1)
    if graphs.numel() > 0:
        # Near-equal eigenvalues off the diagonal, e.g. any uniform graph: only on those graphs.
        sub_phi, sub_evecs = phi[graphs], evecs[graphs]
        sub_weighted, sub_neg_t, sub_gap = weighted[graphs], neg_t[graphs], gap[graphs]
        series = torch.zeros_like(sub_gap)
        gap_power = torch.ones_like(sub_gap)
        for term in range(_SERIES_TERMS):
            q = (sub_weighted.unsqueeze(1) * sub_phi).sum(-2)
            series = series + gap_power * (q @ sub_evecs) / math.factorial(term + 1)
            gap_power = gap_power * sub_gap
            sub_weighted = sub_weighted * sub_neg_t
        inner[graphs] = torch.where(off_close[graphs], series, inner[graphs])
    inner = 0.5 * (inner + inner.mT)
    return evecs @ inner @ evecs.mT


def _stable_search(
    evals: Tensor, evecs: Tensor, times: Tensor, delta: float, resolved: Tensor
) -> tuple[Tensor, Tensor]:
    """Index k of p_hat per entry (-1 where no grid time qualifies) and H(p_k)_uv there.

    Runs without grad. ``resolved`` marks entries decided beforehand (absent agents, separate
    components); they keep -1. Works on the upper triangle, so the result is exactly symmetric.
    """
    batch_shape = evals.shape[:-1]
    n = evals.shape[-1]
    rows, cols, pair_id = unordered_pairs(n, evals.device)
    evals = evals.reshape(-1, n)
    evecs = evecs.reshape(-1, n, n)
    resolved = resolved.reshape(-1, n, n)[:, rows, cols]
    index = torch.full(resolved.shape, -1, dtype=torch.long, device=evals.device)
    value = torch.zeros(resolved.shape, dtype=evals.dtype, device=evals.device)
    # Blocks of graphs keep the (graphs, pairs, times) work tensors in cache.
    block_size = _block_size(rows.numel() * (_FIRST_CHUNK + 1), evals.device, evals.shape[0])
    for first in range(0, evals.shape[0], block_size):
        block = slice(first, first + block_size)
        _search_block(
            evals[block],
            evecs[block],
            rows,
            cols,
            times,
            delta,
            _FIRST_CHUNK,
            resolved[block],
            index[block],
            value[block],
        )
    index = index[:, pair_id].reshape(*batch_shape, n, n)
    value = value[:, pair_id].reshape(*batch_shape, n, n)
    return index, value


def _search_block(
    evals: Tensor,
    evecs: Tensor,
    rows: Tensor,
    cols: Tensor,
    times: Tensor,
    delta: float,
    first_chunk: int,
    found: Tensor,
    index: Tensor,
    value: Tensor,
) -> None:
    """Fills ``index`` and ``value`` (views, (B, pairs)) for one block of graphs in place."""
    # outer[b, pair, i] = U_ui U_vi, so that H(p)_pair = outer @ exp(-lambda p)
    outer = evecs[:, rows, :] * evecs[:, cols, :]
    found = found.clone()
    num_ratios = times.shape[0] - 1
    start = 0
    # The grid is walked in chunks, restricted to graphs with undecided entries.
    for chunk in _chunk_sizes(first_chunk):
        if start >= num_ratios:
            break
        active = (~found).any(1).nonzero().squeeze(1)
        if active.numel() == 0:
            break
        if active.numel() == found.shape[0]:
            active = slice(None)
        stop = min(start + chunk, num_ratios)
        decay = torch.exp(-evals[active].unsqueeze(-1) * times[start : stop + 1])  # (A, N, C+1)
        heat = outer[active] @ decay  # (A, pairs, C+1)
        current = heat[..., :-1]
        # |H(p_k+1) - H(p_k)| < delta H(p_k) with H(p_k) above the floor, which is the ratio test
        # since H >= 0 exactly: zero (and negative round-off) heat never qualifies.
        ok = (heat[..., 1:] - current).abs_() < delta * current
        ok &= current > _HEAT_FLOOR
        first, hit = _first_true(ok)
        new = hit & ~found[active]
        index[active] = torch.where(new, first + start, index[active])
        chosen = current.gather(-1, first.unsqueeze(-1)).squeeze(-1)
        value[active] = torch.where(new, chosen, value[active])
        found[active] = found[active] | hit
        start = stop


def _chunk_sizes(first_chunk: int) -> Iterator[int]:
    """``first, first // 2``, then doubling (``first, 2 first, ...`` for an even ``first``).

    The entries the first chunk leaves undecided mostly lie just beyond it, so a short second
    chunk settles them; the doubling after it keeps the number of steps logarithmic in the
    grid's length.
    """
    yield first_chunk
    size = max(1, first_chunk // 2)
    while True:
        yield size
        size *= 2


def _first_true(ok: Tensor) -> tuple[Tensor, Tensor]:
    """Index of the first True along the last dimension (0 where none) and whether there is one.

    For up to 52 entries the row is read as the bits of an exact float64 integer and the lowest
    set bit is isolated, about twice as fast as ``argmax`` over short rows.
    """
    size = ok.shape[-1]
    if size > 52:
        first = ok.view(torch.uint8).argmax(-1)
        return first, ok.gather(-1, first.unsqueeze(-1)).squeeze(-1)
    powers = 2.0 ** torch.arange(size, dtype=torch.float64, device=ok.device)
    bits = (ok.to(torch.float64) @ powers).to(torch.int64)
    lowest = (bits & -bits).to(torch.float64)
    # frexp reads the power of two's exponent exactly on every device (log2 need not).
    first = torch.frexp(lowest.clamp_min(1.0)).exponent.to(torch.int64) - 1
    return first, bits != 0


def _as_times(times: Tensor | None, device: torch.device) -> Tensor:
    if times is None:
        return default_times(device=device)
    times = torch.as_tensor(times, dtype=torch.float64, device=device)
    if times.dim() != 1 or times.shape[0] < 2:
        raise ValueError(f"times must be a 1-D grid of at least 2 points, got {tuple(times.shape)}")
    if not bool(torch.isfinite(times).all()) or bool((times < 0).any()):
        raise ValueError("times must be finite and non-negative")
    if not bool((times[1:] > times[:-1]).all()):
        # Eq. 5 takes the first stable time along an increasing grid.
        raise ValueError(f"times must increase, got {times.tolist()}")
    return times


def _zero_absent(heat: Tensor, mask: Tensor | None) -> Tensor:
    if mask is None:
        return heat
    present = mask.to(heat.dtype)
    return heat * (present.unsqueeze(-1) * present.unsqueeze(-2))


@torch.no_grad()
def _decomposition(s: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """``eigh(L)`` of the prepared strengths ``s`` and the same-component mask, both constant:
    the gradient goes through :class:`_HeatAtTimes`, not through ``eigh``."""
    evals, evecs = torch.linalg.eigh(_normalized_laplacian(s.detach()))
    return evals, evecs, _components(s.detach())


@torch.no_grad()
def _stable_selection(
    s: Tensor, grid: Tensor, delta: float, mask: Tensor | None
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """``eigh(L)`` of the prepared strengths ``s`` and, per entry, the grid index of ``p_hat``
    (-1 where none qualifies) with ``H(p_hat)_uv`` there."""
    evals, evecs, same = _decomposition(s)
    separate = ~same
    if mask is not None:
        separate = separate | ~(mask.unsqueeze(-1) & mask.unsqueeze(-2))
    index, value = _stable_search(evals, evecs, grid, delta, separate)
    return evals, evecs, index, value


def stable_heat_kernel(
    strength: Tensor,
    times: Tensor | None = None,
    delta: float = DEFAULT_DELTA,
    mask: Tensor | None = None,
) -> Tensor:
    """Stable heat kernel ``H_uv = H(p_hat_uv)_uv`` of the CDC paper (Eqs. 3-5).

    ``p_hat_uv`` is the first grid time ``p_k`` (k = 0 ... P-2) with
    ``|H(p_{k+1})_uv - H(p_k)_uv| / |H(p_k)_uv| < delta``; entries where no grid time qualifies
    are 0. Gradients flow to ``strength`` through ``H(p_hat)`` with ``p_hat`` held constant. See
    the module docstring for the conventions on isolated nodes and zero heat.

    Args:
        strength: (..., N, N) symmetric, non-negative connectivity strengths, any leading batch
            dimensions.
        times: increasing 1-D grid of diffusion times (P >= 2). Defaults to
            :func:`default_times`: 0.2, 0.4, ..., 60.0 (P = 300).
        delta: relative-change threshold of Eq. 5.
        mask: optional (..., N) bool, False for absent agents. Absent agents take no part: their
            rows and columns are 0 and the others get what their subgraph alone gives.

    Returns:
        (..., N, N) tensor of the dtype of ``strength``, symmetric, with entries in [0, 1].
    """
    check_strength(strength, mask)
    if not delta > 0:
        raise ValueError(f"delta must be positive, got {delta}")
    return _stable_heat_kernel(strength, _as_times(times, strength.device), float(delta), mask)


def _stable_heat_kernel(
    strength: Tensor, grid: Tensor, delta: float, mask: Tensor | None
) -> Tensor:
    """:func:`stable_heat_kernel` on a checked float64 ``grid`` and ``delta``: checking a grid
    costs device syncs, which a module that checked its own once need not pay per call."""
    grid = grid.to(strength.device)
    s = _prepare_strength(strength, mask)
    evals, evecs, index, value = _stable_selection(s, grid, delta, mask)
    selected = index >= 0
    p_hat = grid[index.clamp_min(0)]
    heat = _HeatAtTimes.apply(s, evals, evecs, p_hat, value)
    heat = torch.where(selected, heat, torch.zeros_like(heat))
    return _zero_absent(heat, mask).to(strength.dtype)


def fixed_time_heat_kernel(
    strength: Tensor, p: float | Tensor, mask: Tensor | None = None
) -> Tensor:
    """Heat kernel ``H(p) = expm(-p L)`` at a given diffusion time (Eq. 4).

    Args:
        strength: (..., N, N) symmetric, non-negative connectivity strengths.
        p: a non-negative float, or a tensor broadcastable to (..., N, N) of per-entry times
            (``p[..., None, None]`` for one time per graph). Not differentiated.
        mask: optional (..., N) bool, False for absent agents (rows and columns of 0).

    Returns:
        (..., N, N) tensor of the dtype of ``strength``; gradients flow to ``strength``.
    """
    check_strength(strength, mask)
    s = _prepare_strength(strength, mask)
    p_tensor = torch.as_tensor(p, dtype=torch.float64, device=strength.device).detach()
    if not bool(torch.isfinite(p_tensor).all()) or bool((p_tensor < 0).any()):
        raise ValueError("p must be finite and non-negative")
    p_matrix = torch.broadcast_to(p_tensor, s.shape).contiguous()
    evals, evecs, same = _decomposition(s)
    with torch.no_grad():
        if p_tensor.dim() == 0:
            value = (evecs * torch.exp(-p_tensor * evals).unsqueeze(-2)) @ evecs.mT
        else:
            value = _heat_at(evals, evecs, p_matrix)
    heat = _HeatAtTimes.apply(s, evals, evecs, p_matrix, value)
    heat = torch.where(same, heat, torch.zeros_like(heat))
    return _zero_absent(heat, mask).to(strength.dtype)

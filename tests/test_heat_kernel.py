"""The fast heat kernel against a slow, obviously correct float64 reference (paper Eqs. 3-5)."""

from __future__ import annotations

import pytest
import torch
from heat_kernel_reference import (
    reference_laplacian,
    reference_stable_heat_kernel,
)

from torchrl_cdc.modules import (
    default_times,
    fixed_time_heat_kernel,
    normalized_laplacian,
    stable_heat_kernel,
)

F64 = torch.float64


pytestmark = pytest.mark.usefixtures("single_thread")


# --- helpers -------------------------------------------------------------------------------


def random_graph(*shape: int, seed: int = 0, scale: float = 2.0, dtype=F64) -> torch.Tensor:
    """Sigmoid strengths, like the graph builder's output: symmetric, in (0, 1)."""
    gen = torch.Generator().manual_seed(seed)
    s = torch.sigmoid(scale * torch.randn(*shape, generator=gen, dtype=F64))
    return (0.5 * (s + s.mT)).to(dtype)


def assert_close(actual: torch.Tensor, expected: torch.Tensor, atol: float = 1e-12) -> None:
    torch.testing.assert_close(actual, expected.to(actual.dtype), atol=atol, rtol=0)


# --- forward against the reference ----------------------------------------------------------


@pytest.mark.parametrize(
    ("n", "batch"),
    [(1, (3,)), (2, (5,)), (3, (4,)), (4, (2, 3)), (8, (4,)), (10, (3,)), (16, (2,))],
)
def test_matches_reference_on_random_graphs(n: int, batch: tuple[int, ...]) -> None:
    strength = random_graph(*batch, n, n, seed=n)
    expected, index, _ = reference_stable_heat_kernel(strength, return_index=True)
    actual = stable_heat_kernel(strength)
    assert actual.shape == (*batch, n, n)
    assert_close(actual, expected)
    if n > 1:
        # Off-diagonal entries stabilise at a positive time: the search is not trivial.
        assert (index > 0).any()
    torch.testing.assert_close(actual, actual.mT, atol=0, rtol=0)
    assert actual.min() >= 0 and actual.max() <= 1 + 1e-12


def test_float32_input_matches_reference() -> None:
    strength = random_graph(64, 6, 6, seed=1, dtype=torch.float32)
    actual = stable_heat_kernel(strength)
    assert actual.dtype == torch.float32
    assert_close(actual, reference_stable_heat_kernel(strength.double()), atol=1e-6)


@pytest.mark.parametrize("n", [2, 3, 4, 8])
def test_uniform_graph(n: int) -> None:
    """All weights equal (with and without self-loops): one eigenvalue repeated N - 1 times."""
    strength = torch.full((2, n, n), 0.5, dtype=F64)
    strength[0] = strength[0] * (1 - torch.eye(n, dtype=F64))
    assert_close(stable_heat_kernel(strength), reference_stable_heat_kernel(strength))


def test_near_zero_weights() -> None:
    weak = torch.tensor([1e-3, 1e-6, 1e-9, 1e-12], dtype=F64).repeat_interleave(4)
    strength = random_graph(16, 5, 5, seed=2)
    gen = torch.Generator().manual_seed(3)
    tiny = torch.rand(16, 5, 5, generator=gen, dtype=F64) < 0.5
    strength = torch.where(tiny & tiny.mT, strength * weak[:, None, None], strength)
    assert_close(stable_heat_kernel(strength), reference_stable_heat_kernel(strength), atol=1e-11)


def test_long_paths_need_late_times() -> None:
    """Far ends of a path stabilise late (p_hat ~ 5), past several chunks of the search; at small
    p their true heat is ~1e-19 and changing fast, which round-off must not turn into 'stable'."""
    n = 10
    path = torch.zeros(2, n, n, dtype=F64)
    step = torch.arange(n - 1)
    path[:, step, step + 1] = path[:, step + 1, step] = 1.0
    path[1] = path[1] * random_graph(n, n, seed=24)
    fine = default_times(step=0.05)  # p_hat ~ 5 lies past the search's first chunks on it
    expected, index, _ = reference_stable_heat_kernel(path, times=fine, return_index=True)
    assert index.max() > 96
    assert_close(stable_heat_kernel(path, times=fine), expected)


def test_near_threshold_entries_follow_the_reference() -> None:
    """Set delta just above and just below one entry's ratio: the selection must flip with it."""
    strength = random_graph(6, 4, 4, seed=4)
    _, index, ratio = reference_stable_heat_kernel(strength, return_index=True)
    b, u, v = 2, 0, 1
    k = int(index[b, u, v])
    assert k > 0
    critical = float(ratio[k, b, u, v])
    for delta, selected in ((critical * (1 + 1e-9), True), (critical * (1 - 1e-9), False)):
        expected, index_ref, _ = reference_stable_heat_kernel(
            strength, delta=delta, return_index=True
        )
        assert (index_ref[b, u, v] == k) == selected
        assert_close(stable_heat_kernel(strength, delta=delta), expected)


def test_custom_times_and_no_qualifying_time() -> None:
    strength = random_graph(4, 5, 5, seed=5)
    times = torch.linspace(0.1, 4.0, 40, dtype=F64)
    expected = reference_stable_heat_kernel(strength, times=times, delta=0.02)
    assert_close(stable_heat_kernel(strength, times=times, delta=0.02), expected)
    # Two early times and a strict threshold: off-diagonal heat is still growing fast, so only
    # the diagonal qualifies and every off-diagonal entry is 0.
    short = torch.tensor([0.05, 0.10], dtype=F64)
    actual = stable_heat_kernel(strength, times=short, delta=0.2)
    assert_close(actual, reference_stable_heat_kernel(strength, times=short, delta=0.2))
    off = ~torch.eye(5, dtype=torch.bool)
    assert (actual[..., off] == 0).all() and (actual.diagonal(dim1=-2, dim2=-1) > 0).all()


def test_default_times() -> None:
    times = default_times()
    assert times.shape == (300,)
    assert times[0].item() == pytest.approx(0.2) and times[-1].item() == pytest.approx(60.0)
    torch.testing.assert_close(times.diff(), torch.full((299,), 0.2, dtype=F64))


# --- masks, isolated nodes and adversarial inputs -------------------------------------------


def test_mask_matches_subgraph_alone() -> None:
    n = 6
    strength = random_graph(6, n, n, seed=6)
    gen = torch.Generator().manual_seed(7)
    mask = torch.rand(6, n, generator=gen) < 0.6
    mask[0] = True
    mask[1] = False
    mask[2] = False
    mask[2, 3] = True
    strength.requires_grad_(True)
    actual = stable_heat_kernel(strength, mask=mask)
    for b in range(6):
        present = mask[b].nonzero().squeeze(1)
        sub = strength[b][present][:, present].detach()
        expected = torch.zeros(n, n, dtype=F64)
        if present.numel():
            expected[present.unsqueeze(1), present] = stable_heat_kernel(sub)
        assert_close(actual[b], expected)
    (grad,) = torch.autograd.grad((actual * torch.randn_like(actual)).sum(), strength)
    assert torch.isfinite(grad).all()
    # Strengths of absent agents do not matter.
    absent = ~(mask.unsqueeze(-1) & mask.unsqueeze(-2))
    assert (grad[absent] == 0).all()


def test_mask_matches_reference_on_subgraphs() -> None:
    """Teams of 4 out of 6 agents: the masked batch against the reference on the 4 x 4 graphs."""
    strength = random_graph(5, 6, 6, seed=22)
    order = torch.rand(5, 6, generator=torch.Generator().manual_seed(23)).argsort(-1)
    mask = torch.zeros(5, 6, dtype=torch.bool).scatter_(-1, order[:, :4], True)
    actual = stable_heat_kernel(strength, mask=mask)
    present = mask.nonzero()[:, 1].view(5, 4)
    rows = torch.arange(5)[:, None, None]
    sub = strength[rows, present[:, :, None], present[:, None, :]]
    assert_close(
        actual[rows, present[:, :, None], present[:, None, :]], reference_stable_heat_kernel(sub)
    )
    assert actual[~(mask.unsqueeze(-1) & mask.unsqueeze(-2))].abs().max() == 0


def test_isolated_node_keeps_its_own_heat() -> None:
    strength = random_graph(3, 5, 5, seed=8)
    strength[:, 0, :] = 0
    strength[:, :, 0] = 0
    strength.requires_grad_(True)
    actual = stable_heat_kernel(strength)
    assert (actual[:, 0, 0] == 1).all()
    assert (actual[:, 0, 1:] == 0).all() and (actual[:, 1:, 0] == 0).all()
    assert_close(actual[:, 1:, 1:], stable_heat_kernel(strength[:, 1:, 1:].detach()))
    assert_close(actual, reference_stable_heat_kernel(strength.detach()))
    (grad,) = torch.autograd.grad(actual.sum(), strength)
    assert torch.isfinite(grad).all()
    # The module's convention: an isolated node's edges get no gradient, and the rest of the
    # graph gets the gradient it has without that node.
    assert (grad[:, 0, :] == 0).all() and (grad[:, :, 0] == 0).all()
    rest = strength[:, 1:, 1:].detach().requires_grad_(True)
    (rest_grad,) = torch.autograd.grad(stable_heat_kernel(rest).sum(), rest)
    assert_close(grad[:, 1:, 1:], rest_grad)


def test_disconnected_components_exchange_nothing() -> None:
    strength = torch.zeros(2, 6, 6, dtype=F64)
    strength[:, :3, :3] = random_graph(2, 3, 3, seed=9)
    strength[:, 3:, 3:] = random_graph(2, 3, 3, seed=10)
    actual = stable_heat_kernel(strength)
    assert (actual[:, :3, 3:] == 0).all() and (actual[:, 3:, :3] == 0).all()
    assert_close(actual, reference_stable_heat_kernel(strength))


@pytest.mark.parametrize("dtype", [torch.float32, F64])
@pytest.mark.parametrize(
    "case", ["zeros", "huge", "tiny", "mixed_scales", "one_edge", "subnormal", "single_agent"]
)
def test_adversarial_inputs_give_finite_values_and_gradients(case: str, dtype) -> None:
    n = 4
    base = random_graph(3, n, n, seed=11, dtype=dtype)
    big = 1e30 if dtype == torch.float32 else 1e200
    small = 1e-30 if dtype == torch.float32 else 1e-200
    one_edge = torch.zeros(3, n, n, dtype=dtype)
    one_edge[:, 0, 1] = one_edge[:, 1, 0] = 0.3
    strength = {
        "zeros": torch.zeros(3, n, n, dtype=dtype),
        "huge": base * big,
        "tiny": base * small,
        "mixed_scales": torch.where(base > 0.5, base * 1e6, base * 1e-6),
        "one_edge": one_edge,
        "subnormal": base * torch.finfo(dtype).tiny * 1e-3,
        "single_agent": base[..., :1, :1],
    }[case].clone()
    strength.requires_grad_(True)
    actual = stable_heat_kernel(strength)
    (grad,) = torch.autograd.grad((actual * torch.rand_like(actual)).sum(), strength)
    assert torch.isfinite(actual).all() and not grad.isnan().any()
    if case != "subnormal" or dtype == F64:
        # dH/dS scales as 1 / max(S): for float32 subnormals it overflows (a float64 graph
        # whose largest weight is subnormal counts as empty).
        assert torch.isfinite(grad).all()
    if case == "subnormal" and dtype == F64:
        torch.testing.assert_close(actual, torch.eye(n, dtype=dtype).expand(3, n, n))
    assert actual.min() >= 0 and actual.max() <= 1 + 1e-6
    if case == "zeros":
        torch.testing.assert_close(actual, torch.eye(n, dtype=dtype).expand(3, n, n))
    if case in ("huge", "tiny"):
        # L is scale-invariant, hence so is H.
        torch.testing.assert_close(actual, stable_heat_kernel(base), atol=1e-6, rtol=0)


# --- gradients ------------------------------------------------------------------------------


def _nearly_uniform(n: int, eps: float, seed: int) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    noise = torch.randn(2, n, n, generator=gen, dtype=F64) * eps
    return 0.5 + 0.5 * (noise + noise.mT)


@pytest.mark.parametrize(
    "name", ["random", "uniform", "uniform_with_self_loops", "nearly_uniform", "masked"]
)
def test_gradcheck(name: str) -> None:
    n = 4
    mask = None
    if name == "random":
        strength = random_graph(2, n, n, seed=12)
    elif name == "uniform":
        strength = torch.full((2, n, n), 0.5, dtype=F64) * (1 - torch.eye(n, dtype=F64))
    elif name == "uniform_with_self_loops":
        strength = torch.full((2, n, n), 0.5, dtype=F64)
    elif name == "nearly_uniform":
        strength = _nearly_uniform(n, 1e-5, seed=13)
    else:
        strength = random_graph(2, n, n, seed=14)
        mask = torch.tensor([[True, True, False, True], [False, True, True, True]])
    strength.requires_grad_(True)
    assert torch.autograd.gradcheck(lambda s: stable_heat_kernel(s, mask=mask), (strength,))


@pytest.mark.parametrize("n", [3, 8])
def test_gradcheck_heat_kernel_at_fixed_time(n: int) -> None:
    random = random_graph(1, n, n, seed=15).requires_grad_(True)
    uniform = torch.full((1, n, n), 0.5, dtype=F64, requires_grad=True)
    for strength in (random, uniform):
        assert torch.autograd.gradcheck(lambda s: fixed_time_heat_kernel(s, 0.7), (strength,))


def test_gradient_matches_reference_through_near_equal_eigenvalues() -> None:
    """The backward switches from divided differences to a series at near-equal eigenvalues.

    The gradient of the reference (autograd through matrix_exp, which never forms eigenvectors)
    must agree on both sides of the switch and at exactly repeated eigenvalues.
    """
    n = 8
    eps = [0.0, 1e-9, 1e-6, 1e-5, 1e-4, 3e-4, 1e-3, 1e-2, 1e-1]
    strength = torch.cat([_nearly_uniform(n, e, seed=16 + i) for i, e in enumerate(eps)])
    strength = strength * (1 - torch.eye(n, dtype=F64))
    weight = torch.randn(
        len(strength), n, n, generator=torch.Generator().manual_seed(17), dtype=F64
    )
    s_fast = strength.clone().requires_grad_(True)
    s_ref = strength.clone().requires_grad_(True)
    (g_fast,) = torch.autograd.grad((stable_heat_kernel(s_fast) * weight).sum(), s_fast)
    (g_ref,) = torch.autograd.grad((reference_stable_heat_kernel(s_ref) * weight).sum(), s_ref)
    torch.testing.assert_close(g_fast, g_ref, atol=1e-10, rtol=1e-8)


def test_float32_gradient_matches_reference() -> None:
    strength = random_graph(16, 10, 10, seed=18)
    weight = torch.randn(16, 10, 10, generator=torch.Generator().manual_seed(19), dtype=F64)
    s32 = strength.float().requires_grad_(True)
    s_ref = strength.clone().requires_grad_(True)
    (g32,) = torch.autograd.grad((stable_heat_kernel(s32) * weight.float()).sum(), s32)
    (g_ref,) = torch.autograd.grad((reference_stable_heat_kernel(s_ref) * weight).sum(), s_ref)
    assert g32.dtype == torch.float32
    torch.testing.assert_close(g32.double(), g_ref, atol=1e-5, rtol=1e-4)


def test_double_backward_is_refused() -> None:
    strength = random_graph(1, 3, 3, seed=20).requires_grad_(True)
    with pytest.raises(RuntimeError, match="double backward"):
        torch.autograd.grad(stable_heat_kernel(strength).sum(), strength, create_graph=True)


# --- heat_kernel at a fixed time and the Laplacian ------------------------------------------


def test_heat_kernel_at_fixed_and_per_graph_times() -> None:
    strength = random_graph(3, 5, 5, seed=21)
    laplacian = reference_laplacian(strength)
    assert_close(fixed_time_heat_kernel(strength, 1.3), torch.matrix_exp(-1.3 * laplacian))
    p = torch.tensor([0.2, 1.0, 7.5], dtype=F64)
    expected = torch.matrix_exp(-p[:, None, None] * laplacian)
    assert_close(fixed_time_heat_kernel(strength, p[:, None, None]), expected)
    assert_close(fixed_time_heat_kernel(strength, 0.0), torch.eye(5, dtype=F64).expand(3, 5, 5))
    mask = torch.tensor([True, False, True, True, False])
    masked = fixed_time_heat_kernel(strength, 1.3, mask=mask)
    sub = strength[:, mask][:, :, mask]
    assert_close(masked[:, mask][:, :, mask], torch.matrix_exp(-1.3 * reference_laplacian(sub)))
    assert (masked[:, ~mask] == 0).all() and (masked[:, :, ~mask] == 0).all()


def test_normalized_laplacian() -> None:
    # A path 0 - 1 - 2 with unit weights, plus an isolated node 3.
    strength = torch.zeros(4, 4, dtype=F64)
    strength[0, 1] = strength[1, 0] = strength[1, 2] = strength[2, 1] = 1.0
    r = 2**-0.5
    expected = torch.tensor([[1, -r, 0, 0], [-r, 1, -r, 0], [0, -r, 1, 0], [0, 0, 0, 0]], dtype=F64)
    assert_close(normalized_laplacian(strength), expected, atol=1e-15)
    assert_close(normalized_laplacian(3.0 * strength), expected, atol=1e-15)


def test_invalid_inputs_raise() -> None:
    with pytest.raises(ValueError, match="square"):
        stable_heat_kernel(torch.rand(3, 4))
    with pytest.raises(ValueError, match="square"):
        stable_heat_kernel(torch.rand(4))
    with pytest.raises(ValueError, match="floating"):
        stable_heat_kernel(torch.ones(3, 3, dtype=torch.long))
    with pytest.raises(ValueError, match="at least one agent"):
        stable_heat_kernel(torch.ones(2, 0, 0))
    # An empty batch is fine.
    assert stable_heat_kernel(torch.ones(0, 3, 3)).shape == (0, 3, 3)
    with pytest.raises(ValueError, match="mask"):
        stable_heat_kernel(torch.rand(3, 3), mask=torch.ones(4, dtype=torch.bool))
    with pytest.raises(ValueError, match="mask"):
        stable_heat_kernel(torch.rand(3, 3), mask=torch.ones(3))
    with pytest.raises(ValueError, match="delta"):
        stable_heat_kernel(torch.rand(3, 3), delta=0.0)
    with pytest.raises(ValueError, match="times"):
        stable_heat_kernel(torch.rand(3, 3), times=torch.tensor([0.1]))
    with pytest.raises(ValueError, match="non-negative"):
        fixed_time_heat_kernel(torch.rand(3, 3), -1.0)
    with pytest.raises(ValueError, match="finite"):
        fixed_time_heat_kernel(torch.rand(3, 3), torch.tensor([1.0, float("nan")])[:, None, None])


def test_submodule_is_reachable_by_its_dotted_name():
    # The package once re-exported a function named like this submodule, so the dotted import
    # gave the function.
    import inspect

    import torchrl_cdc.modules.heat_kernel as heat_kernel_module

    assert inspect.ismodule(heat_kernel_module)
    assert heat_kernel_module.stable_heat_kernel is stable_heat_kernel


def test_default_times_spacing_and_bad_grids():
    assert_close(default_times(step=1.0, num_times=3), torch.tensor([1.0, 2.0, 3.0], dtype=F64))
    with pytest.raises(ValueError, match="step must be positive"):
        default_times(step=-1.0)
    with pytest.raises(ValueError, match="at least 2"):
        default_times(num_times=1)

"""The batched assignment solvers agree with scipy's linear_sum_assignment."""

import numpy as np
import pytest
import torch
from scipy.optimize import linear_sum_assignment

from torchrl_cdc.envs.assignment import matched_costs, min_cost_assignment

METHODS = ("auto", "brute_force", "dp", "scipy")


def scipy_total(cost: torch.Tensor) -> torch.Tensor:
    array = cost.double().numpy()
    return torch.tensor(
        [array[b][linear_sum_assignment(array[b])].sum() for b in range(len(array))]
    )


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 6, 8])
def test_optimal_on_random_costs(method: str, n: int) -> None:
    if method == "brute_force" and n > 6:
        pytest.skip("N! permutations")
    generator = torch.Generator().manual_seed(n)
    cost = torch.rand(64, n, n, generator=generator) * 3
    cols = min_cost_assignment(cost, method)
    assert cols.shape == (64, n) and cols.dtype == torch.long
    assert torch.equal(cols.sort(-1).values, torch.arange(n).expand(64, n)), "not a permutation"
    total = matched_costs(cost.double(), cols).sum(-1)
    torch.testing.assert_close(total, scipy_total(cost), rtol=0, atol=1e-5)


@pytest.mark.parametrize("method", METHODS)
def test_ties_and_integer_costs(method: str) -> None:
    generator = torch.Generator().manual_seed(0)
    cost = torch.randint(0, 3, (128, 5, 5), generator=generator).float()
    cols = min_cost_assignment(cost, method)
    total = matched_costs(cost.double(), cols).sum(-1)
    torch.testing.assert_close(total, scipy_total(cost), rtol=0, atol=1e-6)


def test_distance_costs_match_scipy_assignment() -> None:
    # Euclidean costs of points in general position have a unique optimum: same permutation.
    generator = torch.Generator().manual_seed(1)
    agents, targets = torch.rand(2, 32, 7, 2, generator=generator)
    cost = torch.cdist(agents.double(), targets.double()).float()
    reference = np.stack([linear_sum_assignment(c)[1] for c in cost.double().numpy()])
    for method in ("auto", "dp", "scipy"):
        assert np.array_equal(min_cost_assignment(cost, method).numpy(), reference)


def test_batch_dims_and_bad_input() -> None:
    cost = torch.rand(2, 3, 4, 4)
    assert min_cost_assignment(cost).shape == (2, 3, 4)
    with pytest.raises(ValueError, match="N, N"):
        min_cost_assignment(torch.rand(3, 4, 5))
    with pytest.raises(ValueError, match="method"):
        min_cost_assignment(torch.rand(3, 4, 4), "greedy")  # type: ignore[arg-type]

"""benchmarks/heat_kernel_weights.py: the statistics behind the heat-kernel weight tables."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from scripts import load_script

ROOT = Path(__file__).resolve().parents[1]


def load():
    return load_script("benchmarks/heat_kernel_weights.py")


def test_weight_stats_on_hand_made_weights():
    weights = load()
    strength = torch.tensor([[[0.0, 1.0, 0.0], [1.0, 0.0, 0.5], [0.0, 0.5, 0.0]]])
    heat = torch.eye(3).unsqueeze(0) * 0.5 + strength * 0.2  # H_uv = 0.2 S_uv off the diagonal
    stats = weights.weight_stats(strength, heat)
    assert stats["self_weight_mean"] == pytest.approx(0.5)
    assert stats["off_diagonal_max"] == pytest.approx(0.2)
    assert stats["corr_H_with_S"] == pytest.approx(1.0)
    off_total = 0.2 * strength.sum()
    assert stats["weight_on_others"] == pytest.approx(float(off_total / (off_total + 1.5)))


def test_random_strengths_are_symmetric_sigmoid_graphs_without_self_loops():
    weights = load()
    strength = weights.random_strengths(5, 10, scale=1.0, seed=0)
    torch.testing.assert_close(strength, strength.transpose(-1, -2))
    assert torch.all(strength.diagonal(dim1=-2, dim2=-1) == 0)
    off = strength[:, ~torch.eye(5, dtype=torch.bool)]
    assert torch.all((off > 0) & (off < 1))

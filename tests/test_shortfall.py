"""torchrl_cdc.analysis.shortfall: distance to the targets' curve, and shape against spacing."""

from __future__ import annotations

import math

import pytest
import torch

from torchrl_cdc.analysis.shortfall import shape_distance


def test_formation_shape_is_the_circle_of_radius_half_round_the_landmark():
    landmark = torch.tensor([[[0.2, -0.1]]])
    angles = torch.tensor([0.0, 1.0, 2.5, 4.0])
    radii = torch.tensor([0.5, 0.3, 0.9, 0.5])
    agents = landmark + radii[:, None] * torch.stack((angles.cos(), angles.sin()), -1)
    distance = shape_distance("formation", agents, landmark)
    torch.testing.assert_close(distance, torch.tensor([[0.0, 0.2, 0.4, 0.0]]))


def test_line_shape_is_the_segment_between_the_landmarks_ends_included():
    landmarks = torch.tensor([[[0.0, 0.0], [1.0, 0.0]]])
    agents = torch.tensor([[[0.5, 0.3], [0.25, 0.0], [-0.3, 0.4], [1.6, -0.8]]])
    distance = shape_distance("line", agents, landmarks)
    torch.testing.assert_close(distance, torch.tensor([[0.3, 0.0, 0.5, 1.0]]))


def test_other_tasks_have_no_shape():
    with pytest.raises(ValueError, match="navigation"):
        shape_distance("navigation", torch.zeros(1, 3, 2), torch.zeros(1, 3, 2))


def test_a_rotated_line_keeps_distances():
    turn = math.radians(30)
    rotation = torch.tensor([[math.cos(turn), -math.sin(turn)], [math.sin(turn), math.cos(turn)]])
    landmarks = torch.tensor([[[0.0, 0.0], [1.0, 0.0]]]) @ rotation.T
    agents = torch.tensor([[[0.5, 0.3], [-0.3, 0.4]]]) @ rotation.T
    torch.testing.assert_close(
        shape_distance("line", agents, landmarks), torch.tensor([[0.3, 0.5]])
    )

"""torchrl_cdc.analysis.critic_fit: value labels, the dataset, and the fitting loop."""

from __future__ import annotations

import pytest
import torch

from torchrl_cdc.analysis.critic_fit import (
    CRITIC_SHAPES,
    ValueDataset,
    collect_values,
    compare_critic_shapes,
    returns_to_go,
)
from torchrl_cdc.envs import make_env


def test_returns_to_go_discount_the_rewards_after_each_step():
    reward = torch.tensor([[1.0, 0.0, 2.0], [0.0, -1.0, 0.0]])
    expected = torch.tensor([[1.0 + 0.5**2 * 2.0, 0.5 * 2.0, 2.0], [-0.5, -1.0, 0.0]])
    torch.testing.assert_close(returns_to_go(reward, gamma=0.5), expected)


def test_collected_values_keep_the_first_steps_with_the_whole_lookahead():
    env = make_env("formation", 3, 4, seed=0, max_steps=6)
    data = collect_values(env, None, steps=6, gamma=0.9, keep=2)
    assert data.observation.shape == (4 * 2, 3, 6) and data.action.shape == (4 * 2, 3, 2)
    assert data.value.shape == (4 * 2,)
    assert (data.value < 0).all()  # Formation's reward is minus a distance
    for keep in (6, 7):  # no step left to look ahead
        with pytest.raises(ValueError, match="keep"):
            collect_values(env, None, steps=6, gamma=0.9, keep=keep)


def test_every_label_sums_the_same_number_of_steps_ahead():
    class Rewards:
        """An env stand-in whose team reward is 1 at every step."""

        def rollout(self, steps, policy, break_when_any_done):
            from tensordict import TensorDict

            reward = torch.ones(2, steps, 3, 1)
            zeros = torch.zeros(2, steps, 3, 2)
            agents = {"observation": zeros, "action": zeros}
            return TensorDict(
                {"agents": agents, "next": {"agents": {"reward": reward}}}, batch_size=[2, steps]
            )

    data = collect_values(Rewards(), None, steps=6, gamma=0.5, keep=2)
    # Four steps ahead from each kept step: 1 + 0.5 + 0.25 + 0.125, whatever the step.
    torch.testing.assert_close(data.value, torch.full((4,), 1.875))


def test_the_held_out_rows_are_whole_episodes():
    observation, action = torch.zeros(7 * 50, 3, 4), torch.zeros(7 * 50, 3, 2)
    data = ValueDataset(observation, action, torch.arange(7 * 50.0), episode_length=50)
    train, test = data.split(held_out=0.2)
    assert len(train.value) == 6 * 50 and len(test.value) == 50  # 5.6 episodes rounds to 6


def test_every_shape_learns_a_value_that_is_a_sum_over_agents():
    torch.manual_seed(0)
    observation, action = torch.randn(3000, 3, 4), torch.randn(3000, 3, 2)
    value = observation[..., 0].sum(-1) - action[..., 1].abs().sum(-1)
    train, test = ValueDataset(observation, action, value).split(held_out=0.2)
    assert len(train.value) == 2400 and len(test.value) == 600
    errors = compare_critic_shapes(train, test, steps=300, report_at=[1, 300], seeds=[0])
    assert set(errors) == set(CRITIC_SHAPES)
    # Errors are over the held-out variance: predicting the mean scores 1, so a critic that
    # learned only its bias fails (every shape reaches 0.01-0.09 here).
    for shape, per_step in errors.items():
        assert per_step[300][0] < 0.25, (shape, per_step)


def test_script_refuses_counts_below_one_before_collecting(monkeypatch, capsys):
    from scripts import load_script

    script = load_script("benchmarks/critic_fit.py")
    monkeypatch.setattr(script, "datasets", lambda *args: pytest.fail("collected data"))
    for flags in (["--steps", "0"], ["--envs", "-1"]):
        with pytest.raises(SystemExit):
            script.main(flags)
        assert "must be at least 1" in capsys.readouterr().err

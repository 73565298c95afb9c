"""CDCLoss: DDPG-style objective with target networks, TorchRL conventions."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, OneHot
from torchrl.objectives import SoftUpdate, ValueEstimators

from torchrl_cdc.modules import CDCActor, RecurrentCentralCritic
from torchrl_cdc.objectives import CDCLoss

OBS_DIM, N_AGENTS, BATCH = 6, 4, 32


def make_loss(discrete: bool = False) -> CDCLoss:
    spec = OneHot(n=5, shape=(N_AGENTS, 5)) if discrete else Bounded(-1.0, 1.0, shape=(N_AGENTS, 2))
    actor = CDCActor(OBS_DIM, spec, message_dim=16)
    critic = RecurrentCentralCritic(OBS_DIM, spec.shape[-1])
    loss = CDCLoss(actor, critic)
    loss.make_value_estimator(ValueEstimators.TD0, gamma=0.95)
    return loss


def make_batch(discrete: bool = False, seed: int = 0) -> TensorDict:
    generator = torch.Generator().manual_seed(seed)
    if discrete:
        action = torch.nn.functional.one_hot(
            torch.randint(0, 5, (BATCH, N_AGENTS), generator=generator), 5
        ).float()
    else:
        action = torch.rand(BATCH, N_AGENTS, 2, generator=generator) * 2 - 1
    reward = torch.randn(BATCH, 1, 1, generator=generator).expand(BATCH, N_AGENTS, 1)
    return TensorDict(
        {
            ("agents", "observation"): torch.randn(BATCH, N_AGENTS, OBS_DIM, generator=generator),
            ("agents", "action"): action,
            ("next", "agents", "observation"): torch.randn(
                BATCH, N_AGENTS, OBS_DIM, generator=generator
            ),
            ("next", "agents", "reward"): reward.clone(),
            ("next", "done"): torch.zeros(BATCH, 1, dtype=torch.bool),
            ("next", "terminated"): torch.zeros(BATCH, 1, dtype=torch.bool),
        },
        batch_size=[BATCH],
    )


@pytest.mark.parametrize("discrete", [False, True])
def test_loss_outputs_and_actor_gradient_reaches_graph_builder(discrete):
    torch.manual_seed(0)
    loss = make_loss(discrete)
    out = loss(make_batch(discrete))
    for key in ("loss_actor", "loss_value", "q_mean", "target_value_mean", "td_error"):
        assert out[key].shape == () and torch.isfinite(out[key])
    out["loss_actor"].backward()
    graph_grads = [
        value.grad
        for key, value in loss.actor_network_params.flatten_keys().items()
        if key.startswith("module.0.")
    ]
    assert graph_grads, "the GraphBuilder is the first module of the actor"
    assert all(g is not None for g in graph_grads)
    assert sum(g.abs().sum() for g in graph_grads) > 0
    # phi_s reaches the actions only through the heat kernel's weights (Eqs. 2-6).
    strength_grads = [
        value.grad
        for key, value in loss.actor_network_params.flatten_keys().items()
        if key.startswith("module.0.module.strength_net.")
    ]
    assert strength_grads and all(g.abs().sum() > 0 for g in strength_grads)
    critic_grads = [p.grad for p in loss.value_network_params.flatten_keys().values()]
    assert all(g is None or g.abs().sum() == 0 for g in critic_grads)


@pytest.mark.parametrize("discrete", [False, True])
def test_value_loss_decreases_on_fixed_batch(discrete):
    torch.manual_seed(0)
    loss = make_loss(discrete)
    batch = make_batch(discrete)
    optimizer = torch.optim.Adam(loss.value_network_params.flatten_keys().values(), lr=1e-3)
    first = None
    for _ in range(150):
        value_loss = loss(batch.clone())["loss_value"]
        first = value_loss.item() if first is None else first
        optimizer.zero_grad()
        value_loss.backward()
        optimizer.step()
    assert value_loss.item() < 0.5 * first


def test_target_parameters_are_separate_and_move_only_with_soft_update():
    torch.manual_seed(0)
    loss = make_loss()
    updater = SoftUpdate(loss, tau=0.1)
    targets_before = loss.target_actor_network_params.clone()
    critic_targets_before = loss.target_value_network_params.clone()
    optimizer = torch.optim.Adam(
        list(loss.actor_network_params.flatten_keys().values())
        + list(loss.value_network_params.flatten_keys().values()),
        lr=1e-2,
    )
    out = loss(make_batch())
    optimizer.zero_grad()
    (out["loss_actor"] + out["loss_value"]).backward()
    optimizer.step()
    assert (loss.target_actor_network_params == targets_before).all()
    assert (loss.target_value_network_params == critic_targets_before).all()
    assert not (loss.actor_network_params == targets_before).all()
    updater.step()
    expected = targets_before.apply(
        lambda t, p: 0.9 * t + 0.1 * p, loss.actor_network_params.detach()
    )
    torch.testing.assert_close(
        loss.target_actor_network_params.flatten_keys().to_dict(),
        expected.flatten_keys().to_dict(),
    )
    expected_critic = critic_targets_before.apply(
        lambda t, p: 0.9 * t + 0.1 * p, loss.value_network_params.detach()
    )
    torch.testing.assert_close(
        loss.target_value_network_params.flatten_keys().to_dict(),
        expected_critic.flatten_keys().to_dict(),
    )


@pytest.mark.parametrize(
    "done, terminated",
    [(True, True), (False, True), (True, False), (False, False)],
    ids=["terminated", "terminated_only", "truncated", "running"],
)
def test_target_bootstraps_unless_terminated_whatever_done_says(done, terminated):
    """``y = r + gamma (1 - terminated) Q'``: a truncation (done, not terminated: the time limit)
    bootstraps; the root flags reach the group with their values, not only their shape."""
    torch.manual_seed(0)
    loss = make_loss()
    batch = make_batch()
    batch["next", "done"][:] = done
    batch["next", "terminated"][:] = terminated
    reward = batch["next", "agents", "reward"].squeeze(-1)
    loss(batch)  # broadcasts the root flags into the group
    _, value_info = loss.loss_value(batch)
    target = value_info["target_value"]
    if terminated:
        torch.testing.assert_close(target, reward)
    else:
        assert (target - reward).abs().min() > 1e-4
    assert (batch["next", "agents", "terminated"] == terminated).all()
    assert (batch["next", "agents", "done"] == done).all()
    assert batch["next", "agents", "terminated"].shape == (BATCH, N_AGENTS, 1)


def test_the_value_target_reads_the_target_networks():
    """``Q'(o', mu'(o'))`` of the target copies, which equal the online ones at first: with the
    target critic's output layer zeroed the target is the reward alone, while the online critic
    is unchanged; moving the target actor moves the target."""
    torch.manual_seed(0)
    loss = make_loss()
    batch = make_batch()
    reward = batch["next", "agents", "reward"].mean()
    before = loss(batch.clone())
    assert (before["target_value_mean"] - reward).abs() > 1e-4
    target_actor = loss.target_actor_network_params.clone()
    with torch.no_grad():
        for key, value in loss.target_actor_network_params.flatten_keys().items():
            if key.endswith(("weight", "bias")):
                value.add_(torch.randn_like(value))
    moved = loss(batch.clone())
    assert (moved["target_value_mean"] - before["target_value_mean"]).abs() > 1e-6
    torch.testing.assert_close(moved["q_mean"], before["q_mean"])
    with torch.no_grad():
        loss.target_actor_network_params.update_(target_actor)
        last_layer = [
            key
            for key in loss.target_value_network_params.flatten_keys().keys()
            if key.startswith("module.head.")
        ]
        assert last_layer, loss.target_value_network_params.flatten_keys().keys()
        for key in last_layer:
            loss.target_value_network_params.flatten_keys()[key].zero_()
    zeroed = loss(batch.clone())
    torch.testing.assert_close(zeroed["target_value_mean"], reward)
    torch.testing.assert_close(zeroed["q_mean"], before["q_mean"])


def test_a_batch_trimmed_to_in_keys_keeps_what_the_loss_reads():
    torch.manual_seed(0)
    loss = make_loss()
    batch = make_batch()
    assert {("next", "done"), ("next", "terminated")} <= set(loss.in_keys)
    trimmed = loss(batch.select(*loss.in_keys, strict=False))
    full = loss(batch)
    torch.testing.assert_close(trimmed["loss_value"], full["loss_value"])


def test_set_keys_renames_inputs():
    torch.manual_seed(0)
    loss = make_loss()
    loss.set_keys(reward=("agents", "team_reward"))
    batch = make_batch()
    batch["next", "agents", "team_reward"] = batch["next", "agents"].pop("reward")
    assert torch.isfinite(loss(batch)["loss_value"])
    assert ("next", "agents", "team_reward") in loss.in_keys


@pytest.mark.parametrize("discrete", [False, True])
def test_action_penalty_adds_mean_squared_preactivation(discrete):
    torch.manual_seed(0)
    spec = OneHot(n=5, shape=(N_AGENTS, 5)) if discrete else Bounded(-1.0, 1.0, shape=(N_AGENTS, 2))
    actor = CDCActor(OBS_DIM, spec, message_dim=16)
    critic = RecurrentCentralCritic(OBS_DIM, spec.shape[-1])
    plain = CDCLoss(actor, critic)
    penalised = CDCLoss(actor, critic, action_penalty=0.5)
    # The actor names its raw output (a discrete head's logits); no set_keys needed.
    preactivation_key = ("agents", "logits") if discrete else ("agents", "action_preactivation")
    assert plain.tensor_keys.action_preactivation == preactivation_key
    batch = make_batch(discrete)
    torch.manual_seed(1)  # the same Gumbel noise for both losses
    plain_out = plain(batch.clone())
    torch.manual_seed(1)
    penalised_out = penalised(batch.clone())
    square = plain_out["action_preactivation_sq"]
    # What the actor itself outputs before its squashing (a discrete head's logits do not depend
    # on the Gumbel noise), squared and averaged: the reported value is that, not another norm.
    with torch.no_grad():
        preactivation = actor(batch.clone()).get(preactivation_key)
    torch.testing.assert_close(square, preactivation.pow(2).mean())
    assert square > 0
    torch.testing.assert_close(penalised_out["action_preactivation_sq"], square)
    torch.testing.assert_close(penalised_out["loss_actor"], plain_out["loss_actor"] + 0.5 * square)
    # The penalised actor loss still back-propagates into the actor.
    penalised_out["loss_actor"].backward()
    assert any(
        p.grad is not None and p.grad.abs().sum() > 0
        for p in penalised.actor_network_params.flatten_keys().values()
    )


@pytest.mark.parametrize("discrete", [False, True])
def test_the_loss_called_with_keyword_tensors_returns_its_out_keys(discrete):
    torch.manual_seed(0)
    loss = make_loss(discrete)
    batch = make_batch(discrete)
    kwargs = {"_".join(key): batch.get(key) for key in loss.in_keys if key in batch.keys(True)}
    outputs = loss(**kwargs)
    assert len(outputs) == len(loss.out_keys) and "action_preactivation_sq" in loss.out_keys


def test_priority_weights_weigh_both_losses():
    torch.manual_seed(0)
    loss = make_loss()
    batch = make_batch()
    weighted = batch.clone()
    # TorchRL's weighted mean: all the weight on one transition is that transition's loss.
    weighted["priority_weight"] = torch.zeros(BATCH).index_fill(0, torch.tensor([3]), 1.0)
    out, alone = loss(weighted), loss(batch[3:4].clone())
    for name in ("loss_value", "loss_actor"):
        torch.testing.assert_close(out[name], alone[name])
        assert not torch.allclose(out[name], loss(batch.clone())[name])
    assert "priority_weight" in loss.in_keys
    loss.use_prioritized_weights = False
    torch.testing.assert_close(loss(weighted)["loss_value"], loss(batch)["loss_value"])


def test_action_penalty_needs_the_preactivation_and_a_non_negative_weight():
    spec = Bounded(-1.0, 1.0, shape=(N_AGENTS, 2))
    actor = CDCActor(OBS_DIM, spec, message_dim=16)
    critic = RecurrentCentralCritic(OBS_DIM, 2)
    with pytest.raises(ValueError, match="action_penalty"):
        CDCLoss(actor, critic, action_penalty=-1.0)
    loss = CDCLoss(actor, critic, action_penalty=1e-3)
    loss.set_keys(action_preactivation=("agents", "missing"))
    with pytest.raises(KeyError, match="action_penalty"):
        loss(make_batch())


def _repack_like_cudnn(keep_version: bool):
    """What cuDNN's ``flatten_parameters`` does on CUDA: copy the weights the module holds into a
    new buffer and point those tensors at it (on the CPU the real one is a no-op). Whether the
    weights' version counter moves is left open, so both are tested."""

    def repack(lstm: torch.nn.LSTM) -> None:
        with torch.no_grad():
            for weight in lstm._flat_weights:
                version = weight._version
                weight.set_(weight.clone())
                if keep_version:
                    torch._C._autograd._unsafe_set_version_counter((weight,), (version,))

    return repack


@pytest.mark.parametrize("keep_version", [True, False])
def test_the_actor_loss_reads_the_live_critic_when_the_lstm_repacks_its_weights(
    monkeypatch, keep_version
):
    """On CUDA an LSTM repacks whatever weights are swapped into it, so a detached view of the
    critic's parameters made once would stop following the critic after its first update (or,
    sharing their version counter, break the value loss's backward)."""
    monkeypatch.setattr(torch.nn.LSTM, "flatten_parameters", _repack_like_cudnn(keep_version))
    loss, batch = make_loss(), make_batch()
    optimiser = torch.optim.SGD(loss.value_network_params.flatten_keys().values(), lr=0.1)
    for _ in range(3):
        optimiser.zero_grad()
        loss(batch.clone())["loss_value"].backward()
        optimiser.step()
    loss_actor = loss(batch.clone())["loss_actor"]
    with torch.no_grad():
        live = loss.value_network(loss.actor_network(batch.select(*loss.actor_in_keys).clone()))
    expected = -live.get(loss.tensor_keys.state_action_value).mean()
    torch.testing.assert_close(loss_actor.detach(), expected)

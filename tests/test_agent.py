"""CDC agent modules: GraphBuilder, PolicyHead, CDCActor and the centralised critics."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, OneHot
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_cdc.modules import (
    CDCActor,
    GraphBuilder,
    MessageWeighting,
    MLPCentralCritic,
    PairwiseGraph,
    PolicyHead,
    RecurrentCentralCritic,
    RecurrentQNetwork,
)

OBS_DIM = 6


def continuous_spec(n_agents: int) -> Bounded:
    return Bounded(low=-1.0, high=1.0, shape=(n_agents, 2))


def discrete_spec(n_agents: int) -> OneHot:
    return OneHot(n=5, shape=(n_agents, 5))


def observations(batch: tuple[int, ...], n_agents: int, seed: int = 0) -> TensorDict:
    generator = torch.Generator().manual_seed(seed)
    obs = torch.randn(*batch, n_agents, OBS_DIM, generator=generator)
    return TensorDict({("agents", "observation"): obs}, batch_size=batch)


def assert_permutation_equivariant(actor, td: TensorDict, order: list[int]) -> None:
    """Permuting the agents' observations permutes their greedy actions the same way."""
    permutation = torch.tensor(order)
    permuted = td.clone()
    permuted["agents", "observation"] = td["agents", "observation"][:, permutation]
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        actions = actor(td)["agents", "action"]
        permuted_actions = actor(permuted)["agents", "action"]
    torch.testing.assert_close(permuted_actions, actions[:, permutation], atol=1e-5, rtol=1e-4)


@pytest.mark.parametrize("n_agents", [1, 3, 4, 10])
def test_graph_builder_shapes_symmetry_and_range(n_agents):
    builder = GraphBuilder(OBS_DIM, message_dim=16)
    td = builder(observations((5, 2), n_agents))
    messages = td["agents", "pairwise_message"]
    strength = td["agents", "connectivity"]
    assert messages.shape == (5, 2, n_agents, n_agents, 16)
    assert strength.shape == (5, 2, n_agents, n_agents)
    torch.testing.assert_close(messages, messages.transpose(-2, -3))
    torch.testing.assert_close(strength, strength.transpose(-1, -2))
    assert (strength >= 0).all() and (strength <= 1).all()
    assert torch.diagonal(strength, dim1=-2, dim2=-1).abs().max() == 0


@pytest.mark.parametrize("n_agents", [1, 3, 4])
def test_directed_graph_builder_is_directed_with_symmetric_strength(n_agents):
    torch.manual_seed(0)
    builder = GraphBuilder(OBS_DIM, message_dim=16, directed=True)
    td = builder(observations((5,), n_agents))
    messages = td["agents", "pairwise_message"]
    strength = td["agents", "connectivity"]
    assert messages.shape == (5, n_agents, n_agents, 16)
    torch.testing.assert_close(strength, strength.transpose(-1, -2))
    assert (strength >= 0).all() and (strength <= 1).all()
    assert torch.diagonal(strength, dim1=-2, dim2=-1).abs().max() == 0
    if n_agents > 1:
        assert not torch.allclose(messages, messages.transpose(-2, -3))
    # c_uv depends on who receives it: the pair's two messages differ, and they follow the
    # observations, not the agents' indices (swapping the observations swaps the messages).
    obs = observations((1,), 2)["agents", "observation"]
    direct = builder.module(obs)[0]
    assert not torch.allclose(direct[0, 0, 1], direct[0, 1, 0])
    swapped = builder.module(obs.flip(-2))[0]
    torch.testing.assert_close(swapped[0, 0, 1], direct[0, 1, 0])


@pytest.mark.parametrize("spec_fn", [continuous_spec, discrete_spec])
def test_actor_variants_stay_permutation_equivariant_and_use_own_observation(spec_fn):
    torch.manual_seed(0)
    actor = CDCActor(
        OBS_DIM,
        spec_fn(4),
        message_dim=16,
        directed_messages=True,
        policy_sees_observation=True,
        weighting="mean",
    )
    head = actor[-1]
    assert ("agents", "observation") in head.in_keys
    assert_permutation_equivariant(actor, observations((3,), 4, seed=2), [2, 0, 3, 1])
    # The head's first layer takes [m_u, o_u], and reads o_u: with every message held at zero,
    # an agent's action still follows its own observation.
    first = next(m for m in head.modules() if isinstance(m, torch.nn.Linear))
    assert first.in_features == 16 + OBS_DIM
    weighting = next(m for m in actor.modules() if isinstance(m, MessageWeighting))
    weighting.register_forward_hook(
        lambda module, inputs, output: (torch.zeros_like(output[0]), *output[1:])
    )
    td = observations((3,), 4, seed=2)
    moved = td.clone()
    moved["agents", "observation"][:, 0] += 1.0
    key = ("agents", "action_preactivation" if spec_fn is continuous_spec else "logits")
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        before, after = actor(td)[key], actor(moved)[key]
    assert not torch.allclose(before[:, 0], after[:, 0])
    torch.testing.assert_close(before[:, 1:], after[:, 1:])


@pytest.mark.parametrize("self_loops", [False, True])
def test_pairwise_graph_matches_eqs_1_and_2_pair_by_pair(self_loops):
    """Against a loop over ordered pairs: ``c_uv = phi_c(act(A o_u + B o_v + b) + act(A o_v +
    B o_u + b))`` (Eq. 1, symmetric by the pooling) and ``s_uv = sigmoid(phi_s(c_uv))`` (Eq. 2),
    ``s_uu = 0`` unless self-loops are asked for."""
    torch.manual_seed(0)
    graph = PairwiseGraph(OBS_DIM, message_dim=8, hidden_sizes=(16, 16), self_loops=self_loops)
    observation = torch.randn(3, 5, OBS_DIM)
    messages, strength = graph(observation)
    act = graph.first_activation
    for u in range(5):
        for v in range(5):
            o_u, o_v = observation[:, u], observation[:, v]
            pooled = act(graph.receiver_layer(o_u) + graph.sender_layer(o_v)) + act(
                graph.receiver_layer(o_v) + graph.sender_layer(o_u)
            )
            c_uv = graph.message_net(pooled)
            torch.testing.assert_close(messages[:, u, v], c_uv)
            s_uv = torch.sigmoid(graph.strength_net(c_uv)).squeeze(-1)
            if u == v and not self_loops:
                s_uv = torch.zeros_like(s_uv)
            torch.testing.assert_close(strength[:, u, v], s_uv)


def test_an_agent_acts_on_the_others_observations_only_through_communication():
    """With the heat kernel an agent's action moves when another agent's observation does
    (Eq. 6 mixes their messages); with ``"self"`` (no communication) it does not."""
    torch.manual_seed(0)
    td = observations((4,), 4)
    moved = td.clone()
    moved["agents", "observation"][:, 3] += 1.0
    for weighting, communicates in (("heat", True), ("self", False)):
        actor = CDCActor(OBS_DIM, continuous_spec(4), message_dim=16, weighting=weighting)
        before = actor(td.clone())["agents", "action"][:, :3]
        after = actor(moved.clone())["agents", "action"][:, :3]
        assert (not torch.allclose(before, after)) == communicates, weighting


def test_graph_builder_rejects_wrong_observation_size():
    builder = GraphBuilder(OBS_DIM)
    with pytest.raises(ValueError, match="last dimension"):
        builder(TensorDict({("agents", "observation"): torch.zeros(2, 3, OBS_DIM + 1)}, [2]))


def test_an_actor_first_called_under_inference_mode_still_trains():
    from torchrl_cdc.modules.pairs import unordered_pairs

    unordered_pairs.cache_clear()  # so that the pairs are first built under inference mode
    actor = CDCActor(OBS_DIM, continuous_spec(5))
    td = observations((4,), 5)
    with torch.inference_mode():
        actor(td.clone())
    actor(td.clone())["agents", "action"].sum().backward()
    assert all(p.grad is not None for p in actor.parameters() if p.requires_grad)


@pytest.mark.parametrize("spec_fn", [continuous_spec, discrete_spec])
@pytest.mark.parametrize("n_agents", [1, 3, 4, 10])
def test_actor_shapes_for_any_team_size(spec_fn, n_agents):
    torch.manual_seed(0)
    actor = CDCActor(OBS_DIM, spec_fn(4), message_dim=16)
    td = actor(observations((7,), n_agents))
    action = td["agents", "action"]
    assert action.shape == (7, n_agents, spec_fn(4).shape[-1])
    assert td["agents", "message"].shape == (7, n_agents, 16)
    assert torch.isfinite(action).all()
    if spec_fn is continuous_spec:
        assert (action.abs() <= 1.0).all()
    else:
        assert torch.equal(action.sum(-1), torch.ones(7, n_agents))


@pytest.mark.parametrize("spec_fn", [continuous_spec, discrete_spec])
def test_actor_reads_and_writes_its_own_group_only(spec_fn):
    actor = CDCActor(OBS_DIM, spec_fn(3), message_dim=16, group="team", write_weights=True)
    obs = observations((2,), 3)["agents", "observation"]
    td = actor(TensorDict({("team", "observation"): obs}, [2]))
    assert list(td.keys()) == ["team"]
    head_output = "action_preactivation" if spec_fn is continuous_spec else "logits"
    assert {"action", head_output, "message", "heat_kernel"} <= set(td["team"].keys())


@pytest.mark.parametrize("spec_fn", [continuous_spec, discrete_spec])
def test_actor_is_permutation_equivariant(spec_fn):
    torch.manual_seed(0)
    actor = CDCActor(OBS_DIM, spec_fn(5), message_dim=16)
    assert_permutation_equivariant(actor, observations((3,), 5, seed=1), [3, 0, 4, 1, 2])


def test_discrete_head_is_greedy_when_deterministic_and_samples_otherwise():
    torch.manual_seed(0)
    head = PolicyHead(8, discrete_spec(3))
    td = TensorDict({("agents", "message"): torch.randn(256, 3, 8)}, [256])
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        greedy = head(td.clone())
    logits = greedy["agents", "logits"]
    assert torch.equal(greedy["agents", "action"].argmax(-1), logits.argmax(-1))
    # MEAN too: TorchRL's noise modules add none under it, and evaluation loops still use it.
    for greedy_type in (ExplorationType.MODE, ExplorationType.MEAN):
        with set_exploration_type(greedy_type):
            assert torch.equal(head(td.clone())["agents", "action"], greedy["agents", "action"])
    with set_exploration_type(ExplorationType.RANDOM):
        sampled = head(td.clone())["agents", "action"]
    assert not torch.equal(sampled, greedy["agents", "action"])


def test_gumbel_action_passes_gradient_to_logits():
    head = PolicyHead(8, discrete_spec(2))
    td = TensorDict({("agents", "message"): torch.randn(4, 2, 8)}, [4])
    with set_exploration_type(ExplorationType.RANDOM):
        action = head(td)["agents", "action"]
    (action * torch.arange(5.0)).sum().backward()
    grads = [p.grad for p in head.parameters()]
    assert all(g is not None for g in grads) and any(g.abs().sum() > 0 for g in grads)


def test_policy_head_rejects_categorical_spec():
    from torchrl.data import Categorical

    with pytest.raises(ValueError, match="categorical_actions=False"):
        PolicyHead(8, Categorical(5, shape=(3,)))


def test_policy_head_refuses_agents_with_different_bounds():
    low = torch.tensor([[-1.0, -1.0], [-2.0, -2.0], [0.0, 0.0]])
    with pytest.raises(ValueError, match="different bounds"):
        PolicyHead(4, Bounded(low, -low + 1, shape=(3, 2)))
    PolicyHead(4, Bounded(-2.0, 2.0, shape=(3, 2)))  # the same bounds for everyone


@pytest.mark.parametrize(
    "critic", [RecurrentQNetwork(OBS_DIM, 2), MLPCentralCritic(OBS_DIM, 2, 3).module]
)
@pytest.mark.parametrize(
    "observation_dim, action_shape, match",
    [
        (OBS_DIM - 1, (3, 3), "built for observations"),  # the same total, split otherwise
        (OBS_DIM + 1, (3, 2), "built for observations"),
        (OBS_DIM, (3,), "built for observations"),  # categorical indices
        (OBS_DIM, (2, 2), "differ"),
    ],
)
def test_critics_refuse_inputs_of_other_sizes(critic, observation_dim, action_shape, match):
    observation = torch.zeros(4, 3, observation_dim)
    with pytest.raises(ValueError, match=match):
        critic(observation, torch.zeros(4, *action_shape))


def test_same_seed_same_outputs():
    outputs = []
    for _ in range(2):
        torch.manual_seed(123)
        actor = CDCActor(OBS_DIM, continuous_spec(4), message_dim=16)
        outputs.append(actor(observations((4,), 4))["agents", "action"])
    torch.testing.assert_close(outputs[0], outputs[1], rtol=0, atol=0)


@pytest.mark.parametrize("n_agents", [1, 3, 4, 10])
def test_recurrent_critic_shapes_and_shared_parameters(n_agents):
    critic = RecurrentCentralCritic(OBS_DIM, 2)
    td = observations((6,), n_agents)
    td["agents", "action"] = torch.rand(6, n_agents, 2)
    value = critic(td)["agents", "state_action_value"]
    assert value.shape == (6, n_agents, 1)
    torch.testing.assert_close(value, value[:, :1].expand_as(value))


def test_recurrent_critic_depends_on_every_agent_and_its_order():
    torch.manual_seed(0)
    critic = RecurrentCentralCritic(OBS_DIM, 2)
    td = observations((2,), 4)
    td["agents", "action"] = torch.rand(2, 4, 2)
    base = critic(td.clone())["agents", "state_action_value"]
    for agent in range(4):
        for key in ("observation", "action"):
            changed = td.clone()
            changed["agents", key][:, agent] += 1.0
            value = critic(changed)["agents", "state_action_value"]
            assert not torch.allclose(value, base), (agent, key)
    # Eq. 8 reads the agents as a sequence: its order matters.
    reordered = td.clone()
    for key in ("observation", "action"):
        reordered["agents", key] = td["agents", key][:, [1, 0, 3, 2]]
    assert not torch.allclose(critic(reordered)["agents", "state_action_value"], base)


def test_one_recurrent_critic_serves_every_team_size():
    torch.manual_seed(0)
    critic = RecurrentCentralCritic(OBS_DIM, 2)
    for n_agents in (1, 3, 4, 10):
        td = observations((3,), n_agents)
        td["agents", "action"] = torch.rand(3, n_agents, 2)
        value = critic(td)["agents", "state_action_value"]
        assert value.shape == (3, n_agents, 1) and torch.isfinite(value).all()


def test_continuous_actions_map_tanh_onto_the_specs_bounds():
    """``low + (tanh(x) + 1) / 2 * (high - low)`` per dimension: PettingZoo's continuous
    actions lie in [0, 1], not VMAS's [-1, 1]."""
    torch.manual_seed(0)
    spec = Bounded(
        low=torch.tensor([0.0, -2.0]).expand(4, 2), high=torch.tensor([1.0, 2.0]).expand(4, 2)
    )
    actor = CDCActor(OBS_DIM, spec, message_dim=16)
    td = actor(observations((5,), 4))
    action, x = td["agents", "action"], td["agents", "action_preactivation"]
    low, high = torch.tensor([0.0, -2.0]), torch.tensor([1.0, 2.0])
    torch.testing.assert_close(action, low + (torch.tanh(x) + 1) / 2 * (high - low))
    assert (action[..., 0] >= 0).all() and (action[..., 0] <= 1).all()


def test_recurrent_critic_shuffles_only_in_training():
    torch.manual_seed(0)
    critic = RecurrentCentralCritic(OBS_DIM, 2, shuffle_agents=True)
    td = observations((64,), 4)
    td["agents", "action"] = torch.rand(64, 4, 2)
    critic.eval()
    first = critic(td.clone())["agents", "state_action_value"]
    second = critic(td.clone())["agents", "state_action_value"]
    torch.testing.assert_close(first, second)
    critic.train()
    shuffled = [critic(td.clone())["agents", "state_action_value"] for _ in range(5)]
    assert any(not torch.allclose(s, first) for s in shuffled)


def test_mlp_critic_fixed_team_size():
    critic = MLPCentralCritic(OBS_DIM, 2, n_agents=4)
    td = observations((3,), 4)
    td["agents", "action"] = torch.rand(3, 4, 2)
    assert critic(td)["agents", "state_action_value"].shape == (3, 4, 1)
    bad = observations((3,), 5)
    bad["agents", "action"] = torch.rand(3, 5, 2)
    with pytest.raises(ValueError, match="built for 4 agents"):
        critic(bad)


def test_strength_net_is_one_linear_layer_by_default_and_deep_on_request():
    linear = GraphBuilder(OBS_DIM).module.strength_net
    assert [type(m) for m in linear.modules() if not isinstance(m, torch.nn.Sequential)] == [
        torch.nn.Linear
    ]
    deep = GraphBuilder(OBS_DIM, strength_hidden_sizes=(64, 64)).module.strength_net
    assert sum(isinstance(m, torch.nn.Linear) for m in deep.modules()) == 3
    messages, strength = GraphBuilder(OBS_DIM, strength_hidden_sizes=(32,)).module(
        torch.randn(5, 4, OBS_DIM)
    )
    assert messages.shape == (5, 4, 4, 64) and strength.shape == (5, 4, 4)
    torch.testing.assert_close(strength, strength.transpose(-1, -2))


@pytest.mark.parametrize("input_encoder, head_sizes", [(True, ()), (False, (64,)), (True, (32,))])
def test_recurrent_critic_encoder_and_head_options(input_encoder, head_sizes):
    torch.manual_seed(0)
    critic = RecurrentCentralCritic(OBS_DIM, 2, head_sizes=head_sizes, input_encoder=input_encoder)
    network = critic.module
    assert network.lstm.input_size == (64 if input_encoder else OBS_DIM + 2)
    assert (
        sum(isinstance(m, torch.nn.Linear) for m in network.head.modules()) == len(head_sizes) + 1
    )
    td = observations((3,), 4)
    td["agents", "action"] = torch.rand(3, 4, 2)
    value = critic(td)["agents", "state_action_value"]
    assert value.shape == (3, 4, 1)
    value.sum().backward()
    assert all(p.grad is not None for p in critic.parameters())


def test_q_and_strengths_stay_float32_under_bfloat16_autocast():
    torch.manual_seed(0)
    critic = RecurrentQNetwork(8, 2)
    graph = PairwiseGraph(8)
    observation, action = torch.randn(16, 4, 8), torch.rand(16, 4, 2)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        value = critic(observation, action)
        messages, strength = graph(observation)
    assert messages.dtype == torch.bfloat16  # the rest of the update does run in bfloat16
    assert value.dtype == strength.dtype == torch.float32
    exact_value = critic(observation, action)
    _, exact_strength = graph(observation)
    assert torch.allclose(value, exact_value, atol=0.05)
    assert torch.allclose(strength, exact_strength, atol=0.02)
    # Exactly float32 arithmetic on the autocast inputs, not bfloat16 arithmetic cast afterwards
    # (which gives float32 tensors within the tolerances above too).
    expected_strength = torch.sigmoid(graph.strength_net(messages.float())).squeeze(-1)
    expected_strength = expected_strength * (1 - torch.eye(4))
    torch.testing.assert_close(strength, expected_strength, rtol=0, atol=1e-6)
    seen = {}
    critic.head.register_forward_hook(lambda m, inputs, output: seen.update(x=inputs[0], y=output))
    with torch.autocast("cpu", dtype=torch.bfloat16):
        critic(observation, action)
    torch.testing.assert_close(seen["y"], critic.head(seen["x"].float()), rtol=0, atol=1e-6)


def test_float32_islands_leave_a_float64_module_in_float64():
    critic = RecurrentQNetwork(8, 2).double()
    value = critic(torch.randn(3, 4, 8, dtype=torch.float64), torch.rand(3, 4, 2))
    assert value.dtype == torch.float64

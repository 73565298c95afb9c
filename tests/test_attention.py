"""HeatKernelAttention / MessageWeighting: m_u = sum_v W_uv c_uv (paper Eq. 6), every weighting."""

from __future__ import annotations

import copy

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

from torchrl_cdc.modules import (
    WEIGHTINGS,
    HeatKernelAttention,
    MessageWeighting,
    fixed_time_heat_kernel,
    normalized_laplacian,
    stable_heat_kernel,
)

F64 = torch.float64


pytestmark = pytest.mark.usefixtures("single_thread")


def graph(*batch: int, n: int = 5, seed: int = 0, dtype=torch.float32) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    s = torch.sigmoid(2 * torch.randn(*batch, n, n, generator=gen, dtype=F64))
    return (0.5 * (s + s.mT)).to(dtype)


def messages(*batch: int, n: int = 5, features: int = 3, seed: int = 1, dtype=torch.float32):
    gen = torch.Generator().manual_seed(seed)
    return torch.randn(*batch, n, n, features, generator=gen, dtype=F64).to(dtype)


def make_td(c: torch.Tensor, s: torch.Tensor, mask: torch.Tensor | None = None) -> TensorDict:
    agents = {"pairwise_message": c, "connectivity": s}
    if mask is not None:
        agents["mask"] = mask
    return TensorDict({"agents": agents}, batch_size=s.shape[:-2])


# --- the TensorDictModule -----------------------------------------------------------------


def test_default_keys_and_outputs() -> None:
    module = HeatKernelAttention(weights_key=("agents", "heat_kernel"))
    assert isinstance(module, TensorDictModule)
    assert module.in_keys == [("agents", "pairwise_message"), ("agents", "connectivity")]
    assert module.out_keys == [("agents", "message"), ("agents", "heat_kernel")]
    c, s = messages(2, 3), graph(2, 3)
    out = module(make_td(c, s))
    weights = stable_heat_kernel(s)
    torch.testing.assert_close(out["agents", "heat_kernel"], weights)
    torch.testing.assert_close(
        out["agents", "message"], torch.einsum("...uv,...uvf->...uf", weights, c)
    )
    assert out["agents", "message"].shape == (2, 3, 5, 3)


def test_custom_keys_mask_key_and_no_weights() -> None:
    module = HeatKernelAttention(
        "softmax", in_keys=("c", ("graph", "s")), out_keys=("m",), mask_key="present"
    )
    assert module.out_keys == ["m"]
    c, s = messages(4), graph(4)
    mask = torch.tensor([True, True, False, True, False]).expand(4, 5)
    td = TensorDict({"c": c, "graph": {"s": s}, "present": mask}, batch_size=[4])
    out = module(td)
    assert set(out.keys()) == {"c", "graph", "present", "m"}
    expected, _ = MessageWeighting("softmax")(c, s, mask)
    torch.testing.assert_close(out["m"], expected)
    # A missing mask key means every agent is present.
    del td["present"]
    torch.testing.assert_close(module(td)["m"], MessageWeighting("softmax")(c, s)[0])


def test_message_includes_own_pairwise_message() -> None:
    """m_u = sum_v W_uv c_uv with v = u included: only c_uu non-zero gives W_uu c_uu."""
    s = graph(3)
    c = torch.zeros(3, 5, 5, 2)
    diagonal = torch.randn(3, 5, 2)
    c[:, torch.arange(5), torch.arange(5)] = diagonal
    for weighting in WEIGHTINGS:
        message, weights = MessageWeighting(weighting)(c, s)
        own = weights.diagonal(dim1=-2, dim2=-1).unsqueeze(-1) * diagonal
        torch.testing.assert_close(message, own)


def test_deepcopy_state_dict_and_device_move() -> None:
    """Target networks are deep copies; the module has no parameters and an empty state."""
    module = HeatKernelAttention(times=torch.linspace(0.1, 3.0, 30))
    assert module.state_dict() == {} and list(module.parameters()) == []
    clone = copy.deepcopy(module).to("cpu")
    td = make_td(messages(2), graph(2))
    torch.testing.assert_close(
        clone(td.clone())["agents", "message"], module(td)["agents", "message"]
    )
    assert clone.weighting.times.shape == (30,)


# --- the weightings -----------------------------------------------------------------------


def test_heat_and_heat_fixed_weights() -> None:
    s = graph(2, 3, dtype=F64)
    torch.testing.assert_close(MessageWeighting("heat").weights(s), stable_heat_kernel(s))
    times = torch.linspace(0.1, 4.0, 40, dtype=F64)
    torch.testing.assert_close(
        MessageWeighting("heat", delta=0.02, times=times).weights(s),
        stable_heat_kernel(s, times=times, delta=0.02),
    )
    expected = torch.matrix_exp(-2.5 * normalized_laplacian(s))
    torch.testing.assert_close(MessageWeighting("heat_fixed", p=2.5).weights(s), expected)
    torch.testing.assert_close(fixed_time_heat_kernel(s, 2.5), expected)


def test_softmax_and_mean_weights() -> None:
    s = graph(4)
    torch.testing.assert_close(MessageWeighting("softmax").weights(s), torch.softmax(s, dim=-1))
    torch.testing.assert_close(MessageWeighting("mean").weights(s), torch.full((4, 5, 5), 0.2))


def test_self_weighting_keeps_only_the_own_message() -> None:
    s = graph(4)
    torch.testing.assert_close(MessageWeighting("self").weights(s), torch.eye(5).expand(4, 5, 5))
    mask = torch.tensor([True, False, True, True, False])
    expected = torch.diag(mask.float())
    torch.testing.assert_close(MessageWeighting("self").weights(graph(n=5), mask), expected)


def test_knn_picks_the_strongest_neighbours() -> None:
    s = torch.tensor(
        [
            [1.0, 0.9, 0.1, 0.5, 0.2],
            [0.9, 1.0, 0.3, 0.4, 0.8],
            [0.1, 0.3, 1.0, 0.6, 0.7],
            [0.5, 0.4, 0.6, 1.0, 0.0],
            [0.2, 0.8, 0.7, 0.0, 1.0],
        ]
    )
    # Strongest v != u (the diagonal 1.0 is ignored): 0 -> {1, 3}, 1 -> {0, 4}, 2 -> {4, 3},
    # 3 -> {2, 0}, 4 -> {1, 2}.
    chosen = {0: (1, 3), 1: (0, 4), 2: (4, 3), 3: (2, 0), 4: (1, 2)}
    expected = torch.zeros(5, 5)
    for u, vs in chosen.items():
        expected[u, list(vs)] = 0.5
    torch.testing.assert_close(MessageWeighting("knn").weights(s), expected)
    one = torch.zeros(5, 5)
    one[torch.arange(5), torch.tensor([1, 0, 4, 2, 1])] = 1.0
    torch.testing.assert_close(MessageWeighting("knn", k=1).weights(s), one)


def test_knn_with_fewer_agents_than_k() -> None:
    two = torch.tensor([[0.0, 0.4], [0.4, 0.0]])
    torch.testing.assert_close(
        MessageWeighting("knn").weights(two), torch.tensor([[0.0, 1.0], [1.0, 0.0]])
    )
    alone = torch.zeros(1, 1)
    torch.testing.assert_close(MessageWeighting("knn").weights(alone), torch.ones(1, 1))
    mask = torch.tensor([False, True, False, False, True])
    weights = MessageWeighting("knn", k=3).weights(graph(n=5), mask)
    expected = torch.zeros(5, 5)
    expected[1, 4] = expected[4, 1] = 1.0
    torch.testing.assert_close(weights, expected)
    single = torch.tensor([False, False, True, False, False])
    expected = torch.zeros(5, 5)
    expected[2, 2] = 1.0
    torch.testing.assert_close(MessageWeighting("knn").weights(graph(n=5), single), expected)


@pytest.mark.parametrize("weighting", WEIGHTINGS)
def test_rows_and_symmetry(weighting: str) -> None:
    weights = MessageWeighting(weighting).weights(graph(8, n=6))
    assert torch.isfinite(weights).all() and (weights >= 0).all()
    if weighting in ("softmax", "mean", "knn", "self"):
        torch.testing.assert_close(weights.sum(-1), torch.ones(8, 6))
    if weighting in ("heat", "heat_fixed", "mean", "self"):
        torch.testing.assert_close(weights, weights.mT)


@pytest.mark.parametrize("weighting", WEIGHTINGS)
def test_mask_equals_subgraph_alone(weighting: str) -> None:
    module = MessageWeighting(weighting)
    c, s = messages(4, n=6, dtype=F64), graph(4, n=6, dtype=F64)
    mask = torch.tensor(
        [
            [True, False, True, True, False, True],
            [True, True, True, True, True, True],
            [False, False, False, True, False, False],
            [False, True, False, True, False, False],
        ]
    )
    message, weights = module(c, s, mask)
    for b in range(4):
        present = mask[b].nonzero().squeeze(1)
        sub_c = c[b][present][:, present]
        sub_s = s[b][present][:, present]
        sub_message, sub_weights = module(sub_c, sub_s)
        torch.testing.assert_close(message[b, present], sub_message)
        torch.testing.assert_close(weights[b][present][:, present], sub_weights)
        absent = ~mask[b]
        assert (message[b, absent] == 0).all()
        assert (weights[b, absent] == 0).all() and (weights[b][:, absent] == 0).all()


@pytest.mark.parametrize("weighting", WEIGHTINGS)
def test_gradients(weighting: str) -> None:
    c = messages(3, dtype=F64).requires_grad_(True)
    for s in (graph(3, dtype=F64), torch.full((3, 5, 5), 0.5, dtype=F64)):
        s = s.clone().requires_grad_(True)
        mask = torch.tensor([True, True, False, True, True])
        message, _ = MessageWeighting(weighting)(c, s, mask)
        grad_c, grad_s = torch.autograd.grad(message.square().sum(), (c, s), allow_unused=True)
        assert torch.isfinite(grad_c).all() and grad_c.abs().sum() > 0
        if weighting in ("heat", "heat_fixed", "softmax"):
            assert torch.isfinite(grad_s).all() and grad_s.abs().sum() > 0
        else:
            assert grad_s is None or (grad_s == 0).all()


def test_heat_gradcheck_through_the_message() -> None:
    c = messages(2, n=4, features=2, dtype=F64).requires_grad_(True)
    s = graph(2, n=4, dtype=F64).requires_grad_(True)
    module = MessageWeighting("heat")
    assert torch.autograd.gradcheck(lambda c, s: module(c, 0.5 * (s + s.mT))[0], (c, s))


def test_dtypes_follow_the_inputs() -> None:
    message, weights = MessageWeighting()(messages(2), graph(2))
    assert message.dtype == torch.float32 and weights.dtype == torch.float32
    message, weights = MessageWeighting()(messages(2, dtype=F64), graph(2, dtype=F64))
    assert message.dtype == F64 and weights.dtype == F64


# --- errors -------------------------------------------------------------------------------


def test_invalid_configuration_raises() -> None:
    with pytest.raises(ValueError, match="unknown weighting"):
        HeatKernelAttention("attention")
    with pytest.raises(ValueError, match="delta"):
        MessageWeighting(delta=0)
    with pytest.raises(ValueError, match="p must"):
        MessageWeighting("heat_fixed", p=-1.0)
    with pytest.raises(ValueError, match="p must be finite"):
        MessageWeighting("heat_fixed", p=float("inf"))
    with pytest.raises(ValueError, match="k must"):
        MessageWeighting("knn", k=0)
    with pytest.raises(ValueError, match="times"):
        MessageWeighting(times=[0.5])
    with pytest.raises(ValueError, match="times"):
        MessageWeighting(times=[0.5, float("nan")])
    with pytest.raises(ValueError, match="times must increase"):
        MessageWeighting(times=[3.0, 2.0, 1.0])  # every weight would be 0
    with pytest.raises(ValueError, match="in_keys"):
        HeatKernelAttention(in_keys=("c",))
    with pytest.raises(ValueError, match="out_keys"):
        HeatKernelAttention(out_keys=("m", "w"))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float16, torch.bfloat16])
def test_a_cast_module_keeps_its_time_grid_in_float64(dtype) -> None:
    s = graph(2)
    reference = MessageWeighting()
    cast = MessageWeighting().to(dtype)
    assert cast.times.dtype == torch.float64
    torch.testing.assert_close(cast.times, reference.times, rtol=0, atol=0)
    torch.testing.assert_close(cast.weights(s), reference.weights(s), rtol=0, atol=0)


def test_invalid_inputs_raise() -> None:
    module = MessageWeighting()
    c, s = messages(2), graph(2)
    with pytest.raises(ValueError, match="square"):
        module(c[..., :4, :], s[..., :4, :])
    with pytest.raises(ValueError, match="messages"):
        module(c[..., 0], s)
    with pytest.raises(ValueError, match="messages"):
        module(c[:, :4, :4], s)
    with pytest.raises(ValueError, match="symmetric"):
        module(c, s + torch.triu(torch.ones(5, 5), 1))
    with pytest.raises(ValueError, match="non-negative"):
        module(c, s - 0.6)
    with pytest.raises(ValueError, match="NaN"):
        module(c, s.masked_fill(torch.eye(5, dtype=torch.bool), float("nan")))
    with pytest.raises(ValueError, match="mask"):
        module(c, s, torch.ones(2, 5))
    with pytest.raises(ValueError, match="mask"):
        module(c, s, torch.ones(2, 4, dtype=torch.bool))
    # Value checks can be switched off (shapes are always checked).
    asymmetric = s + torch.triu(torch.ones(5, 5), 1)
    message, _ = MessageWeighting(check_values=False)(c, asymmetric)
    assert torch.isfinite(message).all()
    td = make_td(c, s - 0.6)
    with pytest.raises(ValueError, match="non-negative"):
        HeatKernelAttention()(td)


def test_a_weighting_checks_its_grid_once_and_its_strengths_in_one_sync(monkeypatch):
    """Each check is a device sync: the grid's three were paid on every forward, and the
    strengths' three separately."""
    import torchrl_cdc.modules.attention as attention
    import torchrl_cdc.modules.heat_kernel as heat_kernel

    checked, unchecked = MessageWeighting(), MessageWeighting(check_values=False)
    c, s = messages(2), graph(2)
    expected, _ = checked(c, s)
    unchecked(c, s)

    def refuse(*args, **kwargs):
        raise AssertionError("the grid was checked again")

    monkeypatch.setattr(heat_kernel, "_as_times", refuse)
    monkeypatch.setattr(attention, "_as_times", refuse)  # the name the weighting calls
    syncs = []
    real_bool = torch.Tensor.__bool__
    monkeypatch.setattr(torch.Tensor, "__bool__", lambda t: syncs.append(1) or real_bool(t))
    message, _ = checked(c, s)
    with_checks = len(syncs)
    unchecked(c, s)
    without_checks = len(syncs) - with_checks
    monkeypatch.undo()
    assert with_checks - without_checks == 1
    torch.testing.assert_close(message, expected)

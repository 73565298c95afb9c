"""The CDC actor: graph builder, heat-kernel attention and policy head (paper Eqs. 1-7).

``CDCActor`` is a ``TensorDictSequential`` of

1. :class:`~torchrl_cdc.modules.GraphBuilder` (Eqs. 1-2): ``o -> c, s``;
2. :class:`~torchrl_cdc.modules.HeatKernelAttention` (Eqs. 3-6): ``c, s -> m``;
3. :class:`~torchrl_cdc.modules.PolicyHead` (Eq. 7): ``m -> a``.

All parameters are shared by the agents and every operation is applied per pair or per agent,
so the actor runs with any number of agents and is permutation-equivariant. With two agents
and no self-loops the heat kernel's weights are one fixed matrix whatever ``s_01`` is (the
normalised Laplacian is ``[[1, -1], [-1, 1]]`` for every ``s_01 > 0``), so ``phi_s`` learns
nothing there; ``self_loops=True`` or ``"softmax"`` make the weights depend on ``S``.
"""

from __future__ import annotations

from collections.abc import Sequence

from tensordict.nn import TensorDictSequential

from torchrl_cdc.keys import GROUP, GroupKeys
from torchrl_cdc.modules.attention import HeatKernelAttention
from torchrl_cdc.modules.graph_builder import GraphBuilder
from torchrl_cdc.modules.heat_kernel import DEFAULT_DELTA
from torchrl_cdc.modules.policy_head import PolicyHead


class CDCActor(TensorDictSequential):
    """Builds the three CDC stages for one agent group.

    Args:
        observation_dim: per-agent observation size.
        action_spec: per-agent action spec (``Bounded`` or ``OneHot``).
        message_dim: size of the pairwise messages ``c_uv``.
        hidden_sizes: hidden layers of ``phi_c`` and ``phi_p`` (paper: two of 64).
        strength_hidden_sizes: hidden layers of ``phi_s``; ``()`` is one linear layer on
            ``c_uv`` (the paper's text gives it two of 64 too).
        weighting: ``"heat"`` (the paper), ``"heat_fixed"``, the ablations ``"softmax"``,
            ``"mean"``, ``"knn"``, or ``"self"`` (no communication).
        delta: the stable-time threshold of the heat kernel (paper: 0.05).
        group: the agent group whose keys are read and written.
        write_weights: also write the message weights ``H`` to ``(group, "heat_kernel")``.
        directed_messages: ``c_uv = phi_c(o_u, o_v)`` with ``u`` the receiver instead of the
            paper's symmetric ``c_uv = c_vu`` (see :class:`~torchrl_cdc.modules.PairwiseGraph`).
        policy_sees_observation: ``a_u = phi_p(m_u, o_u)`` instead of Eq. 7's ``phi_p(m_u)``.
        self_loops: give ``S`` a learned diagonal ``s_uu`` (default: 0, so that ``D`` sums the
            other agents' strengths; see :class:`~torchrl_cdc.modules.PairwiseGraph`).
        attention_kwargs: extra arguments of :class:`HeatKernelAttention` (``times``, ``p``, ``k``).
    """

    def __init__(
        self,
        observation_dim: int,
        action_spec,
        *,
        message_dim: int = 64,
        hidden_sizes: Sequence[int] = (64, 64),
        strength_hidden_sizes: Sequence[int] = (),
        weighting: str = "heat",
        delta: float = DEFAULT_DELTA,
        group: str = GROUP,
        write_weights: bool = False,
        self_loops: bool = False,
        directed_messages: bool = False,
        policy_sees_observation: bool = False,
        **attention_kwargs,
    ) -> None:
        keys = GroupKeys(group)
        graph = GraphBuilder(
            observation_dim,
            message_dim,
            hidden_sizes,
            self_loops=self_loops,
            directed=directed_messages,
            strength_hidden_sizes=strength_hidden_sizes,
            in_key=keys.observation,
            out_keys=(keys.pairwise_message, keys.connectivity),
        )
        attention = HeatKernelAttention(
            weighting,
            in_keys=(keys.pairwise_message, keys.connectivity),
            out_keys=(keys.message,),
            weights_key=keys.heat_kernel if write_weights else None,
            delta=delta,
            **attention_kwargs,
        )
        head = PolicyHead(
            message_dim,
            action_spec,
            hidden_sizes,
            in_key=keys.message,
            action_key=keys.action,
            logits_key=keys.logits,
            preactivation_key=keys.action_preactivation,
            extra_in_keys=(keys.observation,) if policy_sees_observation else (),
            extra_in_features=observation_dim if policy_sees_observation else 0,
        )
        super().__init__(graph, attention, head)
        self.is_discrete = head.is_discrete
        self.preactivation_key = head.preactivation_key
        self.weighting = weighting

"""CDC's heat-kernel attention as the communication layer of an IPPO agent built from TorchRL parts.

    python examples/ippo_heat_kernel.py [--frames 60000] [--n-agents 4] [--seed 0]

The policy is ``GraphBuilder`` (paper Eqs. 1-2: pairwise messages ``c_uv`` and strengths
``s_uv``) -> ``HeatKernelAttention`` (Eqs. 3-6: ``m_u = sum_v H_uv c_uv``, ``H`` the stable heat
kernel of the strengths) -> an MLP to a ``TanhNormal``, wrapped in TorchRL's
``ProbabilisticActor``; the critic, ``IPPOLoss``, GAE and the ``Collector`` are TorchRL's own. The
loop trains on Formation Control and prints the mean team reward of each collected batch.

The repository's trainer runs the same agent as ``ippo_heat_kernel``
(:class:`torchrl_cdc.algorithms.IPPOHeatKernelRecipe`); its comparison with plain IPPO is the
``ippo-heat-kernel`` variant of ``benchmarks/compare.py``.
"""

from __future__ import annotations

import argparse

import torch
from tensordict.nn import NormalParamExtractor, TensorDictModule, TensorDictSequential
from torchrl.collectors import Collector
from torchrl.envs import EnvBase
from torchrl.modules import MLP, MultiAgentMLP, ProbabilisticActor, TanhNormal
from torchrl.objectives import ValueEstimators
from torchrl.objectives.multiagent import IPPOLoss

from torchrl_cdc.algorithms.base import broadcast_group_flags
from torchrl_cdc.algorithms.ippo import IPPO_LOSS_KEYS
from torchrl_cdc.envs import make_env
from torchrl_cdc.keys import AGENTS
from torchrl_cdc.modules import GraphBuilder, HeatKernelAttention
from torchrl_cdc.modules.policy_head import per_agent_bounds
from torchrl_cdc.training.cli import positive_int

MESSAGE_DIM = 64


def heat_kernel_policy(env: EnvBase) -> ProbabilisticActor:
    """A stochastic policy whose agents read each other through the heat kernel."""
    observation_dim = env.observation_spec[AGENTS.observation].shape[-1]
    action_spec = env.full_action_spec[AGENTS.action]
    action_dim = action_spec.shape[-1]
    backbone = TensorDictSequential(
        GraphBuilder(observation_dim, message_dim=MESSAGE_DIM),
        HeatKernelAttention("heat"),
        TensorDictModule(
            torch.nn.Sequential(
                MLP(in_features=MESSAGE_DIM, out_features=2 * action_dim, num_cells=[64, 64]),
                NormalParamExtractor(),
            ),
            in_keys=[AGENTS.message],
            out_keys=[AGENTS("loc"), AGENTS("scale")],
        ),
        # The (N, N, F) pairwise messages stay out of the collected data.
        selected_out_keys=[AGENTS("loc"), AGENTS("scale")],
    )
    low, high = per_agent_bounds(action_spec)
    return ProbabilisticActor(
        backbone,
        in_keys=[AGENTS("loc"), AGENTS("scale")],
        out_keys=[AGENTS.action],
        distribution_class=TanhNormal,
        distribution_kwargs={"low": low, "high": high},
        return_log_prob=True,
    )


def ippo_loss(env: EnvBase, policy: ProbabilisticActor) -> IPPOLoss:
    """TorchRL's IPPO loss with a per-agent critic on each agent's own observation, and GAE."""
    observation_dim = env.observation_spec[AGENTS.observation].shape[-1]
    n_agents = env.full_action_spec[AGENTS.action].shape[-2]
    critic = TensorDictModule(
        MultiAgentMLP(
            observation_dim, 1, n_agents, centralized=False, share_params=True, num_cells=[64, 64]
        ),
        in_keys=[AGENTS.observation],
        out_keys=[AGENTS("state_value")],
    )
    loss = IPPOLoss(policy, critic)
    loss.set_keys(**IPPO_LOSS_KEYS)
    loss.make_value_estimator(ValueEstimators.GAE, gamma=0.95, lmbda=0.9)
    return loss


def train(
    frames: int, n_agents: int = 4, seed: int = 0, num_envs: int = 32, epochs: int = 4
) -> list[dict[str, float]]:
    """Collect ``frames`` frames in batches of ``num_envs`` x 50 steps, ``epochs`` updates each."""
    torch.manual_seed(seed)
    env = make_env("formation", n_agents=n_agents, num_envs=num_envs, seed=seed)
    policy = heat_kernel_policy(env)
    loss = ippo_loss(env, policy)
    optimizer = torch.optim.Adam(loss.parameters(), lr=3e-4)
    collector = Collector(
        env,
        policy,
        frames_per_batch=50 * num_envs,
        total_frames=frames,
        auto_register_policy_transforms=True,
    )
    history = []
    for batch in collector:
        batch = broadcast_group_flags(batch)
        with torch.no_grad():
            loss.value_estimator(
                batch,
                params=loss.critic_network_params,
                target_params=loss.target_critic_network_params,
            )
        for _ in range(epochs):
            losses = loss(batch.reshape(-1))
            total = losses["loss_objective"] + losses["loss_critic"] + losses["loss_entropy"]
            optimizer.zero_grad()
            total.backward()
            optimizer.step()
        reward = batch.get(("next", *AGENTS.reward)).mean().item()
        history.append({"frames": batch.numel(), "reward": reward, "loss": total.item()})
        print(f"batch {len(history)}: mean team reward {reward:.3f}, loss {total.item():.3f}")
    collector.shutdown()
    return history


def main(argv: list[str] | None = None) -> list[dict[str, float]]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=positive_int, default=60_000)
    parser.add_argument("--n-agents", type=int, default=4)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--num-envs", type=positive_int, default=32)
    args = parser.parse_args(argv)
    try:
        return train(args.frames, args.n_agents, args.seed, args.num_envs)
    except ValueError as error:  # the task's own checks (e.g. too few agents)
        parser.error(str(error))


if __name__ == "__main__":
    main()

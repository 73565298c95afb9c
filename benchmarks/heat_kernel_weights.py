"""How much the stable heat kernel lets the edge strengths pick whose messages an agent reads.

For random symmetric graphs (``S_uv = sigmoid(z)``, ``z ~ N(0, scale^2)``, zero diagonal), each
stable-time grid (its spacing; the paper gives P = 300 but not the spacing) and delta, this
measures the self-weight ``H_uu``, the spread of the off-diagonal weights ``H_uv`` (mean, std,
max), how closely ``H_uv`` follows ``S_uv`` (Pearson correlation over the off-diagonal pairs of
each graph, averaged), and the fraction of the weight each agent puts on others.

Why the grid matters: at small ``p``, ``H_uu(p) ~ 1 - p`` and ``H_uv(p) ~ p S_uv / sqrt(d_u d_v)``,
so Eq. 5's relative change between grid points is about ``step / (1 - p)`` on the diagonal and
``step / p`` off it. With ``delta`` close to ``step`` the diagonal is stable at the first grid
point (``H_uu ~ exp(-step)``) whatever ``S`` is, and an off-diagonal entry that still grows
linearly becomes stable near ``p = step / delta``, again whatever ``S`` is.

    python benchmarks/heat_kernel_weights.py
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import write_result  # noqa: E402

from torchrl_cdc.analysis.connectivity import weight_statistics  # noqa: E402
from torchrl_cdc.modules import default_times, stable_heat_kernel  # noqa: E402
from torchrl_cdc.training.cli import positive_int  # noqa: E402


def random_strengths(n_agents: int, graphs: int, scale: float, seed: int) -> torch.Tensor:
    generator = torch.Generator().manual_seed(seed)
    logits = torch.randn(graphs, n_agents, n_agents, generator=generator) * scale
    strength = torch.sigmoid(torch.triu(logits, 1))
    strength = torch.triu(strength, 1)
    return strength + strength.transpose(-1, -2)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-agents", type=int, nargs="+", default=[4, 10])
    parser.add_argument("--steps", type=float, nargs="+", default=[0.01, 0.05, 0.2, 1.0])
    parser.add_argument("--deltas", type=float, nargs="+", default=[0.05])
    parser.add_argument("--graphs", type=positive_int, default=1000)
    parser.add_argument("--scale", type=float, default=1.0, help="std of the sigmoid logits")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    if min(args.n_agents) < 2:
        parser.error(f"--n-agents: a graph needs at least 2 agents, got {min(args.n_agents)}")
    rows = []
    for n_agents in args.n_agents:
        strength = random_strengths(n_agents, args.graphs, args.scale, args.seed)
        for step in args.steps:
            for delta in args.deltas:
                heat = stable_heat_kernel(strength, default_times(step=step), delta=delta)
                row = {"n_agents": n_agents, "time_step": step, "delta": delta}
                row.update(weight_statistics(strength, heat))
                rows.append(row)
                print(
                    f"N={n_agents:>2} step={step:<5} delta={delta:<5} "
                    f"H_uu {row['self_weight_mean']:.3f} ± {row['self_weight_std']:.3f}  "
                    f"off-diag mean {row['off_diagonal_mean']:.3f} max "
                    f"{row['off_diagonal_max']:.3f}  corr(H, S) {row['corr_H_with_S']:.2f}  "
                    f"on others {row['weight_on_others']:.2f}"
                )
    path = write_result(
        "heat_kernel_weights.json",
        {"graphs": args.graphs, "logit_scale": args.scale, "seed": args.seed, "rows": rows},
    )
    print(f"wrote {path}")


if __name__ == "__main__":
    main()

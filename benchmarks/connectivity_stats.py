"""What a trained CDC policy's graph looks like: edge strengths S and message weights H.

Rolls out greedy episodes of a run (or a shipped policy) and summarises, over every step and
off-diagonal pair, the edge strengths ``s_uv = sigmoid(phi_s(c_uv))`` (how many are saturated:
below 0.01 or above 0.99, the "dead" and "always on" edges) and the weights ``H_uv`` of Eq. 6
(self-weight, the share each agent reads from the others, corr(H, S) within a step).

    python benchmarks/connectivity_stats.py torchrl_cdc/pretrained/formation_N4 --episodes 50
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import repository_path, write_result  # noqa: E402
from heat_kernel_weights import weight_stats  # noqa: E402

from torchrl_cdc.analysis import rollout_run  # noqa: E402
from torchrl_cdc.keys import AGENTS  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--name", default=None, help="output name (default: the run's folder)")
    args = parser.parse_args()
    try:
        rollout, loaded = rollout_run(args.run_dir, episodes=args.episodes)
    except (ValueError, FileNotFoundError) as error:
        parser.error(f"{args.run_dir}: {error}")
    strength = rollout.rollout.get(AGENTS.connectivity).double()
    heat = rollout.heat_kernel.double()
    n = strength.shape[-1]
    strength, heat = strength.reshape(-1, n, n), heat.reshape(-1, n, n)
    off = ~torch.eye(n, dtype=torch.bool)
    s_off = strength[:, off]
    stats = {
        "steps": strength.shape[0],
        "strength_mean": float(s_off.mean()),
        "strength_std": float(s_off.std()),
        "strength_below_0.01": float((s_off < 0.01).double().mean()),
        "strength_above_0.99": float((s_off > 0.99).double().mean()),
        **weight_stats(strength, heat),
    }
    name = args.name or args.run_dir.name
    path = write_result(
        f"connectivity_{name}.json",
        {
            "run": repository_path(args.run_dir),
            "checkpoint_frames": loaded.checkpoint_frames,
            "episodes": args.episodes,
            "stats": stats,
        },
    )
    for key, value in stats.items():
        print(f"{key:>32}: {value:.4g}")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()

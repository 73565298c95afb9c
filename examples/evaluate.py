"""Evaluate a saved run: ``python examples/evaluate.py DIR [--n-agents M] [--episodes K]``.

Prints the paper's metrics as JSON; ``--n-agents`` runs the trained policy with another team size.
"""

import argparse
import json
import sys
from pathlib import Path

from torchrl_cdc.training.evaluation import evaluate_run


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--n-agents", type=int, default=None)
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--checkpoint", default="best.pt", choices=("best.pt", "last.pt"))
    parser.add_argument("--seed", type=int, default=12_345)
    parser.add_argument("--device", default=None)
    parser.add_argument("--json", type=Path, help="also write the result here")
    args = parser.parse_args(argv)
    try:
        result = evaluate_run(
            args.run_dir,
            n_agents=args.n_agents,
            episodes=args.episodes,
            checkpoint=args.checkpoint,
            seed=args.seed,
            device=args.device,
        )
    except (ValueError, FileNotFoundError) as error:
        parser.error(str(error))
    text = json.dumps(result, indent=2)
    print(text)
    if args.json:
        args.json.write_text(text)
    return result


if __name__ == "__main__":
    main(sys.argv[1:])

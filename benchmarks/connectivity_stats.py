"""What a trained CDC policy's graph looks like: edge strengths S and message weights H.

Rolls out greedy episodes of a run (or a shipped policy) and summarises
(``torchrl_cdc.analysis.connectivity``), over every step before an episode's end and every
off-diagonal pair, the edge strengths ``s_uv = sigmoid(phi_s(c_uv))`` (how many are saturated:
below 0.01 or above 0.99, the "dead" and "always on" edges) and the weights ``H_uv`` of Eq. 6
(self-weight, the share each agent reads from the others, corr(H, S) within a step).

    python benchmarks/connectivity_stats.py torchrl_cdc/pretrained/formation_N4 --episodes 50
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import repository_path, result_file, script_command, write_result  # noqa: E402

from torchrl_cdc.analysis import connectivity_statistics, rollout_run  # noqa: E402
from torchrl_cdc.training.cli import positive_int, run_directory  # noqa: E402


def main(argv: list[str] | None = None) -> dict[str, float]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=run_directory, metavar="RUN_DIR")
    parser.add_argument("--episodes", type=positive_int, default=50)
    parser.add_argument("--name", default=None, help="output name (default: the run's folder)")
    parser.add_argument(
        "--out",
        type=result_file,
        default=None,
        help="where to write the JSON (default: connectivity_NAME.json in the results folder)",
    )
    args = parser.parse_args(argv)
    try:
        out = args.out or result_file(f"connectivity_{args.name or args.run_dir.name}.json")
    except argparse.ArgumentTypeError as error:
        parser.error(f"--name: {error}")
    try:
        rollout, loaded = rollout_run(args.run_dir, episodes=args.episodes)
        stats = connectivity_statistics(rollout)
    except (ValueError, FileNotFoundError) as error:
        parser.error(f"{args.run_dir}: {error}")
    path = write_result(
        out.resolve(),
        {
            "command": script_command("connectivity_stats.py", argv),
            "run": repository_path(args.run_dir),
            "checkpoint_frames": loaded.checkpoint_frames,
            "episodes": args.episodes,
            "stats": stats,
        },
    )
    for key, value in stats.items():
        print(f"{key:>32}: {value:.4g}")
    print(f"wrote {path}")
    return stats


if __name__ == "__main__":
    main()

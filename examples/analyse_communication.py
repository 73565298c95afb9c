"""Communication analysis of a trained run (paper Section 4.4: Figs. 5-6, Table 3).

    python examples/analyse_communication.py RUN_DIR [--episodes 10] [--out RUN_DIR/analysis]

Rolls out greedy episodes of the run's best checkpoint and writes PNG frames and an animated GIF
of the communication graph on the arena, the heatmap and circular-layout graph of the
episode-averaged heat kernel, and the degree-centrality table (JSON and Markdown). See
:mod:`torchrl_cdc.analysis.communication` for the files. Takes seconds on a CPU.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from torchrl_cdc.analysis import analyse_communication
from torchrl_cdc.training.evaluation import EVALUATION_SEED


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--episodes", type=int, default=10, help="greedy episodes (default 10)")
    parser.add_argument("--out", type=Path, help="output folder (default RUN_DIR/analysis)")
    parser.add_argument("--episode", type=int, default=0, help="the episode to draw (default 0)")
    parser.add_argument(
        "--frames", type=int, default=5, help="PNG frames of the drawn episode; 0 for every step"
    )
    parser.add_argument("--n-agents", type=int, help="roll out with another team size")
    parser.add_argument(
        "--checkpoint",
        default="best.pt",
        help="a file in RUN_DIR/checkpoints: best.pt, last.pt or policy_<frames>.pt",
    )
    parser.add_argument("--seed", type=int, default=EVALUATION_SEED)
    parser.add_argument("--max-steps", type=int, help="cut the episodes after this many steps")
    parser.add_argument("--fps", type=int, default=5, help="GIF frame rate")
    parser.add_argument("--no-gif", dest="gif", action="store_false")
    args = parser.parse_args(argv)
    try:
        result = analyse_communication(
            args.run_dir,
            args.out,
            episodes=args.episodes,
            episode=args.episode,
            n_frames=args.frames,
            n_agents=args.n_agents,
            checkpoint=args.checkpoint,
            seed=args.seed,
            max_steps=args.max_steps,
            gif=args.gif,
            fps=args.fps,
        )
    except (ValueError, FileNotFoundError) as error:
        parser.error(str(error))
    print(json.dumps(result["written"], indent=2))
    print(Path(result["written"]["degree_centrality_md"]).read_text())
    return result


if __name__ == "__main__":
    main(sys.argv[1:])

"""Team-size transfer of CDC (paper Appendix A, "Varying the number of agents").

    python benchmarks/team_size_transfer.py RUN_DIR [RUN_DIR ...] [--team-sizes N [N ...]]
        [--episodes 100] [--checkpoint best.pt] [--out benchmarks/results/team_size_transfer.json]

Each RUN_DIR is a trained run (CDC trained with 4 agents, as in the paper's appendix, or with
10, the scalable sizes); its greedy policy is evaluated with every team size (by default 3 to 8
for a 4-agent run, 6 to 16 for a 10-agent one) on ``--episodes`` episodes, reporting the
farthest agent's distance to the landmark at the end of the episode (the paper's metric, on
Pack), and the task's own metrics (Formation and Line: reward, time, success and the farthest
agent's distance to its matched target, which their tables lead with). See
:mod:`torchrl_cdc.analysis.transfer` for the definitions.

Writes ``benchmarks/results/team_size_transfer.json`` (``--out``) (command, code version, machine,
the run directories and their checkpoints, every metric) and ``team_size_transfer.md`` (one table
per run, in the layout of the paper's table). Takes about a minute per run with 100 episodes on a
2-core CPU.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import RESULTS, json_path, machine, repository_path, script_command, write_page  # noqa: E402

from torchrl_cdc.analysis.transfer import (  # noqa: E402
    DEFAULT_TEAM_SIZES,
    team_size_transfer,
    transfer_table_markdown,
)
from torchrl_cdc.training.checkpoint import save_json  # noqa: E402
from torchrl_cdc.training.cli import run_directory  # noqa: E402
from torchrl_cdc.training.evaluation import EVALUATION_SEED  # noqa: E402
from torchrl_cdc.training.trainer import code_version  # noqa: E402


def make_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("run_dirs", type=run_directory, nargs="+", metavar="RUN_DIR")
    parser.add_argument(
        "--team-sizes",
        type=int,
        nargs="+",
        help="the same sizes for every run; default: by the size each run was trained with, "
        + "; ".join(f"{n}: {list(sizes)}" for n, sizes in sorted(DEFAULT_TEAM_SIZES.items())),
    )
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=EVALUATION_SEED)
    parser.add_argument(
        "--checkpoint",
        default="best.pt",
        help="the file in each run's checkpoints/ that is evaluated: best.pt, last.pt or an "
        "evaluation's policy_<frames>.pt",
    )
    parser.add_argument(
        "--out",
        type=json_path,
        default=RESULTS / "team_size_transfer.json",
        help="result JSON; the Markdown table goes beside it (.md)",
    )
    return parser


def main(argv: list[str] | None = None) -> list[dict]:
    parser = make_parser()
    args = parser.parse_args(argv)
    reports = []
    for run_dir in args.run_dirs:
        try:
            report = team_size_transfer(
                run_dir,
                args.team_sizes,
                episodes=args.episodes,
                seed=args.seed,
                checkpoint=args.checkpoint,
            )
        except (ValueError, FileNotFoundError) as error:
            parser.error(f"{run_dir}: {error}")
        print(transfer_table_markdown(report))
        reports.append({**report, "run": repository_path(run_dir)})
    payload = {
        "command": script_command("team_size_transfer.py", argv),
        "code_version": code_version(),
        "machine": machine(),
        "team_sizes": args.team_sizes,
        "episodes": args.episodes,
        "seed": args.seed,
        "runs": reports,
    }
    write(payload, reports, args.out)
    print(f"wrote {args.out} and {args.out.with_suffix('.md')}")
    return reports


def write(payload: dict, reports: list[dict], out: Path) -> None:
    """The JSON payload at ``out`` and the Markdown tables beside it."""
    out.parent.mkdir(parents=True, exist_ok=True)
    save_json(out, payload)
    header = (
        "# Team-size transfer (paper Appendix A)\n\n"
        "Greedy policies evaluated with other team sizes than they were trained with, mean ± "
        "std over episodes. Pack: `farthest_distance` is the paper's metric (distance of the "
        "farthest agent to the landmark at the end of the episode); Formation and Line: "
        "`farthest_target_distance`, the farthest agent's distance to its matched target "
        "(0 is perfect).\n\n"
        f"    {payload['command']}\n\n"
        f"Code: {payload['code_version']['commit']}"
        f"{' (uncommitted changes)' if payload['code_version']['dirty'] else ''}.\n\n"
    )
    tables = "\n".join(transfer_table_markdown(report) for report in reports)
    write_page(out, header + tables)


if __name__ == "__main__":
    main(sys.argv[1:])

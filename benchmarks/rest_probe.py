"""Does a trained Formation/Line team rest at the optimum? (see torchrl_cdc.analysis.rest)

    python benchmarks/rest_probe.py RUN_DIR [RUN_DIR ...] [--episodes 200]
        [--out benchmarks/results/rest_probe.json]

Each run's best training checkpoint (the critic is needed: policy-only checkpoints are refused);
writes the JSON (command, code version, one row per run) and a Markdown table beside it (``.md``).
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import RESULTS, write_result  # noqa: E402

from torchrl_cdc.analysis.rest import rest_probe  # noqa: E402

COLUMNS = ("actor_push", "critic_prefers_rest", "q_actor", "q_rest", "critic_slope_at_rest")
LAST_COLUMNS = ("speed_at_end",)


def table(rows: list[dict]) -> str:
    steps = sorted(rows[0]["drift"], key=int) if rows else []
    drift_columns = [f"distance / success after {step}" for step in steps]
    lines = [
        "| run | frames | " + " | ".join([*COLUMNS, *drift_columns, *LAST_COLUMNS]) + " |",
        "|---" * (len(COLUMNS) + len(drift_columns) + len(LAST_COLUMNS) + 2) + "|",
    ]
    for row in rows:
        values = [f"{row[column]:.3f}" for column in COLUMNS]
        values += [
            f"{row['drift'][step]['matched_distance']:.3f} / {row['drift'][step]['success']:.2f}"
            for step in steps
        ]
        values += [f"{row[column]:.3f}" for column in LAST_COLUMNS]
        lines.append(f"| `{row['run']}` | {row['frames']:,} | " + " | ".join(values) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("run_dirs", type=Path, nargs="+", metavar="RUN_DIR")
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--out", type=Path, default=RESULTS / "rest_probe.json")
    argv = sys.argv[1:] if argv is None else argv
    args = parser.parse_args(argv)
    command = shlex.join(["python", "benchmarks/rest_probe.py", *argv])
    rows = []
    for run_dir in args.run_dirs:
        try:
            rows.append({"run": run_dir.name, **rest_probe(run_dir, episodes=args.episodes)})
        except ValueError as error:
            parser.error(str(error))
        print(table(rows[-1:]), end="")
    path = write_result(
        args.out.resolve(), {"command": command, "episodes": args.episodes, "runs": rows}
    )
    header = (
        "# At the optimum: does a trained team rest there?\n\n"
        "Every episode starts with each agent on its matched target at rest. `actor_push`: how "
        "far the greedy actor's action is from the rest action (0 = it rests; continuous "
        "actions lie in [-1, 1]^2); `critic_prefers_rest`: share of episodes where "
        "Q(o*, rest) > Q(o*, actor); `q_actor`, `q_rest`: their means; `critic_slope_at_rest`: "
        "|dQ/da| of one agent at rest. Then the greedy policy runs from there: mean matched "
        "distance and success after each number of steps (success needs every agent within "
        "0.05), and the agents' mean speed on the last step (`speed_at_end`).\n\n"
        f"    {command}\n\n"
    )
    path.with_suffix(".md").write_text(header + table(rows))
    print(f"wrote {path} and {path.with_suffix('.md')}")
    return rows


if __name__ == "__main__":
    main(sys.argv[1:])

"""Does a trained Formation/Line team rest at the optimum? (see torchrl_cdc.analysis.rest)

    python benchmarks/rest_probe.py RUN_DIR [RUN_DIR ...] [--episodes 200]
        [--checkpoint best.pt] [--out benchmarks/results/rest_probe.json]

Each run's best training checkpoint (the critic is needed: policy-only checkpoints are refused);
writes the JSON (command, code version, one row per run) and a Markdown table beside it (``.md``).
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import per_run_report  # noqa: E402

from torchrl_cdc.analysis.rest import rest_probe  # noqa: E402

COLUMNS = ("actor_push", "critic_prefers_rest", "q_actor", "q_rest", "critic_slope_at_rest")
LAST_COLUMNS = ("speed_at_end",)


def table(rows: list[dict]) -> str:
    # Every run's steps: runs with other horizons are drifted to other last steps.
    steps = sorted({step for row in rows for step in row["drift"]}, key=int)
    drift_columns = [f"distance / success after {step}" for step in steps]
    lines = [
        "| run | frames | " + " | ".join([*COLUMNS, *drift_columns, *LAST_COLUMNS]) + " |",
        "|---" * (len(COLUMNS) + len(drift_columns) + len(LAST_COLUMNS) + 2) + "|",
    ]
    for row in rows:
        values = [f"{row[column]:.3f}" for column in COLUMNS]
        values += [
            f"{drift['matched_distance']:.3f} / {drift['success']:.2f}" if drift else "–"
            for drift in (row["drift"].get(step) for step in steps)
        ]
        values += [f"{row[column]:.3f}" for column in LAST_COLUMNS]
        lines.append(f"| `{row['run']}` | {row['frames']:,} | " + " | ".join(values) + " |")
    return "\n".join(lines) + "\n"


HEADER = (
    "# At the optimum: does a trained team rest there?\n\n"
    "Every episode starts with each agent on its matched target at rest. `actor_push`: how "
    "far the greedy actor's action is from the rest action (0 = it rests; continuous "
    "actions lie in [-1, 1]^2); `critic_prefers_rest`: share of episodes where "
    "Q(o*, rest) > Q(o*, actor); `q_actor`, `q_rest`: their means; `critic_slope_at_rest`: "
    "|dQ/da| of one agent at rest. Then the greedy policy runs from there: mean matched "
    "distance and success after each number of steps (success needs every agent within "
    "0.05), and the agents' mean speed on the last step (`speed_at_end`)."
)


def main(argv: list[str] | None = None) -> list[dict]:
    return per_run_report(
        argv,
        description=__doc__,
        script="rest_probe.py",
        out_name="rest_probe.json",
        episodes=200,
        row_of=lambda run_dir, episodes, checkpoint: {
            "run": run_dir.name,
            **rest_probe(run_dir, episodes=episodes, checkpoint=checkpoint),
        },
        table=table,
        header=HEADER,
        checkpoint_help="the full checkpoint measured in each run (best.pt, last.pt): the critic "
        "is needed, so an evaluation's policy_<frames>.pt is refused",
    )


if __name__ == "__main__":
    main(sys.argv[1:])

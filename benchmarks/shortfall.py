"""Shape or spacing: why trained Formation/Line runs miss success (torchrl_cdc.analysis.shortfall).

    python benchmarks/shortfall.py RUN_DIR [RUN_DIR ...] [--episodes 100]
        [--checkpoint best.pt | --checkpoint 'policy_*.pt']
        [--out benchmarks/results/shortfall.json]

For each run, greedy episodes of its best checkpoint on the evaluation seed; writes the JSON
(command, code version, one row per run) and a Markdown table beside it (``.md``).
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import per_run_report  # noqa: E402

from torchrl_cdc.analysis.rollout import rollout_run  # noqa: E402
from torchrl_cdc.analysis.shortfall import (  # noqa: E402
    SETTLE_STEPS,
    SHAPED_TASKS,
    settling,
    shortfall,
)

COLUMNS = (
    "success_at_end",
    "matched_distance",
    "shape_distance",
    "spacing_share",
    "agents_on_shape",
    "agents_at_target",
    "late_motion",
    "late_target_changes",
)


def table(rows: list[dict]) -> str:
    lines = [
        "| run | frames | " + " | ".join(COLUMNS) + " |",
        "|---" * (len(COLUMNS) + 2) + "|",
    ]
    for row in rows:
        values = " | ".join(f"{row[column]:.3f}" for column in COLUMNS)
        lines.append(f"| `{row['run']}` | {row['frames']:,} | {values} |")
    return "\n".join(lines) + "\n"


def shortfall_row(run_dir: Path, episodes: int, checkpoint: str = "best.pt") -> dict:
    rollout, loaded = rollout_run(run_dir, episodes=episodes, graph=False, checkpoint=checkpoint)
    if rollout.scenario not in SHAPED_TASKS:
        raise ValueError(f"a {rollout.scenario} run; shortfall covers {SHAPED_TASKS}")
    row = {"run": run_dir.name, "scenario": rollout.scenario, "frames": loaded.checkpoint_frames}
    return {**row, **shortfall(rollout), **settling(rollout)}


HEADER = (
    "# Shape or spacing: where trained runs miss success\n\n"
    "At the end of greedy episodes: `matched_distance` to the matched target (the reward's), "
    "`shape_distance` to the curve the targets lie on (Formation: the circle of radius 0.5; "
    "Line: the segment between the landmarks), `spacing_share` = 1 - shape / matched (the "
    "part only coordination can remove), and the fractions of agents within 0.05 of the "
    "curve and of their target, all on the last step (`success_at_end`: every agent at "
    "its target then; the paper's success counts an episode that got there at any step). "
    f"Over the last {SETTLE_STEPS} steps: `late_motion`, the distance an agent moves per "
    "step, and `late_target_changes`, the share of steps on which the optimal assignment "
    "gives some agent another target (a team that has settled has both near 0). "
    "Means over episodes and agents."
)


def main(argv: list[str] | None = None) -> list[dict]:
    return per_run_report(
        argv,
        description=__doc__,
        script="shortfall.py",
        out_name="shortfall.json",
        episodes=100,
        row_of=shortfall_row,
        table=table,
        header=HEADER,
    )


if __name__ == "__main__":
    main(sys.argv[1:])

"""Whether trained CDC teams weigh near agents' messages more (torchrl_cdc.analysis.proximity).

    python benchmarks/weights_by_distance.py RUN_DIR [RUN_DIR ...] [--episodes 50]
        [--checkpoint best.pt] [--out benchmarks/results/weights_by_distance.json]

For each run (or shipped policy), greedy episodes on the seed of the analyses; writes the JSON
(command, code version, one row per run) and a Markdown table beside it (``.md``).
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import per_run_report  # noqa: E402

from torchrl_cdc.analysis.proximity import weight_by_distance  # noqa: E402
from torchrl_cdc.analysis.rollout import rollout_run  # noqa: E402


def ranked(values: list[float]) -> str:
    return " ".join(f"{value:.3f}" for value in values)


def table(rows: list[dict]) -> str:
    lines = [
        "| run | N | task | frames | H_uu | share of H on the others, nearest first | uniform "
        "| s_uv, nearest first | corr(H, distance) | nearest | farthest |",
        "|---" * 11 + "|",
    ]
    for row in rows:
        lines.append(
            f"| `{row['run']}` | {row['n_agents']} | {row['scenario']} | {row['frames']:,} "
            f"| {row['self_weight']:.3f} | {ranked(row['share_by_rank'])} "
            f"| {row['uniform_share']:.3f} | {ranked(row['strength_by_rank'])} "
            f"| {row['corr_H_with_distance']:.2f} | {row['nearest_distance']:.2f} "
            f"| {row['farthest_distance']:.2f} |"
        )
    return "\n".join(lines) + "\n"


def distance_row(run_dir: Path, episodes: int, checkpoint: str = "best.pt") -> dict:
    rollout, loaded = rollout_run(run_dir, episodes=episodes, checkpoint=checkpoint)
    return {
        "run": run_dir.name,
        "scenario": rollout.scenario,
        "n_agents": rollout.n_agents,
        "frames": loaded.checkpoint_frames,
        "checkpoint": checkpoint,
        **weight_by_distance(rollout),
    }


HEADER = (
    "# Do trained teams weigh near agents' messages more?\n\n"
    "Greedy episodes of each run's checkpoint on the seed of the analyses, every step and "
    "agent u: the others ranked by distance, nearest first, and the share of u's weight on "
    "the others, sum over v != u of H_uv (Eq. 6), that goes to each rank (a kernel blind to "
    "distance gives every rank the `uniform` 1 / (N - 1)); the edge strengths s_uv (Eq. 2) by "
    "the same rank; the correlation of H_uv with the distance over a step's pairs (negative: "
    "nearer pairs weigh more); the mean distance to the nearest and the farthest other agent."
)


def main(argv: list[str] | None = None) -> list[dict]:
    return per_run_report(
        argv,
        description=__doc__,
        script="weights_by_distance.py",
        out_name="weights_by_distance.json",
        episodes=50,
        row_of=distance_row,
        table=table,
        header=HEADER,
    )


if __name__ == "__main__":
    main(sys.argv[1:])

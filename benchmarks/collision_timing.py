"""When trained Navigation teams collide (torchrl_cdc.analysis.collisions).

    python benchmarks/collision_timing.py RUN_DIR [RUN_DIR ...] [--episodes 100]
        [--checkpoint best.pt] [--out benchmarks/results/collision_timing.json]

For each run, greedy episodes on the seed of the analyses; writes the JSON (command, code
version, one row per run and checkpoint) and a Markdown table beside it (``.md``).
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import per_run_report  # noqa: E402

from torchrl_cdc.analysis.collisions import collision_timing  # noqa: E402
from torchrl_cdc.analysis.rollout import rollout_run  # noqa: E402


def table(rows: list[dict]) -> str:
    stretches = [stretch["steps"] for stretch in rows[0]["stretches"]] if rows else []
    lines = [
        "| run | N | frames | reward | coverage | collisions | "
        + " | ".join(f"steps {steps}" for steps in stretches)
        + " | path length | "
        + " | ".join(f"motion {steps}" for steps in stretches)
        + " |",
        "|---" * (2 * len(stretches) + 7) + "|",
    ]
    for row in rows:
        collisions = " | ".join(f"{stretch['collisions']:.1f}" for stretch in row["stretches"])
        motion = " | ".join(f"{stretch['motion']:.3f}" for stretch in row["stretches"])
        lines.append(
            f"| `{row['run']}` | {row['n_agents']} | {row['frames']:,} | {row['reward']:.2f} "
            f"| {row['coverage']:.2f} | {row['collisions']:.1f} | {collisions} "
            f"| {row['path_length']:.2f} | {motion} |"
        )
    return "\n".join(lines) + "\n"


def timing_row(run_dir: Path, episodes: int, checkpoint: str = "best.pt") -> dict:
    rollout, loaded = rollout_run(run_dir, episodes=episodes, checkpoint=checkpoint, graph=False)
    timing = collision_timing(rollout)
    return {
        "run": run_dir.name,
        "n_agents": rollout.n_agents,
        "frames": loaded.checkpoint_frames,
        "checkpoint": checkpoint,
        "reward": float(rollout.metrics["reward"].double().mean()),
        **timing,
    }


HEADER = (
    "# When Navigation teams collide\n\n"
    "Greedy episodes of each run's checkpoint on the seed of the analyses (not the final "
    "evaluation's episodes, so its numbers differ a little from the results tables). "
    "`collisions`: colliding agent pairs summed over the "
    "episode (the task's metric; each costs the collision penalty, 1 by default), mean over "
    "episodes, then the same over each third of the episode's steps. `coverage`: the "
    "reward's other term, minus the summed distance from each landmark to its closest agent "
    "(so reward = coverage - penalty × collisions). `path length`: the distance an agent "
    "travels in an episode (mean over agents and episodes); `motion`: the mean distance an "
    "agent moves in one step of each third (a team that settles on its landmarks slows down)."
)


def main(argv: list[str] | None = None) -> list[dict]:
    return per_run_report(
        argv,
        description=__doc__,
        script="collision_timing.py",
        out_name="collision_timing.json",
        episodes=100,
        row_of=timing_row,
        table=table,
        header=HEADER,
    )


if __name__ == "__main__":
    main(sys.argv[1:])

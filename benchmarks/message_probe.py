"""Whether a Line run's messages tell each agent where its target is
(torchrl_cdc.analysis.message_probe).

    python benchmarks/message_probe.py RUN_DIR [RUN_DIR ...] [--episodes 100]
        [--out benchmarks/results/message_probe.json]

For each run, greedy episodes of its best checkpoint on the evaluation seed (the last fifth
held out); writes the JSON (command, code version, one row per run) and a Markdown table
beside it (``.md``).
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import per_run_report  # noqa: E402

from torchrl_cdc.analysis.message_probe import message_probe  # noqa: E402
from torchrl_cdc.analysis.rollout import rollout_run  # noqa: E402

COLUMNS = (
    "error_none",
    "error_observation",
    "error_with_message",
    "error_none_late",
    "error_observation_late",
    "error_with_message_late",
    "error_with_rank_late",
    "within_success_with_message_late",
)


def table(rows: list[dict]) -> str:
    lines = [
        "| run | N | frames | success | " + " | ".join(COLUMNS) + " |",
        "|---" * (len(COLUMNS) + 4) + "|",
    ]
    for row in rows:
        values = " | ".join(f"{row[column]:.3f}" for column in COLUMNS)
        lines.append(
            f"| `{row['run']}` | {row['n_agents']} | {row['frames']:,} | {row['success']:.2f} "
            f"| {values} |"
        )
    return "\n".join(lines) + "\n"


def probe_row(run_dir: Path, episodes: int, checkpoint: str = "best.pt") -> dict:
    rollout, loaded = rollout_run(
        run_dir, episodes=episodes, checkpoint=checkpoint, graph=False, messages=True
    )
    return {
        "run": run_dir.name,
        "n_agents": rollout.n_agents,
        "frames": loaded.checkpoint_frames,
        "success": float(rollout.metrics["success"].double().mean()),
        **message_probe(rollout),
    }


HEADER = (
    "# What the messages say about the spacing (Line)\n\n"
    "A probe (an MLP, 2 x 128) fitted on each run's greedy rollouts predicts every agent's "
    "displacement to its matched target at every step, from its observation alone and from "
    "its observation and its message sum m_u (Eq. 6), and, for reference, from its observation "
    "and its rank along the segment (privileged: what counting the others would tell it); "
    "scored on held-out episodes (the last fifth). `error_*`: mean distance between predicted "
    "and true target (`error_none`: predicting no move, the mean matched distance); "
    "`within_success_*`: the share of rows "
    "placed within 0.05 of the target, the success distance; `_late`: over the last 10 steps of "
    "each episode, where the shortfall is measured. `success`: the rollouts' own."
)


def main(argv: list[str] | None = None) -> list[dict]:
    return per_run_report(
        sys.argv[1:] if argv is None else argv,
        description=__doc__,
        script="message_probe.py",
        out_name="message_probe.json",
        episodes=100,
        row_of=probe_row,
        table=table,
        header=HEADER,
    )


if __name__ == "__main__":
    main(sys.argv[1:])

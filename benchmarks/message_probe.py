"""Whether a Line run's messages tell each agent where its target is
(torchrl_cdc.analysis.message_probe).

    python benchmarks/message_probe.py RUN_DIR [RUN_DIR ...] [--episodes 100]
        [--checkpoint best.pt | --checkpoint 'policy_*.pt']
        [--out benchmarks/results/message_probe.json]

For each run (and checkpoint), greedy episodes on the seed of the analyses; writes the JSON
(command, code version, one row per run and checkpoint) and a Markdown table beside it (``.md``).
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import per_run_report  # noqa: E402

from torchrl_cdc.analysis.message_probe import PROBE_HIDDEN, message_probe  # noqa: E402
from torchrl_cdc.analysis.rollout import rollout_run  # noqa: E402
from torchrl_cdc.analysis.shortfall import SETTLE_STEPS  # noqa: E402
from torchrl_cdc.envs.formation import SUCCESS_DISTANCE  # noqa: E402

COLUMNS = (
    "error_none_late",
    "error_position_late",
    "error_message_late",
    "error_with_message_late",
    "error_with_rank_late",
    "within_success_none_late",
    "within_success_with_message_late",
)


def table(rows: list[dict]) -> str:
    lines = [
        "| run | N | frames | success | " + " | ".join(COLUMNS) + " | gain_message_late |",
        "|---" * (len(COLUMNS) + 5) + "|",
    ]
    for row in rows:
        values = " | ".join(f"{row[column]:.3f}" for column in COLUMNS)
        gain = f"{row['gain_message_late']:.3f} ± {row['gain_message_late_std']:.3f}"
        lines.append(
            f"| `{row['run']}` | {row['n_agents']} | {row['frames']:,} | {row['success']:.2f} "
            f"| {values} | {gain} |"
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
    f"Probes (MLPs, 2 x {PROBE_HIDDEN}) fitted on each run's greedy rollouts predict every "
    "agent's displacement to its matched target at every step from: `position`, its position "
    "and the landmark offsets (its own view without communication; velocity is left out, as it "
    "integrates the actions earlier messages chose); `message`, its message sum m_u alone "
    "(Eq. 6, the policy head's input); `with_message`, both; `with_rank`, its position and its "
    "rank along the segment (privileged: what counting the others would give). Episodes are "
    "split into 5 folds, each predicted by probes fitted on the others. `error_*`: mean "
    "distance between predicted and true displacement (`none`: predicting no move, the mean "
    f"matched distance); `within_success_*`: the share within {SUCCESS_DISTANCE} of the "
    f"target; `_late`: over the last {SETTLE_STEPS} steps of each episode, where the "
    "shortfall is measured; `gain_message_late`: error_position - error_with_message there, "
    "mean ± std over folds. `success`: the rollouts' own."
)


def main(argv: list[str] | None = None) -> list[dict]:
    return per_run_report(
        argv,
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

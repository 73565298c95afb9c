"""Whether messages of Eq. 1's shape could tell a Line agent its rank along the segment
(torchrl_cdc.analysis.message_probe.rank_capacity).

    python benchmarks/rank_capacity.py RUN_DIR [RUN_DIR ...] [--episodes 50]
        [--out benchmarks/results/rank_capacity.json]

For each run, greedy episodes on the seed of the analyses give the team observations; on all
but the last 10, a fresh network is trained on each agent's rank directly, and scored on those
10. Writes the JSON (command, code version, one row per run) and a Markdown table beside it.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import per_run_report  # noqa: E402

from torchrl_cdc.analysis.message_probe import (  # noqa: E402
    CAPACITY_MODELS,
    PROBE_HIDDEN,
    rank_capacity,
)
from torchrl_cdc.analysis.rollout import rollout_run  # noqa: E402

STEPS = 10_000
HELD_OUT = 10


def table(rows: list[dict]) -> str:
    lines = [
        "| run | N | frames | success | network | slot error | right slot | all right "
        "| train loss |",
        "|---" * 9 + "|",
    ]
    for row in rows:
        for name in CAPACITY_MODELS:
            scores = row[name]
            lines.append(
                f"| `{row['run']}` | {row['n_agents']} | {row['frames']:,} "
                f"| {row['success']:.2f} | {name} | {scores['slot_error']:.3f} "
                f"| {scores['right_slot']:.3f} | {scores['all_right']:.3f} "
                f"| {scores['train_loss']:.4f} |"
            )
    return "\n".join(lines) + "\n"


def capacity_row(run_dir: Path, episodes: int, checkpoint: str = "best.pt") -> dict:
    rollout, loaded = rollout_run(
        run_dir, episodes=episodes, checkpoint=checkpoint, graph=False, messages=True
    )
    return {
        "run": run_dir.name,
        "n_agents": rollout.n_agents,
        "frames": loaded.checkpoint_frames,
        "success": float(rollout.metrics["success"].double().mean()),
        "steps": STEPS,
        "held_out_episodes": HELD_OUT,
        **rank_capacity(rollout, steps=STEPS, held_out=HELD_OUT),
    }


HEADER = (
    "# Could messages of Eq. 1's shape carry a Line agent's rank?\n\n"
    "Each run's greedy rollouts give the team's observations at every step; a fresh network is "
    "trained (Adam, "
    f"{STEPS:,} batches of 256 steps) on each agent's rank along the segment, which fixes its "
    "slot, and scored on the last "
    f"{HELD_OUT} episodes, which it never saw. `own_view`: an MLP (2 x {PROBE_HIDDEN}) on the "
    "agent's own observation, what it knows without communication; `symmetric`: CDC's phi_c "
    "with c_uv = c_vu (Eq. 1, the default shape), the uniform mean of c_uv over v, and that "
    "MLP; `directed`: the same with c_uv = phi_c(o_u, o_v), u the receiver (outside the paper); "
    "`_own_view`: the MLP reads the agent's own observation beside the mean message, as the "
    "policy head does with `--policy-sees-observation`. "
    "`slot error`: the mean distance, in slots, between predicted and true rank; `right slot`: "
    "the share of agents whose nearest slot is theirs; `all right`: the share of steps where "
    "every agent's is (what success needs); `train loss`: the last batch's squared error of "
    "the rank (0 to 1). `success`: the rollouts' own."
)


def main(argv: list[str] | None = None) -> list[dict]:
    return per_run_report(
        argv,
        description=__doc__,
        script="rank_capacity.py",
        out_name="rank_capacity.json",
        episodes=50,
        row_of=capacity_row,
        table=table,
        header=HEADER,
    )


if __name__ == "__main__":
    main()

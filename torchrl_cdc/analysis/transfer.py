"""Team-size transfer: a policy trained with N agents run with other team sizes (paper App. A).

The paper's appendix table ("Varying the number of agents") trains CDC with 4 agents on Dynamic
Pack Control and tests it with 3 to 8, reporting the distance of the farthest agent to the
landmark at the end of the episode, a metric that does not depend on the team size. CDC's
parameters are shared by all agents and every operation is per agent or per pair, so the same
weights run with any ``N``; the critic is not needed at test time.

:func:`team_size_transfer` reports, for each team size, over greedy episodes:

* ``farthest_distance``: the paper's metric. Pack: the farthest agent's distance to the
  landmark after the last step, measured before a respawn (the ``distance`` metric of
  :func:`torchrl_cdc.envs.evaluate`). Other tasks: the farthest agent's distance to its nearest
  landmark after the last step (Formation's agents should end on a circle of radius 0.5 around
  it, so 0.5 is perfect there).
* Formation and Line also ``farthest_target_distance``, the farthest agent's distance to its
  matched polygon vertex (line point) after the last step, which is 0 for a perfect formation.
* the task's own metrics of :func:`torchrl_cdc.envs.evaluate` (Formation: ``reward``, ``time``,
  ``success``; Pack: ``reward``, ``distance``, ``targets_caught``).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from torch import Tensor

from torchrl_cdc.analysis.rollout import CommunicationRollout, rollout_run
from torchrl_cdc.envs.base import check_positive_int
from torchrl_cdc.envs.metrics import mean_std
from torchrl_cdc.keys import AGENTS
from torchrl_cdc.training.evaluation import EVALUATION_SEED
from torchrl_cdc.training.run_loader import load_run_configs

__all__ = ["episode_transfer_metrics", "team_size_transfer", "transfer_table_markdown"]

# By the team size a run was trained with: the paper's appendix tests a 4-agent policy with 3 to
# 8 agents; the scalable sizes' 10-agent policies go from 6 to 16.
DEFAULT_TEAM_SIZES = {4: (3, 4, 5, 6, 7, 8), 10: (6, 8, 10, 12, 14, 16)}
_MATCHED_KEY = ("next", *AGENTS("info", "matched_distance"))


def episode_transfer_metrics(rollout: CommunicationRollout) -> dict[str, Tensor]:
    """Per-episode ``{name: (E,)}``: the farthest-agent distances and the task's metrics."""
    metrics = dict(rollout.metrics)
    if rollout.scenario == "pack":
        metrics["farthest_distance"] = rollout.metrics["distance"]
    else:
        metrics["farthest_distance"] = rollout.farthest_landmark_distance()
    if _MATCHED_KEY in rollout.rollout.keys(include_nested=True):
        matched = rollout.rollout.get(_MATCHED_KEY).squeeze(-1)  # (E, T, N)
        metrics["farthest_target_distance"] = rollout.at_last_step(matched).max(-1).values
    return {key: value.float() for key, value in metrics.items()}


def team_size_transfer(
    run_dir: str | Path,
    team_sizes: Sequence[int] | None = None,
    *,
    episodes: int = 100,
    seed: int = EVALUATION_SEED,
    checkpoint: str = "best.pt",
    keep_episodes: bool = False,
) -> dict[str, Any]:
    """Evaluate the greedy policy of ``run_dir`` with each team size in ``team_sizes``
    (``None``: :data:`DEFAULT_TEAM_SIZES` of the size the run was trained with).

    Runs ``episodes`` greedy episodes per size, in envs seeded with ``seed`` (the default of
    :func:`torchrl_cdc.training.evaluation.evaluate_run`, whose metrics these match).

    Returns:
        ``{"run", "algorithm", "scenario", "trained_n_agents", "checkpoint",
        "checkpoint_frames", "episodes", "seed", "results": [{"n_agents", "metrics":
        {name: {"mean", "std"}}}, ...]}``; with ``keep_episodes`` each result also holds the
        per-episode values under ``"per_episode"``.
    """
    run_dir = Path(run_dir)
    if team_sizes is None:
        trained = load_run_configs(run_dir)[1].n_agents
        if trained not in DEFAULT_TEAM_SIZES:
            raise ValueError(
                f"{run_dir} was trained with {trained} agents, which has no default team sizes "
                f"(defaults exist for {sorted(DEFAULT_TEAM_SIZES)}): pass team_sizes"
            )
        team_sizes = DEFAULT_TEAM_SIZES[trained]
    if not team_sizes:
        raise ValueError("team_sizes is empty")
    check_positive_int("episodes", episodes)
    results, loaded = [], None
    for n_agents in team_sizes:
        rollout, loaded = rollout_run(
            run_dir,
            episodes=episodes,
            n_agents=int(n_agents),
            checkpoint=checkpoint,
            seed=seed,
            graph=False,
        )
        values = episode_transfer_metrics(rollout)
        row: dict[str, Any] = {
            "n_agents": int(n_agents),
            "metrics": {name: mean_std(value) for name, value in values.items()},
        }
        if keep_episodes:
            row["per_episode"] = {name: value.tolist() for name, value in values.items()}
        results.append(row)
    assert loaded is not None
    return {
        "run": str(run_dir),
        "algorithm": loaded.algorithm,
        "scenario": loaded.train_config.scenario,
        "trained_n_agents": loaded.train_config.n_agents,
        "checkpoint": loaded.checkpoint.name,
        "checkpoint_frames": loaded.checkpoint_frames,
        "episodes": episodes,
        "seed": seed,
        "results": results,
    }


def transfer_table_markdown(report: dict[str, Any], digits: int = 2) -> str:
    """A :func:`team_size_transfer` report in the layout of the paper's appendix table."""
    names = list(report["results"][0]["metrics"])
    order = ["farthest_distance", "farthest_target_distance", "success", "targets_caught"]
    # Pack's "distance" is the farthest-agent distance already shown first. Elsewhere the
    # distance to the nearest landmark has no good direction (0.5 is perfect on Formation, and
    # a Line team bunched at the ends scores low); the target distance stands in (JSON: both).
    hidden = {"distance"} if report["scenario"] == "pack" else {"farthest_distance"}
    columns = [n for n in order if n in names and n not in hidden] + [
        n for n in names if n not in order and n not in hidden
    ]
    lines = [
        f"{report['algorithm']} on {report['scenario']}, trained with "
        f"{report['trained_n_agents']} agents ({report['checkpoint']}, "
        f"{report['checkpoint_frames']} frames), {report['episodes']} greedy episodes per size, "
        f"run `{report['run']}`.",
        "",
        "| # agents | " + " | ".join(columns) + " |",
        "|---" * (len(columns) + 1) + "|",
    ]
    for row in report["results"]:
        cells = [
            f"{row['metrics'][c]['mean']:.{digits}f} ± {row['metrics'][c]['std']:.{digits}f}"
            for c in columns
        ]
        lines.append(f"| {row['n_agents']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"

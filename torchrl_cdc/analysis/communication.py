"""All the communication analysis of paper Section 4.4 for one trained run, written to a folder.

:func:`analyse_communication` rolls out greedy episodes of a run (:func:`rollout_run`) and
writes:

* ``frames/frame_<t>.png`` and ``frames_strip.png``: the graph ``G^t_H`` on the arena at a few
  steps of one episode (Figs. 4-5), and ``episode_<k>.gif`` with every step;
* ``heatmap.png`` and ``circular_graph.png``: the episode-averaged ``H`` as a heatmap and on a
  circular layout with node size proportional to eigenvector centrality (Fig. 6);
* ``degree_centrality.json`` and ``degree_centrality.md``: degree centrality, mean ± std at the
  first and the last step of every episode (Table 3);
* ``graph.json``: the drawn episode's averaged ``H``, every episode's eigenvector centrality and
  the episodes' task metrics.
"""

from __future__ import annotations

import json
from pathlib import Path
from types import ModuleType
from typing import Any

from torch import Tensor

from torchrl_cdc.analysis.centrality import (
    degree_statistics,
    degree_table_markdown,
    eigenvector_centrality,
)
from torchrl_cdc.analysis.rollout import CommunicationRollout, rollout_run
from torchrl_cdc.envs import check_vmas_task
from torchrl_cdc.envs.base import check_positive_int
from torchrl_cdc.training.checkpoint import save_json
from torchrl_cdc.training.evaluation import EVALUATION_SEED
from torchrl_cdc.training.run_loader import LoadedRun, load_run_configs

__all__ = ["analyse_communication"]


def analyse_communication(
    run_dir: str | Path,
    out_dir: str | Path | None = None,
    *,
    episodes: int = 10,
    episode: int = 0,
    n_frames: int | None = 5,
    n_agents: int | None = None,
    checkpoint: str = "best.pt",
    seed: int = EVALUATION_SEED,
    max_steps: int | None = None,
    gif: bool = True,
    fps: int = 5,
) -> dict[str, Any]:
    """Write the figures and tables of paper Section 4.4 for ``run_dir`` to ``out_dir``.

    Args:
        run_dir: a run directory of a communicating recipe (CDC, or the IPPO heat-kernel agent).
        out_dir: output folder (default ``run_dir/analysis``).
        episodes: greedy episodes to roll out (Table 3 statistics pool all of them).
        episode: the episode drawn in the frames, GIF, heatmap and circular graph.
        n_frames: PNG frames spread over the drawn episode (None or 0: every step).
        n_agents: roll out with another team size than the run was trained with.
        checkpoint, seed, max_steps: see :func:`torchrl_cdc.analysis.rollout.rollout_run`.
        gif, fps: write the animated GIF, at this frame rate.

    Returns:
        The paths written (``{name: path}``) and the degree statistics.
    """
    _plots()  # before any work: everything here is drawn
    run_dir = Path(run_dir)
    out_dir = Path(out_dir) if out_dir is not None else run_dir / "analysis"
    check_positive_int("episodes", episodes)
    if not 0 <= episode < episodes:
        raise ValueError(f"episode must be in [0, {episodes}), got {episode}")
    if n_frames is not None and n_frames < 0:
        raise ValueError(f"n_frames must be >= 0 (0: every step), got {n_frames}")
    if gif and fps <= 0:
        raise ValueError(f"fps must be positive, got {fps}")
    if out_dir.exists() and not out_dir.is_dir():
        raise ValueError(f"{out_dir} is a file, not a folder")
    if out_dir.is_dir() and any(out_dir.iterdir()) and not (out_dir / "graph.json").is_file():
        # An earlier analysis is redrawn in place (its stale frames removed); anything else
        # in the folder is the user's, and stays untouched.
        raise ValueError(
            f"{out_dir} holds files but no earlier analysis (graph.json): "
            "pick an empty or new folder"
        )
    # Before the rollout, so that a refusal costs nothing.
    algorithm, train_config, _, _ = load_run_configs(run_dir)
    check_vmas_task(train_config.scenario, "the drawings of the communication graph")
    identity = {"algorithm": algorithm, "checkpoint": checkpoint}
    identity["n_agents"] = n_agents or train_config.n_agents
    own_folder = out_dir.resolve() == (run_dir / "analysis").resolve()
    earlier = _check_same_analysis(out_dir / "graph.json", run_dir, identity, own_folder)
    rollout, loaded = rollout_run(
        run_dir,
        episodes=episodes,
        n_agents=n_agents,
        checkpoint=checkpoint,
        seed=seed,
        max_steps=max_steps,
    )
    source = _source(run_dir, loaded, seed)
    graph_json = out_dir / "graph.json"
    drawn_before = earlier.get("drawn_episode")
    # Only once the run has loaded, so that a mistyped run folder is not created; graph.json
    # at once, so that an analysis stopped midway leaves a folder it knows as its own.
    out_dir.mkdir(parents=True, exist_ok=True)
    started = {**source, "n_agents": identity["n_agents"], "drawn_episode": episode}
    save_json(graph_json, {**started, "complete": False})
    written: dict[str, Any] = {}
    written.update(_write_frames(rollout, episode, out_dir, n_frames, gif, fps, drawn_before))
    mean_heat = rollout.mean_heat_kernel(episode)
    centrality = eigenvector_centrality(mean_heat)
    written.update(_write_graph_figures(rollout, episode, out_dir, mean_heat, centrality))
    degrees = {**source, **degree_statistics(rollout)}
    written.update(_write_degree_tables(rollout, loaded, run_dir, out_dir, degrees))
    graph = _graph_summary(rollout, episode, mean_heat, centrality)
    save_json(graph_json, {**source, **graph, "complete": True})
    written["graph_json"] = str(graph_json)
    return {"written": written, "degree_centrality": degrees}


# What makes two analyses of a run the same one, redrawn: its checkpoint may have moved on (a
# resumed or extended run), the episodes and seed may change.
_ANALYSIS_IDENTITY = ("algorithm", "checkpoint", "n_agents")


def _check_same_analysis(
    graph_json: Path, run_dir: Path, identity: dict[str, Any], own_folder: bool
) -> dict[str, Any]:
    """Refuse to draw over the analysis of another run, checkpoint or team size. The run's own
    ``analysis`` folder is its own whatever it records (an extended run's copy names the run
    it was copied from); another folder must name the same run folder. Returns the earlier
    analysis's graph.json (empty if none)."""
    if not graph_json.is_file():
        return {}
    old = json.loads(graph_json.read_text())
    same_run = own_folder or Path(old.get("run", "")).resolve() == run_dir.resolve()
    if not same_run or any(old.get(key) != identity[key] for key in _ANALYSIS_IDENTITY):
        raise ValueError(
            f"{graph_json.parent} holds the analysis of {old.get('run')} "
            f"({old.get('algorithm')}, {old.get('checkpoint')}, {old.get('n_agents')} agents), "
            f"not of {run_dir} ({identity['algorithm']}, {identity['checkpoint']}, "
            f"{identity['n_agents']} agents): pick another output folder, or remove that one "
            "to redraw it"
        )
    return old


def _source(run_dir: Path, loaded: LoadedRun, seed: int) -> dict[str, Any]:
    """Which run, checkpoint and seed the figures come from."""
    return {
        "run": str(run_dir),
        "algorithm": loaded.algorithm,
        "checkpoint": loaded.checkpoint.name,
        "checkpoint_frames": loaded.checkpoint_frames,
        "trained_n_agents": loaded.train_config.n_agents,
        "seed": seed,
    }


def _plots() -> ModuleType:
    """:mod:`.plots`, imported when drawn: the rest of the analysis package works without the
    ``plot`` extra."""
    try:
        from torchrl_cdc.analysis import plots
    except ModuleNotFoundError as error:
        if error.name != "matplotlib":
            raise
        raise ModuleNotFoundError(
            "analyse_communication draws with matplotlib, which is not installed: "
            "pip install 'torchrl-cdc[plot]'",
            name="matplotlib",
        ) from error
    return plots


def _write_frames(
    rollout: CommunicationRollout,
    episode: int,
    out_dir: Path,
    n_frames: int | None,
    gif: bool,
    fps: int,
    drawn_before: int | None,
) -> dict[str, Any]:
    """Figs. 4-5: the graph on the arena at a few steps, as PNG frames, a strip and a GIF.

    ``drawn_before``: the episode an earlier analysis in ``out_dir`` drew, whose GIF goes.
    """
    plots = _plots()
    steps = plots.frame_steps(int(rollout.lengths[episode]), n_frames)
    written: dict[str, Any] = {}
    frames = plots.save_frames(rollout, episode, out_dir / "frames", steps)
    # Frames an earlier analysis drew at other steps would pass for this episode's.
    for stale in set((out_dir / "frames").glob("frame_*.png")) - set(frames):
        stale.unlink()
    written["frames"] = [str(p) for p in frames]
    written["frames_strip"] = str(
        plots.save_frame_strip(rollout, episode, out_dir / "frames_strip.png", steps)
    )
    animation = out_dir / f"episode_{episode}.gif"
    if gif:
        written["gif"] = str(plots.save_gif(rollout, episode, animation, fps=fps))
    # Likewise the earlier analysis's GIF of another episode (of this one, it was redrawn);
    # other GIFs in the folder are not this tool's.
    earlier = out_dir / f"episode_{drawn_before}.gif"
    if drawn_before is not None and not (gif and earlier == animation):
        earlier.unlink(missing_ok=True)
    return written


def _write_graph_figures(
    rollout: CommunicationRollout,
    episode: int,
    out_dir: Path,
    mean_heat: Tensor,
    centrality: Tensor,
) -> dict[str, str]:
    """Fig. 6: the episode-averaged H as a heatmap and as a circular graph."""
    label = f"{rollout.scenario} N={rollout.n_agents}, episode {episode}"
    plots = _plots()
    heatmap = plots.plot_heatmap(
        mean_heat, out_dir / "heatmap.png", leaders=rollout.leaders, title=f"mean H, {label}"
    )
    circular = plots.plot_circular_graph(
        mean_heat,
        centrality,
        out_dir / "circular_graph.png",
        leaders=rollout.leaders,
        title=f"eigenvector centrality, {label}",
    )
    return {"heatmap": str(heatmap), "circular_graph": str(circular)}


def _write_degree_tables(
    rollout: CommunicationRollout,
    loaded: LoadedRun,
    run_dir: Path,
    out_dir: Path,
    degrees: dict[str, Any],
) -> dict[str, str]:
    """Table 3: degree centrality at the first and the last step, as JSON and markdown."""
    (out_dir / "degree_centrality.json").write_text(json.dumps(degrees, indent=2) + "\n")
    table = (
        "Degree centrality (weighted degree of H^t, mean ± (std) over all agents of "
        f"{rollout.n_episodes} greedy episodes), at the first and last step; {loaded.algorithm} "
        f"run `{run_dir}` ({loaded.checkpoint.name}, {loaded.checkpoint_frames} frames).\n\n"
        + degree_table_markdown([degrees])
    )
    (out_dir / "degree_centrality.md").write_text(table)
    return {
        "degree_centrality_json": str(out_dir / "degree_centrality.json"),
        "degree_centrality_md": str(out_dir / "degree_centrality.md"),
    }


def _graph_summary(
    rollout: CommunicationRollout, episode: int, mean_heat: Tensor, centrality: Tensor
) -> dict[str, Any]:
    """graph.json: the drawn episode's averaged H, every episode's centrality and metrics."""
    every_mean = [rollout.mean_heat_kernel(e) for e in range(rollout.n_episodes)]
    return {
        "scenario": rollout.scenario,
        "n_agents": rollout.n_agents,
        "episodes": rollout.n_episodes,
        "drawn_episode": episode,
        "leaders": list(rollout.leaders),
        "episode_lengths": rollout.lengths.tolist(),
        "mean_heat_kernel": mean_heat.tolist(),
        "eigenvector_centrality": centrality.tolist(),
        "eigenvector_centrality_per_episode": [
            eigenvector_centrality(h).tolist() for h in every_mean
        ],
        "metrics_per_episode": {k: v.tolist() for k, v in rollout.metrics.items()},
    }

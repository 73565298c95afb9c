"""Figures of the learned communication graph (paper Section 4.4, Figs. 4-6).

* :func:`draw_arena` / :func:`save_frames` / :func:`save_gif`: the graph ``G^t_H`` drawn on the
  2-D arena at step ``t`` (Figs. 4-5): black landmarks, blue agents, red leaders, each agent's
  trajectory so far, and a line between every pair with width proportional to ``H^t_uv``.
* :func:`plot_heatmap`: the episode-averaged ``H = (sum_t H^t) / T`` as a heatmap (Fig. 6,
  right; red is higher).
* :func:`plot_circular_graph`: the same averaged graph on a circular layout, node area growing
  linearly with eigenvector centrality (Fig. 6, left).

Everything renders with matplotlib's Agg canvas (no display, no pyplot state).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib
import numpy as np
from matplotlib.animation import PillowWriter
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from torch import Tensor

from torchrl_cdc.analysis.rollout import CommunicationRollout

__all__ = [
    "draw_arena",
    "frame_steps",
    "plot_circular_graph",
    "plot_heatmap",
    "save_frames",
    "save_gif",
    "save_frame_strip",
]

AGENT_COLOUR = "tab:blue"
LEADER_COLOUR = "tab:red"
LANDMARK_COLOUR = "black"
EDGE_COLOUR = "tab:gray"
MAX_EDGE_WIDTH = 6.0
# Edges thinner than this fraction of the strongest one are left out to keep frames readable.
MIN_RELATIVE_WEIGHT = 0.02


def _new_figure(width: float, height: float) -> Figure:
    figure = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(figure)
    return figure


def _numpy(value: Tensor | np.ndarray) -> np.ndarray:
    return value.detach().cpu().double().numpy() if isinstance(value, Tensor) else np.asarray(value)


def _node_colours(n_agents: int, leaders: Sequence[int]) -> list[str]:
    return [LEADER_COLOUR if i in leaders else AGENT_COLOUR for i in range(n_agents)]


def _edge_segments(
    points: np.ndarray, weights: np.ndarray, scale: float
) -> tuple[list[np.ndarray], list[float]]:
    """Line segments and widths for the pairs ``u < v`` with a visible weight."""
    segments, widths = [], []
    n = points.shape[0]
    for u in range(n):
        for v in range(u + 1, n):
            relative = 0.5 * (weights[u, v] + weights[v, u]) / scale if scale > 0 else 0.0
            if relative >= MIN_RELATIVE_WEIGHT:
                segments.append(np.stack([points[u], points[v]]))
                widths.append(MAX_EDGE_WIDTH * relative)
    return segments, widths


def max_off_diagonal(weights: Tensor | np.ndarray) -> float:
    """The largest ``H_uv`` with ``u != v`` (over all leading dimensions)."""
    values = _numpy(weights)
    n = values.shape[-1]
    mask = ~np.eye(n, dtype=bool)
    return float(values[..., mask].max()) if n > 1 else 0.0


def arena_limits(rollout: CommunicationRollout, episode: int) -> tuple[float, float, float, float]:
    """Axis limits covering ``[-1, 1]^2`` and everything that moved during the episode."""
    steps = int(rollout.lengths[episode]) + 1
    points = np.concatenate(
        [
            _numpy(rollout.positions[episode, :steps]).reshape(-1, 2),
            _numpy(rollout.landmarks[episode, :steps]).reshape(-1, 2),
            np.array([[-1.0, -1.0], [1.0, 1.0]]),
        ]
    )
    low, high = points.min(0) - 0.1, points.max(0) + 0.1
    return float(low[0]), float(high[0]), float(low[1]), float(high[1])


def draw_arena(
    ax: Axes,
    positions: Tensor | np.ndarray,
    landmarks: Tensor | np.ndarray,
    weights: Tensor | np.ndarray | None,
    *,
    leaders: Sequence[int] = (),
    trail: Tensor | np.ndarray | None = None,
    weight_scale: float | None = None,
    limits: tuple[float, float, float, float] | None = None,
    title: str | None = None,
) -> None:
    """Draw one communication graph ``G^t_H`` on the arena (paper Figs. 4-5).

    Args:
        positions: agent positions (N, 2) where ``weights`` was computed.
        landmarks: landmark positions (L, 2).
        weights: ``H^t`` (N, N); line widths are ``H^t_uv / weight_scale`` times
            :data:`MAX_EDGE_WIDTH`. None draws the arena without a graph.
        leaders: agent indices drawn in red.
        trail: past positions (t, N, 2), drawn as faded trajectories.
        weight_scale: the weight drawn at full width (default: this graph's largest ``H_uv``);
            pass the episode's maximum so widths compare across frames.
        limits: ``(xmin, xmax, ymin, ymax)``.
    """
    points, marks = _numpy(positions), _numpy(landmarks)
    n_agents = points.shape[0]
    colours = _node_colours(n_agents, leaders)
    if trail is not None:
        path = _numpy(trail)
        for i in range(n_agents):
            ax.plot(path[:, i, 0], path[:, i, 1], color=colours[i], alpha=0.25, linewidth=1.0)
    segments: list[np.ndarray] = []
    if weights is not None:
        heat = _numpy(weights)
        scale = max_off_diagonal(heat) if weight_scale is None else weight_scale
        segments, widths = _edge_segments(points, heat, scale)
    if segments:
        ax.add_collection(
            LineCollection(segments, linewidths=widths, colors=EDGE_COLOUR, alpha=0.7, zorder=1)
        )
    ax.scatter(marks[:, 0], marks[:, 1], s=60, c=LANDMARK_COLOUR, zorder=2)
    ax.scatter(points[:, 0], points[:, 1], s=120, c=colours, edgecolors="white", zorder=3)
    for i, (x, y) in enumerate(points):
        ax.annotate(str(i), (x, y), ha="center", va="center", fontsize=7, color="white", zorder=4)
    if limits is not None:
        ax.set_xlim(limits[0], limits[1])
        ax.set_ylim(limits[2], limits[3])
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    if title:
        ax.set_title(title, fontsize=9)


def _legend(ax: Axes, leaders: Sequence[int], graph: bool = True) -> None:
    handles = [
        Line2D([], [], marker="o", linestyle="", color=AGENT_COLOUR, label="agent"),
        Line2D([], [], marker="o", linestyle="", color=LANDMARK_COLOUR, label="landmark"),
    ]
    if graph:
        handles.append(Line2D([], [], color=EDGE_COLOUR, linewidth=3, label="H_uv"))
    if leaders:
        handles.insert(
            1, Line2D([], [], marker="o", linestyle="", color=LEADER_COLOUR, label="leader")
        )
    ax.legend(handles=handles, loc="upper right", fontsize=7, framealpha=0.6)


def frame_steps(length: int, count: int | None) -> list[int]:
    """``count`` steps spread evenly over ``0 .. length - 1`` (first and last included); all
    steps when ``count`` is None or 0."""
    if length < 1:
        raise ValueError(f"length must be positive, got {length}")
    if not count or count >= length:
        return list(range(length))
    return sorted({round(i * (length - 1) / max(count - 1, 1)) for i in range(count)})


def _draw_step(
    ax: Axes, rollout: CommunicationRollout, episode: int, step: int, scale: float
) -> None:
    heat = rollout.heat_kernel
    draw_arena(
        ax,
        rollout.positions[episode, step],
        rollout.landmarks[episode, step],
        None if heat is None else heat[episode, step],
        leaders=rollout.leaders,
        trail=rollout.positions[episode, : step + 1],
        weight_scale=scale,
        limits=arena_limits(rollout, episode),
        title=f"t = {step + 1}",
    )


def _weight_scale(rollout: CommunicationRollout, episode: int) -> float:
    """The episode's largest message weight, which the edge widths are scaled by (0 for a
    rollout recorded without the graph: the agents are drawn alone)."""
    if rollout.heat_kernel is None:
        return 0.0
    return max_off_diagonal(rollout.episode_heat_kernel(episode))


def save_frames(
    rollout: CommunicationRollout,
    episode: int,
    out_dir: str | Path,
    steps: Sequence[int],
    *,
    dpi: int = 100,
) -> list[Path]:
    """One PNG per step in ``steps`` (``frame_<t>.png``, ``t`` counted from 1)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    scale = _weight_scale(rollout, episode)
    paths = []
    for step in steps:
        figure = _new_figure(4.0, 4.0)
        ax = figure.add_subplot()
        _draw_step(ax, rollout, episode, step, scale)
        _legend(ax, rollout.leaders, rollout.heat_kernel is not None)
        path = out_dir / f"frame_{step + 1:03d}.png"
        figure.savefig(path, dpi=dpi)
        paths.append(path)
    return paths


def save_frame_strip(
    rollout: CommunicationRollout,
    episode: int,
    path: str | Path,
    steps: Sequence[int],
    *,
    dpi: int = 100,
) -> Path:
    """The frames of ``steps`` side by side, as one row of paper Figs. 4-5."""
    scale = _weight_scale(rollout, episode)
    figure = _new_figure(2.6 * len(steps), 3.0)
    for column, step in enumerate(steps):
        _draw_step(figure.add_subplot(1, len(steps), column + 1), rollout, episode, step, scale)
    figure.savefig(path, dpi=dpi, bbox_inches="tight")
    return Path(path)


def save_gif(
    rollout: CommunicationRollout,
    episode: int,
    path: str | Path,
    *,
    fps: int = 5,
    dpi: int = 80,
) -> Path:
    """An animated GIF of the episode's communication graph, one frame per step (the agents
    alone for a rollout recorded without the graph)."""
    graph = rollout.heat_kernel is not None
    scale = _weight_scale(rollout, episode)
    figure = _new_figure(4.0, 4.0)
    ax = figure.add_subplot()
    writer = PillowWriter(fps=fps)
    with writer.saving(figure, str(path), dpi):
        for step in range(int(rollout.lengths[episode])):
            ax.clear()
            _draw_step(ax, rollout, episode, step, scale)
            _legend(ax, rollout.leaders, graph)
            writer.grab_frame()
    return Path(path)


def plot_heatmap(
    weights: Tensor | np.ndarray,
    path: str | Path,
    *,
    leaders: Sequence[int] = (),
    title: str = "episode-averaged H",
    show_diagonal: bool = False,
    dpi: int = 100,
) -> Path:
    """Heatmap of an (N, N) weight matrix (paper Fig. 6, right).

    The diagonal (an agent's own heat, much larger than any exchange) is greyed out unless
    ``show_diagonal``, so the colour scale resolves the pairwise values.
    """
    heat = _numpy(weights).copy()
    n = heat.shape[0]
    if not show_diagonal:
        heat[np.eye(n, dtype=bool)] = np.nan
    figure = _new_figure(4.6, 4.0)
    ax = figure.add_subplot()
    cmap = matplotlib.colormaps["Reds"].with_extremes(bad="lightgrey")
    image = ax.imshow(np.ma.masked_invalid(heat), cmap=cmap, vmin=0.0)
    figure.colorbar(image, ax=ax, fraction=0.046, pad=0.04)
    if n <= 12:
        finite = heat[np.isfinite(heat)]
        threshold = 0.6 * finite.max() if finite.size else 0.0
        for u in range(n):
            for v in range(n):
                if np.isfinite(heat[u, v]):
                    colour = "white" if heat[u, v] > threshold else "black"
                    ax.text(
                        v,
                        u,
                        f"{heat[u, v]:.2f}",
                        ha="center",
                        va="center",
                        fontsize=7,
                        color=colour,
                    )
    ax.set_xticks(range(n))
    ax.set_yticks(range(n))
    for labels in (ax.get_xticklabels(), ax.get_yticklabels()):
        for i, label in enumerate(labels):
            label.set_color(LEADER_COLOUR if i in leaders else "black")
    ax.set_xlabel("agent v")
    ax.set_ylabel("agent u")
    ax.set_title(title, fontsize=9)
    figure.savefig(path, dpi=dpi)
    return Path(path)


def plot_circular_graph(
    weights: Tensor | np.ndarray,
    centrality: Tensor | np.ndarray,
    path: str | Path,
    *,
    leaders: Sequence[int] = (),
    title: str = "episode-averaged graph",
    dpi: int = 100,
) -> Path:
    """The graph of ``weights`` on a circle, node area growing linearly with ``centrality``
    (Fig. 6)."""
    heat, sizes = _numpy(weights), _numpy(centrality)
    n = heat.shape[0]
    angles = np.pi / 2 - 2 * np.pi * np.arange(n) / n
    points = np.stack([np.cos(angles), np.sin(angles)], axis=-1)
    figure = _new_figure(4.0, 4.0)
    ax = figure.add_subplot()
    segments, widths = _edge_segments(points, heat, max_off_diagonal(heat))
    if segments:
        ax.add_collection(
            LineCollection(segments, linewidths=widths, colors=EDGE_COLOUR, alpha=0.7, zorder=1)
        )
    peak = sizes.max() if sizes.size and sizes.max() > 0 else 1.0
    areas = 100.0 + 1400.0 * sizes / peak
    ax.scatter(
        points[:, 0],
        points[:, 1],
        s=areas,
        c=_node_colours(n, leaders),
        edgecolors="white",
        zorder=2,
    )
    for i, (x, y) in enumerate(points):
        ax.annotate(str(i), (x, y), ha="center", va="center", fontsize=9, color="white", zorder=3)
        ax.annotate(
            f"{sizes[i]:.2f}", (1.28 * x, 1.28 * y), ha="center", va="center", fontsize=7, zorder=3
        )
    ax.set_xlim(-1.5, 1.5)
    ax.set_ylim(-1.5, 1.5)
    ax.set_aspect("equal")
    ax.axis("off")
    ax.set_title(title, fontsize=9)
    figure.savefig(path, dpi=dpi)
    return Path(path)

"""``learning_curve.png``: training return and evaluation metrics against frames."""

from __future__ import annotations

from pathlib import Path

from torchrl_cdc.training.loggers import read_curves


def plot_learning_curve(curves_csv: Path, out_png: Path, title: str = "") -> Path | None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    rows = read_curves(curves_csv)

    def series(phase: str, column: str) -> tuple[list[float], list[float]]:
        points = [
            (float(row["frames"]), float(row[column]))
            for row in rows
            if row.get("phase") == phase and row.get(column) not in (None, "")
        ]
        return [p[0] for p in points], [p[1] for p in points]

    extra = next(
        (
            c
            for c in ("eval/success", "eval/targets_caught", "eval/occupied_landmarks")
            if any(r.get(c) for r in rows)
        ),
        None,
    )
    fig, axes = plt.subplots(1, 2 if extra else 1, figsize=(11 if extra else 6, 4), squeeze=False)
    reward_axis = axes[0, 0]
    reward_axis.plot(
        *series("train", "train/episode_return"), label="training (with exploration)", alpha=0.6
    )
    reward_axis.plot(*series("eval", "eval/reward"), marker="o", label="evaluation (greedy)")
    reward_axis.set_xlabel("frames")
    reward_axis.set_ylabel("episode return")
    reward_axis.legend()
    reward_axis.grid(alpha=0.3)
    if extra:
        metric_axis = axes[0, 1]
        metric_axis.plot(*series("eval", extra), marker="o", color="C2")
        metric_axis.set_xlabel("frames")
        metric_axis.set_ylabel(extra.split("/", 1)[1])
        metric_axis.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return out_png

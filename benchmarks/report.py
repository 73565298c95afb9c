"""Turn ``benchmarks/results/runs.jsonl`` into ``benchmarks/results/README.md``.

Tables are laid out like the paper's Table 1: one block per task and team size, one row per
algorithm, each metric as mean ± std over seeds (of each run's 100-episode final evaluation),
the paper's numbers above it and, under it, one ``compare.py`` command per row that reproduces
the row (all its seeds) with the commits its runs were trained at. Learning curves (evaluation
reward against frames, mean over seeds) go to ``benchmarks/results/curves_<task>_N<n>.png``.
Each run's own command and code version stay in ``runs.jsonl``. With ``TORCHRL_CDC_RESULTS``
set (see ``compare.py``), it reads the records in that folder and writes the pages there.

About those code versions: runs finished before commit 78bc004 count a ``runs.jsonl`` that
other runs had just appended to as uncommitted changes, so for them that flag says little.
Runs finished before commit 9d10217 name as their finishing commit the checkout's HEAD when they
ended, which can be later than the code they ran (results were committed while runs trained);
the starting commit (the run's ``config.json``) is the code a fresh run loaded.

    python benchmarks/report.py
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import statistics
import sys
from collections import defaultdict
from pathlib import Path

from common import RECORDS, RESULTS, DamagedRecords, eval_curve, read_records

from torchrl_cdc.envs import METRICS, PRIMARY_METRIC
from torchrl_cdc.training.checkpoint import save_text

PAPER_CDC = {
    ("navigation", 3): "reward −39.16 ± 4.77, collisions 0.56 ± 0.19, distance 0.4 ± 1.66",
    ("formation", 4): "reward −4.22 ± 1.46, time 11.82 ± 5.49, success 0.99 ± 0.12",
    ("line", 4): "reward −5.97 ± 1.73, time 10.42 ± 5.58, success 0.98 ± 0.13",
    ("formation", 10): "reward −7.51 ± 1.06, time 15.21 ± 9.23, success 0.99 ± 0.1",
    ("line", 10): "reward −7.96 ± 1.19, time 15.06 ± 12.02, success 0.91 ± 0.29",
    ("pack", 4): "reward 369.5 ± 463.92, distance 1.09 ± 0.1, targets caught 0.96 ± 0.93 "
    "(on the paper's own scale, not comparable with ours)",
    ("pack", 8): "reward 58.03 ± 279.05, distance 1.12 ± 0.14, targets caught 0.35 ± 0.56",
    ("navigation", 10): "reward −102.68 ± 10.1, collisions 9.03 ± 9.36, distance 3.06 ± 0.4",
}
PAPER_MADDPG = {
    ("navigation", 3): "reward −45.23 ± 6.59",
    ("formation", 4): "reward −19.86 ± 6.04, success 0",
    ("line", 4): "reward −18.75 ± 2.32, success 0.08 ± 0.27",
    ("pack", 4): "targets caught 0.2 ± 0.13",
    ("navigation", 10): "reward −112.17 ± 13.23",
    ("formation", 10): "reward −20.65 ± 7.11, success 0",
    ("line", 10): "reward −12.69 ± 2.11, success 0.04 ± 0.21",
    ("pack", 8): "targets caught 0.0 ± 0.05",
}
BASELINES = ("maddpg", "ippo-norm-adv")  # IPPO with normalised advantages (issue 21)
# The paper's ablations (its Fig. 7 and the delta sweep of its Table 5) on Formation, N = 4.
ABLATIONS = (
    "cdc-softmax",
    "cdc-mean",
    "cdc-knn",
    "cdc-mlp-critic",
    "cdc-delta0.01",
    "cdc-delta0.025",
    "cdc-delta0.075",
    "cdc-delta0.1",
)
SUCCESS_TARGETS = {
    ("formation", 4): 0.95,
    ("line", 4): 0.95,
    ("formation", 10): 0.9,
    ("line", 10): 0.9,
}
PROTOCOL_SEEDS = 3


def mean_std(values: list[float]) -> str:
    if not values:
        return "–"
    mean = statistics.fmean(values)
    if len(values) == 1:  # one seed has no spread to report
        return f"{mean:.2f}"
    return f"{mean:.2f} ± {statistics.pstdev(values):.2f}"


def reproduce_command(record: dict) -> str:
    if "reproduce" in record:
        return record["reproduce"]
    # Records written before compare.py stored its own command; they all used its defaults.
    return (
        f"python benchmarks/compare.py --algorithms {record['variant']} --scenarios "
        f"{record['scenario']} --n-agents {record['n_agents']} --seeds {record['seed']}"
    )


def provenance(record: dict) -> str:
    """The commit a run finished at, and the one it started at when a resume changed it."""
    finished = record["code_version"]
    text = f"commit {finished['commit'][:10]}"
    config_path = RESULTS / "runs" / record["run"] / "config.json"
    if config_path.is_file():
        started = json.loads(config_path.read_text()).get("code_version", {})
        if started.get("commit") and started["commit"] != finished["commit"]:
            text = f"started at commit {started['commit'][:10]}, finished at {text}"
    if finished.get("dirty"):
        text += " with uncommitted changes"
    return text


def row_label(record: dict) -> str:
    if record.get("protocol_budget", True):
        return record["variant"]
    return f"{record['variant']} ({record['frames']:,} frames)"


def metric_values(runs: list[dict], metric: str) -> list[float]:
    return [run["metrics"][metric]["mean"] for run in runs if metric in run["metrics"]]


def mean_of(runs: list[dict], metric: str) -> float:
    return statistics.fmean(metric_values(runs, metric))


def protocol_runs(records: list[dict]) -> dict[tuple[str, int, str], list[dict]]:
    """Runs at the protocol's budget, by (task, team size, variant)."""
    runs: dict[tuple[str, int, str], list[dict]] = defaultdict(list)
    for record in records:
        if record.get("protocol_budget", True):
            runs[(record["scenario"], record["n_agents"], record["variant"])].append(record)
    return runs


def describe(runs: list[dict], metric: str) -> str:
    seeds = len(runs)
    note = "" if seeds >= PROTOCOL_SEEDS else f" ({seeds} of {PROTOCOL_SEEDS} seeds)"
    return f"{mean_std(metric_values(runs, metric))}{note}"


# Issue 19: success at the paper's budget, every seed, and the heat kernel against the mean.
PAPER_BUDGET_TARGETS = {("formation", 4): (0.9, 0.7), ("line", 4): (0.9, 0.7)}
# The success level whose first greedy evaluation measures how fast a weighting learns.
SUCCESS_LEVEL = 0.9


# Success shares are stored in float32: 90 of 100 reads 0.89999998.
FLOAT32_TOLERANCE = 1e-6


def reaches(share: float, level: float) -> bool:
    """``share >= level`` for a success share stored in float32."""
    return share >= level - FLOAT32_TOLERANCE


HEAT_KERNEL_RIVALS = {
    ("formation", 4): ("cdc-mean", "cdc-softmax", "cdc-knn", "cdc-mlp-critic"),
    ("line", 4): ("cdc-mean",),
}
# CDC on other schedules at the paper's budget, judged against the same targets: the paper's
# (the default before four updates of 512) and two updates of 1024 per 100 frames.
OTHER_SCHEDULES = ("cdc-paper-schedule", "cdc-2-updates-per-100-frames")
# Issue 21: with 10 agents a global average can no longer see everyone usefully.
SCALABLE_RIVALS = {("formation", 10): ("cdc-mean", "cdc-softmax")}
# Issue 21's grid: every scalable size with CDC and the baselines, and the rivals above.
SCALABLE_GRID = {
    (task, n_agents): ("cdc", *BASELINES, *SCALABLE_RIVALS.get((task, n_agents), ()))
    for task, n_agents in (("navigation", 10), ("formation", 10), ("line", 10), ("pack", 8))
}


def runs_of(runs: dict, task: str, n_agents: int, variant: str) -> list[dict]:
    """One variant's protocol-budget runs of a task and size, in seed order."""
    return sorted(runs.get((task, n_agents, variant), []), key=lambda record: record["seed"])


def on_shared_seeds(first: list[dict], second: list[dict]) -> tuple[list, list, set[int]]:
    """Both groups of runs cut to the seeds both have, and those seeds."""
    seeds = {run["seed"] for run in first} & {run["seed"] for run in second}
    return (
        [run for run in first if run["seed"] in seeds],
        [run for run in second if run["seed"] in seeds],
        seeds,
    )


def paper_budget_lines(records: list[dict]) -> list[str]:
    """Issue 19's targets from the protocol-budget records (provisional below 3 seeds)."""
    runs = protocol_runs(records)
    lines = ["## Reproduction targets (the paper's 2.5M frames, 3 seeds)", ""]
    for (task, n_agents), (mean_target, seed_floor) in PAPER_BUDGET_TARGETS.items():
        cdc = runs_of(runs, task, n_agents, "cdc")
        if not cdc:
            lines.append(f"- {task}, N = {n_agents}: no CDC run yet.")
            continue
        lines.append(
            f"- {task}, N = {n_agents}, success ≥ {mean_target} on average and ≥ {seed_floor} "
            f"on every seed: {success_verdict(cdc, mean_target, seed_floor)}."
        )
        lines += rival_lines(cdc, runs, task, n_agents, HEAT_KERNEL_RIVALS[(task, n_agents)])
        for schedule in OTHER_SCHEDULES:
            tried = runs_of(runs, task, n_agents, schedule)
            if tried:
                lines.append(
                    f"  - with `{schedule}` (another schedule, not the default): "
                    f"{success_verdict(tried, mean_target, seed_floor)}."
                )
    return lines + [""]


def success_verdict(runs: list[dict], mean_target: float, seed_floor: float) -> str:
    """Whether the runs' success meets the mean and per-seed targets, with the numbers."""
    values = metric_values(runs, "success")
    holds = reaches(statistics.fmean(values), mean_target) and reaches(min(values), seed_floor)
    word = "holds" if holds else "does not hold"
    if len(runs) < PROTOCOL_SEEDS:
        word += " (provisional)"
    each = ", ".join(f"{v:.2f}" for v in values)
    return f"{word}; {describe(runs, 'success')} (seeds: {each})"


def rival_lines(
    cdc: list[dict], runs: dict, task: str, n_agents: int, rivals: tuple[str, ...]
) -> list[str]:
    """The heat kernel (``cdc``) against each rival weighting on the seeds both have run."""
    lines, not_run = [], []
    for rival in rivals:
        mine, theirs, seeds = on_shared_seeds(cdc, runs.get((task, n_agents, rival), []))
        if not seeds:
            not_run.append(rival)
            continue
        leads, success_word = ahead(
            metric_values(mine, "success"), metric_values(theirs, "success")
        )
        word = verdict(leads, len(seeds) >= PROTOCOL_SEEDS)
        if not leads:
            word += f", {success_word}"
        # The verdict is the (success); the seeds and the reward beside it show when
        # one seed decides it or the reward disagrees.
        mine, theirs = (sorted(group, key=lambda run: run["seed"]) for group in (mine, theirs))
        rival_by_seed = {run["seed"]: run for run in theirs}
        seed_wins = sum(
            ours["metrics"]["success"]["mean"]
            > rival_by_seed[ours["seed"]]["metrics"]["success"]["mean"] + FLOAT32_TOLERANCE
            for ours in mine
        )
        reward_word = compare_means(metric_values(mine, "reward"), metric_values(theirs, "reward"))
        lines.append(
            f"  - heat kernel ahead of {rival} (success, seeds {sorted(seeds)}): {word}; "
            f"cdc {mean_std(metric_values(mine, 'success'))}, "
            f"{rival} {mean_std(metric_values(theirs, 'success'))}; ahead on "
            f"{seed_wins} of {len(seeds)} seeds; on reward {reward_word} "
            f"(cdc {mean_std(metric_values(mine, 'reward'))}, "
            f"{rival} {mean_std(metric_values(theirs, 'reward'))}); greedy success first "
            f"≥ {SUCCESS_LEVEL} at cdc {', '.join(map(frames_to_success, mine))}, "
            f"{rival} {', '.join(map(frames_to_success, theirs))}."
        )
    if not_run:
        lines.append(f"  - heat kernel ahead of {', '.join(not_run)}: no run yet.")
    return lines


def grid_lines(runs: dict) -> list[str]:
    """Whether issue 21's grid is complete: the cells short of their seeds, and the runs
    trained from a checkout whose code differed from its commit."""
    missing, uncommitted = [], []
    for (task, n_agents), variants in SCALABLE_GRID.items():
        for variant in variants:
            cell = runs_of(runs, task, n_agents, variant)
            if len(cell) < PROTOCOL_SEEDS:
                seeds = f"{len(cell)} of {PROTOCOL_SEEDS}"
                missing.append(f"{variant} at {task} N = {n_agents} ({seeds})")
            uncommitted += [run["run"] for run in cell if run["code_version"].get("dirty")]
    cells = sum(map(len, SCALABLE_GRID.values()))
    return [
        f"- The grid ({cells} cells, {PROTOCOL_SEEDS} seeds each): "
        + (f"short of seeds: {'; '.join(missing)}." if missing else "complete.")
        + " Runs from a checkout with uncommitted code changes: "
        + (f"{', '.join(uncommitted)}." if uncommitted else "none.")
    ]


def scalable_lines(records: list[dict]) -> list[str]:
    """Issue 21's heat-kernel target at the scalable sizes (success and baselines: below)."""
    runs = protocol_runs(records)
    lines = [
        "## Scalable-size targets (the paper's budgets: 1.5M frames, Navigation 750k; 3 seeds)",
        "",
        *grid_lines(runs),
    ]
    for (task, n_agents), rivals in SCALABLE_RIVALS.items():
        cdc = runs_of(runs, task, n_agents, "cdc")
        if not cdc:
            lines.append(f"- {task}, N = {n_agents}: no CDC run yet.")
            continue
        lines.append(f"- {task}, N = {n_agents}: CDC success {describe(cdc, 'success')}.")
        lines += rival_lines(cdc, runs, task, n_agents, rivals)
    return lines + [""]


def compare_means(mine: list[float], theirs: list[float]) -> str:
    """ "ahead", "behind", or "level" when the gap of the means is within one standard error of
    their difference over seeds (so a 0.02 gap between seeds spread by 0.3 is not a lead); with
    one seed a side there is no spread to judge the gap by, and the words say so."""
    gap = statistics.fmean(mine) - statistics.fmean(theirs)
    if len(mine) == len(theirs) == 1:
        word = "level" if gap == 0 else "ahead" if gap > 0 else "behind"
        return f"{word} (one seed, no spread to judge it by)"
    variance = sum(statistics.variance(v) / len(v) for v in (mine, theirs) if len(v) > 1)
    if abs(gap) <= max(math.sqrt(variance), FLOAT32_TOLERANCE):
        return "level within one standard error" if variance else "level"
    return "ahead" if gap > 0 else "behind"


def ahead(mine: list[float], theirs: list[float]) -> tuple[bool, str]:
    """Whether ``mine`` leads ``theirs`` by more than one standard error (:func:`compare_means`),
    and the words for it: every "ahead" target is judged by this one rule."""
    word = compare_means(mine, theirs)
    return word.startswith("ahead"), word


def verdict(holds: bool, complete: bool) -> str:
    word = "holds" if holds else "does not hold"
    return word if complete else f"{word} (provisional)"


def target_lines(records: list[dict]) -> list[str]:
    """Issue #7's targets, judged from the protocol-budget records alone.

    A verdict over fewer than the protocol's seeds is marked provisional.
    """
    runs = protocol_runs(records)
    lines = ["## Earlier targets (every task and size, at its protocol budget)", ""]
    lines += success_target_lines(runs)
    lines += baseline_target_lines(runs)
    lines += ablation_target_lines(runs)
    return lines + [""]


def success_target_lines(runs: dict[tuple[str, int, str], list[dict]]) -> list[str]:
    lines = ["- CDC success rate ≥ 0.95 with N = 4 and ≥ 0.9 with N = 10:"]
    for (task, n_agents), threshold in sorted(SUCCESS_TARGETS.items()):
        cdc = runs.get((task, n_agents, "cdc"), [])
        if not cdc:
            lines.append(f"  - {task}, N = {n_agents}: no CDC run yet.")
            continue
        mean = mean_of(cdc, "success")
        complete = len(cdc) >= PROTOCOL_SEEDS
        lines.append(
            f"  - {task}, N = {n_agents}: {verdict(reaches(mean, threshold), complete)}; "
            f"success {describe(cdc, 'success')} against {threshold}."
        )
    return lines


def baseline_target_lines(runs: dict[tuple[str, int, str], list[dict]]) -> list[str]:
    lines = ["- CDC ahead of MADDPG and IPPO on each task's primary metric:"]
    for task, n_agents in sorted({(t, n) for t, n, _ in runs}):
        metric = PRIMARY_METRIC[task]
        cdc = runs.get((task, n_agents, "cdc"), [])
        missing = [name for name in ("cdc", *BASELINES) if not runs.get((task, n_agents, name))]
        if missing:
            lines.append(
                f"  - {task}, N = {n_agents}: cannot be judged, no {', '.join(missing)} run."
            )
            continue
        others = {name: runs[(task, n_agents, name)] for name in BASELINES}
        mine = metric_values(cdc, metric)
        holds = all(ahead(mine, metric_values(r, metric))[0] for r in others.values())
        complete = all(len(r) >= PROTOCOL_SEEDS for r in [cdc, *others.values()])
        against = "; ".join(f"{name} {describe(r, metric)}" for name, r in others.items())
        secondary = ""
        if metric != "reward":
            rewards = ", ".join(
                f"{name} {mean_std(metric_values(r, 'reward'))}"
                for name, r in {"cdc": cdc, **others}.items()
            )
            secondary = f" Reward: {rewards}."
        lines.append(
            f"  - {task}, N = {n_agents} ({metric}): {verdict(holds, complete)}; "
            f"cdc {describe(cdc, metric)}; {against}.{secondary}"
        )
    return lines


def ablation_target_lines(runs: dict[tuple[str, int, str], list[dict]]) -> list[str]:
    lines = [
        "- The heat kernel ahead of every ablation on Formation, N = 4 (success, on the seeds "
        "both have run):"
    ]
    not_run = []
    for name in ABLATIONS:
        cdc, ablation, seeds = on_shared_seeds(
            runs.get(("formation", 4, "cdc"), []), runs.get(("formation", 4, name), [])
        )
        if not seeds:
            not_run.append(name)
            continue
        holds, word = ahead(metric_values(cdc, "success"), metric_values(ablation, "success"))
        complete = len(cdc) >= PROTOCOL_SEEDS and len(ablation) >= PROTOCOL_SEEDS
        lines.append(
            f"  - {name}, seeds {sorted(seeds)}: {verdict(holds, complete)}"
            f"{'' if holds else ', ' + word}; "
            f"cdc {mean_std(metric_values(cdc, 'success'))} "
            f"(reward {mean_std(metric_values(cdc, 'reward'))}), "
            f"{name} {mean_std(metric_values(ablation, 'success'))} "
            f"(reward {mean_std(metric_values(ablation, 'reward'))})."
        )
    if not_run:
        lines.append(f"  - no run yet: {', '.join(not_run)}.")
    return lines


MAIN_VARIANTS = ("cdc", *BASELINES)


def run_eval_curve(run: dict, column: str = "eval/reward") -> dict[int, float]:
    """A recorded run's evaluations (:func:`common.eval_curve`); ``{}`` without its curves."""
    curves = RESULTS / "runs" / run["run"] / "curves.csv"
    return eval_curve(curves, column) if curves.exists() else {}


def frames_to_success(run: dict, level: float = SUCCESS_LEVEL) -> str:
    """The first greedy evaluation's frame count at which the run's success reached ``level``
    (``"never"``; ``"no curve"`` without one on record): how fast it learns, where the final
    success of two weightings can tie."""
    curve = run_eval_curve(run, "eval/success")
    if not curve:
        return "no curve"
    reached = [frames for frames, value in curve.items() if reaches(value, level)]
    return f"{min(reached) / 1e6:g}M" if reached else "never"


def _draw_band(axis, label: str, runs: list[dict], colour) -> bool:
    per_frame: dict[int, list[float]] = defaultdict(list)
    for run in runs:
        for frames, reward in run_eval_curve(run).items():
            per_frame[frames].append(reward)
    # Only the frames every seed reached, so the mean is over the same seeds throughout.
    frames = sorted(f for f, values in per_frame.items() if len(values) == len(runs))
    if not frames:
        return False
    mean = [statistics.fmean(per_frame[f]) for f in frames]
    axis.plot(frames, mean, color=colour, label=f"{label} ({len(runs)} seeds)")
    if len(runs) > 1:
        low = [min(per_frame[f]) for f in frames]
        high = [max(per_frame[f]) for f in frames]
        axis.fill_between(frames, low, high, color=colour, alpha=0.2, linewidth=0)
    return True


def plot_curves(task: str, n_agents: int, by_variant: dict[str, list[dict]]) -> str | None:
    """Evaluation reward against frames: the algorithms on the left, CDC's ablations on the
    right; each line the mean over seeds, its band the seeds' min to max."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    main = {v: by_variant[v] for v in MAIN_VARIANTS if v in by_variant}
    ablations = {v: r for v, r in sorted(by_variant.items()) if v not in MAIN_VARIANTS}
    panels = [("algorithms", main)] + ([("ablations of CDC", ablations)] if ablations else [])
    fig, axes = plt.subplots(1, len(panels), figsize=(6.0 * len(panels), 4.2), squeeze=False)
    colours = plt.get_cmap("tab10").colors
    plotted = False
    for axis, (title, variants) in zip(axes[0], panels, strict=True):
        if title.startswith("ablations") and "cdc" in by_variant:
            plotted |= _draw_band(axis, "cdc", by_variant["cdc"], "black")
        for index, (variant, runs) in enumerate(variants.items()):
            plotted |= _draw_band(axis, variant, runs, colours[index % len(colours)])
        axis.set_xlabel("frames")
        axis.set_ylabel("greedy evaluation reward")
        axis.set_title(f"{task}, N = {n_agents}: {title}")
        axis.grid(alpha=0.3)
        if axis.get_legend_handles_labels()[0]:
            axis.legend(fontsize=7, loc="lower right")
    if not plotted:
        plt.close(fig)
        return None
    fig.tight_layout()
    name = f"curves_{task}_N{n_agents}.png"
    fig.savefig(RESULTS / name, dpi=110)
    plt.close(fig)
    return name


INTRODUCTION = [
    "# Benchmark results",
    "",
    "Generated by `python benchmarks/report.py` from `runs.jsonl` (`benchmarks/compare.py` writes",
    "one record per run: its command, commits and metrics). Each cell is mean ± std over seeds of",
    "the final 100-episode greedy evaluation of each run's best checkpoint (by evaluation reward);",
    "one seed shows its mean only. Other budgets: [other_budgets.md](other_budgets.md). Under each",
    "table: a command per row (run once `TORCHRL_CDC_RESULTS` names your own results folder) and",
    "its runs' commits. The learning-efficiency screen (losers included): [screen.md](screen.md);",
    "why trained runs miss success, whether they rest at the optimum, and team-size transfer:",
    "[analyses.md](analyses.md). `time`: the first step with every agent within 0.05 of its",
    "target (50 if never); `success`: the share of episodes that reach it. `cdc` rows are CDC's",
    "defaults (four updates of 512 per 100 frames); other configurations (the paper's schedule",
    "among them): [other_configurations.md](other_configurations.md); the analyses of the",
    "paper-schedule runs (named `cdc_…` then): [archive/](archive/README.md).",
    "",
]


RESULTS_PAGE = "README.md"
GENERATED = "Generated by `python benchmarks/report.py`"
OTHER_BUDGETS = "other_budgets.md"
OTHER_BUDGETS_INTRODUCTION = [
    "# Runs at other budgets",
    "",
    "Generated by `python benchmarks/report.py` with [the results page](README.md), in its layout:",
    "the screens' shorter runs and the runs extended past the protocol's budget, each row naming",
    "its budget. Learning curves and verdicts are on the results page, from protocol runs only.",
    "",
]


ANALYSES = "analyses.md"
ANALYSES_PAGE = [
    "# Analyses of trained runs",
    "",
    "Generated by `python benchmarks/report.py` with [the results page](README.md): an index of",
    "the analyses beside it, each written by the script and command it names.",
    "",
    "- Why trained runs miss success (on the shape or in the spacing, and whether they settle):",
    "  [shortfall.md](shortfall.md) (N = 4), [Formation N = 10](shortfall_formation_N10.md),",
    "  [its seed 2 and the global average's seed 1](shortfall_formation_N10_seeds_s2_mean_s1.md),",
    "  [Line N = 10](shortfall_line_N10.md); whether a Line agent's messages tell it where its",
    "  target is: [message_probe.md](message_probe.md), and over one run's training,",
    "  [message_probe_over_training_line_N10_s0.md](message_probe_over_training_line_N10_s0.md);",
    "  whether messages of Eq. 1's symmetric shape could carry an agent's rank at all, trained",
    "  on it directly: [rank_capacity.md](rank_capacity.md).",
    "- Whether they rest at the optimum: [rest_probe.md](rest_probe.md),",
    "  [Formation N = 10](rest_probe_formation_N10.md),",
    "  [its seed 2 and the global average's seed 1](rest_probe_formation_N10_seeds_s2_mean_s1.md)",
    "  (the slopes there are N times one agent's: code before 28aa858).",
    "- Team-size transfer: from N = 4, [team_size_transfer.md](team_size_transfer.md)",
    "  (Formation, Line) and [Pack](team_size_transfer_pack.md), the paper's own Appendix A",
    "  task; from N = 10, Formation [seeds 0 and 1](team_size_transfer_N10.md) and",
    "  [seed 2](team_size_transfer_N10_s2.md), [Line](team_size_transfer_line_N10.md); from",
    "  N = 8, [Pack](team_size_transfer_pack_N8.md).",
    "- Which critic shape fits a fixed behaviour's value fastest: [critic_fit.md](critic_fit.md).",
    "- What each task allows: the scripted oracle (privileged state) and the random policy on",
    "  every task at both sizes, [oracle.md](oracle.md).",
    "- When Navigation N = 10 teams collide and how far they move, by third of the episode, and",
    "  their coverage term:",
    "  [collision_timing_navigation_N10.md](collision_timing_navigation_N10.md).",
    "- Whether trained teams weigh near agents' messages more (H_uv by distance rank, every task):",
    "  [weights_by_distance.md](weights_by_distance.md).",
    "",
]


OTHER_CONFIGURATIONS = "other_configurations.md"
OTHER_CONFIGURATIONS_INTRODUCTION = [
    "# Other configurations",
    "",
    "Generated by `python benchmarks/report.py` with [the results page](README.md), in its layout:",
    "runs at the protocol's budgets in configurations other than CDC's defaults, the paper's",
    "ablations and the baselines (CDC on the paper's schedule, the default before, or on other",
    "schedules; messages with the own observation; other variants of the baselines). The results",
    "page judges CDC's schedules against the same success targets; its learning curves show its",
    "own rows only.",
    "",
]


# The results page holds these at the protocol's budget, so it stays short as the grid fills.
RESULTS_PAGE_VARIANTS = frozenset(("cdc", *ABLATIONS, *BASELINES))


def results_page(record: dict) -> str:
    """The page a run's row goes to."""
    if not record.get("protocol_budget", True):
        return OTHER_BUDGETS
    if record["variant"] in RESULTS_PAGE_VARIANTS:
        return RESULTS_PAGE
    return OTHER_CONFIGURATIONS


PAGES = {
    RESULTS_PAGE: INTRODUCTION,
    ANALYSES: ANALYSES_PAGE,
    OTHER_CONFIGURATIONS: OTHER_CONFIGURATIONS_INTRODUCTION,
    OTHER_BUDGETS: OTHER_BUDGETS_INTRODUCTION,
}


def check_replaceable(page: Path, introduction: list[str]) -> None:
    """Refuse to replace a page this script did not write (a README of one's own in the folder
    ``TORCHRL_CDC_RESULTS`` names, say): its title and "Generated by" line tell."""
    if not page.exists():
        return
    head = page.read_text(errors="replace").splitlines()[:3]
    if head[:1] != introduction[:1] or not any(line.startswith(GENERATED) for line in head):
        raise SystemExit(
            f"{page} exists and was not written by report.py (it does not start with "
            f"{introduction[0]!r} and {GENERATED!r}): not replacing it; move it, or set "
            "TORCHRL_CDC_RESULTS to another folder"
        )


def write_page(name: str, lines: list[str]) -> None:
    save_text(RESULTS / name, "\n".join(lines).rstrip("\n") + "\n")


def row_command(runs: list[dict]) -> str:
    """One ``compare.py`` command for all the row's seeds (the seeds' commands joined by
    ``--seeds``); runs whose commands differ in more than the seed keep their own."""
    by_rest: dict[tuple[str, ...], list[int]] = defaultdict(list)
    where: dict[tuple[str, ...], int] = {}
    for run in sorted(runs, key=lambda r: r["seed"]):
        tokens = shlex.split(reproduce_command(run))
        if "--seeds" not in tokens:
            by_rest[tuple(tokens)].append(run["seed"])
            continue
        at = tokens.index("--seeds")
        rest = tuple(tokens[:at] + tokens[at + 2 :])
        if run.get("protocol_budget", True) and "--frames" in rest:
            # The protocol's budget is compare.py's default: the flag says nothing more.
            frames_at = rest.index("--frames")
            rest = rest[:frames_at] + rest[frames_at + 2 :]
        by_rest[rest].append(run["seed"])
        where[rest] = at
    commands = []
    for rest, seeds in by_rest.items():
        if rest not in where:
            commands.append(shlex.join(rest))
            continue
        at = where[rest]
        commands.append(shlex.join([*rest[:at], "--seeds", *map(str, seeds), *rest[at:]]))
    return "`; `".join(commands)


def row_provenance(runs: list[dict]) -> str:
    """The distinct commits (see :func:`provenance`) of the row's runs."""
    return "; ".join(
        dict.fromkeys(provenance(run) for run in sorted(runs, key=lambda r: r["seed"]))
    )


def evaluation_episodes(run: dict) -> int | None:
    """How many greedy episodes the run's final evaluation averaged (its copied eval.json)."""
    report = RESULTS / "runs" / run["run"] / "eval.json"
    return json.loads(report.read_text())["episodes"] if report.is_file() else None


def pooled_mean_std(runs: list[dict], metric: str, counts: list[int | None]) -> str:
    """Mean ± population std over every evaluation episode of ``runs`` (``counts`` episodes
    each), the paper's spread.

    Each run stores its episodes' mean and population std, which is enough to pool them: the
    pooled second moment is the episode-weighted mean of ``std² + mean²``.
    """
    if not runs or None in counts:
        return "–"
    total = sum(counts)
    stats = [run["metrics"][metric] for run in runs]
    mean = sum(n * s["mean"] for n, s in zip(counts, stats, strict=True)) / total
    second = sum(n * (s["std"] ** 2 + s["mean"] ** 2) for n, s in zip(counts, stats, strict=True))
    return f"{mean:.2f} ± {math.sqrt(max(second / total - mean**2, 0.0)):.2f}"


def paper_line(task: str, n_agents: int, by_variant: dict[str, list[dict]]) -> list[str]:
    parts = []
    if (task, n_agents) in PAPER_CDC:
        parts.append(f"CDC {PAPER_CDC[(task, n_agents)]}")
    if (task, n_agents) in PAPER_MADDPG:
        parts.append(f"MADDPG {PAPER_MADDPG[(task, n_agents)]}")
    if not parts:
        return []
    # The paper's spread is over its 500 greedy episodes (5 seeds x 100), the tables' over the
    # seeds' means; pooling our runs' episodes gives the spread that compares with the paper's.
    ours = []
    for variant, runs in sorted(by_variant.items()):
        if variant not in ("cdc", "maddpg"):
            continue
        counts = [evaluation_episodes(run) for run in runs]
        episodes = "–" if None in counts else sum(counts)
        pooled = ", ".join(f"{m} {pooled_mean_std(runs, m, counts)}" for m in METRICS[task])
        ours.append(f"{variant} ({episodes} episodes) {pooled}")
    lines = [f"Paper (Table 1, ± over its 500 episodes): {'; '.join(parts)}."]
    if ours:
        lines[0] += f" Ours, ± over all episodes: {'; '.join(ours)}."
    return lines + [""]


def task_section(
    task: str, n_agents: int, by_variant: dict[str, list[dict]], curves: bool = True
) -> list[str]:
    """The task's table, the paper's numbers, the learning curves and each row's command."""
    metrics = METRICS[task]
    lines = [f"## {task.capitalize()} Control, N = {n_agents}", ""]
    lines += paper_line(task, n_agents, by_variant)
    lines += [
        "| algorithm | seeds | frames | " + " | ".join(metrics) + " |",
        "|---|---|---|" + "---|" * len(metrics),
    ]
    for variant, runs in sorted(by_variant.items()):
        cells = [mean_std(metric_values(runs, m)) for m in metrics]
        frames = sorted({run["frames"] for run in runs})
        lines.append(
            f"| {variant} | {len(runs)} | {', '.join(f'{f:,}' for f in frames)} | "
            + " | ".join(cells)
            + " |"
        )
    plot = plot_curves(task, n_agents, by_variant) if curves else None
    if plot:
        lines += ["", f"![learning curves]({plot})"]
    lines.append("")
    for variant, runs in sorted(by_variant.items()):
        lines.append(f"- {variant}: `{row_command(runs)}` ({row_provenance(runs)})")
    return lines + [""]


def main(argv: list[str] | None = None) -> None:
    # No options: the parser answers --help and refuses stray arguments instead of rewriting
    # the pages regardless.
    argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    ).parse_args([] if argv is None else argv)
    RESULTS.mkdir(parents=True, exist_ok=True)  # a TORCHRL_CDC_RESULTS folder not made yet
    for page, introduction in PAGES.items():
        check_replaceable(RESULTS / page, introduction)
    try:
        records = read_records(RECORDS)
    except DamagedRecords as error:
        raise SystemExit(str(error)) from None
    pages: dict[str, dict[tuple[str, int], dict[str, list[dict]]]] = {
        page: defaultdict(lambda: defaultdict(list))
        for page in (RESULTS_PAGE, OTHER_CONFIGURATIONS, OTHER_BUDGETS)
    }
    for record in records:
        task = (record["scenario"], record["n_agents"])
        pages[results_page(record)][task][row_label(record)].append(record)
    lines = list(INTRODUCTION)
    if records:
        lines += paper_budget_lines(records)
        lines += scalable_lines(records)
        lines += target_lines(records)
    for (task, n_agents), by_variant in sorted(pages[RESULTS_PAGE].items()):
        lines += task_section(task, n_agents, by_variant)
    if not records:
        lines.append("No runs recorded yet.")
    write_page(RESULTS_PAGE, lines)
    write_page(ANALYSES, ANALYSES_PAGE)
    for page, introduction in (
        (OTHER_CONFIGURATIONS, OTHER_CONFIGURATIONS_INTRODUCTION),
        (OTHER_BUDGETS, OTHER_BUDGETS_INTRODUCTION),
    ):
        other = list(introduction)
        for (task, n_agents), by_variant in sorted(pages[page].items()):
            other += task_section(task, n_agents, by_variant, curves=False)
        write_page(page, other)
    print(
        f"wrote {RESULTS / RESULTS_PAGE}, {ANALYSES}, {OTHER_CONFIGURATIONS} and {OTHER_BUDGETS} "
        f"from {len(records)} runs"
    )


if __name__ == "__main__":
    main(sys.argv[1:])

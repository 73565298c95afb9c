"""The learning-efficiency screen: one change at a time from CDC's defaults, cheaply measured.

Each candidate is a ``compare.py`` variant run on Formation and Line (N = 4) for 1.5M frames
with 2 seeds, against the defaults (variant ``cdc``) on the same seeds. A candidate is scored
by its greedy evaluation reward at 1M and 1.5M frames and the frame where it first leaves the
task's plateau (the first evaluation above the threshold), read from each run's committed
``curves.csv``; a run at the full 2.5M budget counts too, read at the same frames.

    python benchmarks/screen.py --run            # train what is missing (resumable), then report
    python benchmarks/screen.py                  # only the report: results/screen.{md,json}
    python benchmarks/screen.py --run --candidates cdc-deep-phis --scenarios line --jobs 2

Groups follow the learning-efficiency issue: (a) phi_s depth, (b) the critic's input encoder
and Q head, (c) the stable-time grid, (d) update interleaving, (e) gradient clip and action
penalty, (f) termination on success, (g) discrete actions.
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import compare  # noqa: E402
from common import COMMITTED_RESULTS, RESULTS, eval_curve, parse_records, write_result  # noqa: E402
from plateau_escape import escape_frame  # noqa: E402

from torchrl_cdc.training.checkpoint import save_text  # noqa: E402
from torchrl_cdc.training.cli import positive_int  # noqa: E402

CANDIDATES: dict[str, tuple[str, str]] = {
    "cdc": (
        "defaults",
        "one linear phi_s; critic with Linear+ReLU encoder and linear Q head; four updates of "
        "batch 512 after every 100 frames; stable-time grid spaced 0.2",
    ),
    "cdc-paper-schedule": (
        "d",
        "one update of batch 1024 after every 100 frames (the paper's schedule and the defaults' "
        "before four of 512, which were the row `cdc-4-updates-of-512-per-100-frames`; the rows "
        "ending in `-paper-schedule` are one change from it, and the other (d) rows name their "
        "schedule in full)",
    ),
    "cdc-mean": ("ablation", "global average instead of the heat kernel (Eq. 6's H)"),
    "cdc-deep-phis": ("a", "phi_s with two hidden layers of 64 (the paper's text)"),
    "cdc-raw-critic-input": ("b", "critic without the input encoder"),
    "cdc-tanh-q-head": ("b", "critic's Q head a 64-unit Tanh MLP"),
    "cdc-paper-shapes": (
        "a+b+d",
        "all three of the paper's shapes and 10 updates per 1,000 frames (the first defaults)",
    ),
    "cdc-time-step0.01": ("c", "stable-time grid spaced 0.01"),
    "cdc-time-step0.05": (
        "c",
        "stable-time grid spaced 0.05 on the paper's schedule (the defaults before the 0.2 grid, "
        "with H_uu = 0.95 on every graph; the rows ending in `-time-step0.05` are one change from "
        "it)",
    ),
    "cdc-integer-times": ("c", "stable-time grid on integer times"),
    "cdc-10-updates-per-1000-frames": (
        "d",
        "10 updates after every 1,000 frames and the 0.05 grid (the defaults before the current "
        "schedule and grid; the rows ending in `-10-per-1000` are one change from it)",
    ),
    "cdc-2-updates-per-100-frames": (
        "d",
        "two updates after every 100 frames, twice the paper's rate (Line's defaults still "
        "improve at 2.5M: is learning bound by the number of updates?)",
    ),
    "cdc-2-updates-of-512-per-100-frames": (
        "d",
        "two updates of batch 512 after every 100 frames: twice the updates at the paper's "
        "samples per frame (does the gain need the extra compute?)",
    ),
    "cdc-actor-lr3e-4": (
        "d",
        "actor learning rate 3e-4 (1e-4 by default): bigger steps instead of more updates, at "
        "the defaults' wall time per frame",
    ),
    "cdc-2x-lr": ("d", "both learning rates doubled (actor 2e-4, critic 2e-3)"),
    "cdc-tau0.02": (
        "d",
        "target networks updated with tau 0.02 (0.01 by default): the targets move as far per "
        "frame as under two updates per 100 frames",
    ),
    "cdc-grad-clip0.5": ("e", "gradient clip 0.5"),
    "cdc-no-grad-clip": ("e", "no gradient clip"),
    "cdc-no-action-penalty": ("e", "no action penalty"),
    "cdc-sigma-anneal0.1": ("e", "exploration noise 0.3 annealed to 0.1 over the first 1M frames"),
    "cdc-terminate-on-success": (
        "f",
        "episodes end on success, as in the reference simple_line (its reward counts only the "
        "steps before success, so compare success)",
    ),
    "cdc-directed": (
        "f",
        "directed messages, c_uv != c_vu (Line's trained teams circulate through the slots; "
        "a slot needs an agent's rank along the segment: a symmetric message cannot say which "
        "of the pair is ahead, a directed one can count the senders behind its receiver)",
    ),
    "cdc-discrete": ("g", "discrete actions (Gumbel-softmax)"),
    **{
        f"cdc-action-penalty{weight}": (
            "f",
            f"action penalty {weight} (1e-3 by default; at the optimal Line configuration the "
            "trained actor still pushes at |a| 0.8-1.0 and the critic barely prefers rest)",
        )
        for weight in (0.1, 0.3)
    },
    "cdc-directed-action-penalty0.3": (
        "f",
        "directed messages and action penalty 0.3 (with the penalty alone, teams rest but in the "
        "wrong places: rest_probe.md)",
    ),
    "cdc-own-obs": (
        "f",
        "the policy sees its own observation, a_u = phi_p(m_u, o_u) (the kernel keeps ~0.31 of an "
        "agent's own message, 0.95 with the 0.05 grid: connectivity_*.json; a Line slot needs "
        "the agent's own position precisely)",
    ),
    "cdc-directed-own-obs": (
        "f",
        "directed messages and the policy sees its own observation",
    ),
    "cdc-2x-lr-2-updates-per-100-frames": (
        "d",
        "two updates after every 100 frames with both learning rates doubled (the two Line gains "
        "of group d together: bigger steps and more of them)",
    ),
    "cdc-own-obs-2-updates-per-100-frames": (
        "d+f",
        "two updates after every 100 frames and the policy sees its own observation (the two "
        "Line winners of groups d and f together)",
    ),
    "cdc-mean-directed": (
        "ablation",
        "directed messages under the global average (equal weights let an agent count the "
        "senders ahead of it exactly; a diagnostic of the heat kernel's uneven weights)",
    ),
}
CANDIDATES.update(
    {
        f"{name}-paper-schedule": (group, f"{change}, on the paper's schedule")
        for name, (group, change) in CANDIDATES.items()
        if name in compare.PAPER_SCHEDULE_ROWS and name != "cdc"
    }
)
CANDIDATES.update(
    {
        f"{name}-time-step0.05": (
            CANDIDATES[name][0],
            f"{CANDIDATES[name][1]}, with the 0.05 grid",
        )
        for name in compare.EARLIER_GRID_ROWS
    }
)
CANDIDATES.update(
    {
        f"{name}-10-per-1000": (
            group,
            f"{change}, with 10 updates per 1,000 frames",
        )
        for name, (group, change) in {
            "cdc-mean": CANDIDATES["cdc-mean"],
            "cdc-time-step0.2": ("c", "stable-time grid spaced 0.2"),
            "cdc-sigma-anneal0.1": CANDIDATES["cdc-sigma-anneal0.1"],
        }.items()
    }
)
SCREEN_FRAMES = 1_500_000
SCREEN_SEEDS = (0, 1)
SCENARIOS = ("formation", "line")
N_AGENTS = 4
READ_AT = (1_000_000, 1_500_000)
PLATEAU_THRESHOLD = {"formation": -12.0, "line": -12.0}
# The records made before the shapes changed are, setting for setting, ``cdc-paper-shapes``
# runs, and those made before the schedule changed ``cdc-10-updates-per-1000-frames`` runs
# and its one-change rows: the screen reads them instead of training them again.
SCHEDULE_ARCHIVE = COMMITTED_RESULTS / "archive" / "runs_v4_ten_updates_per_1000_frames"
GRID_ARCHIVE = COMMITTED_RESULTS / "archive" / "runs_v5_time_step_0_05"
ARCHIVED = {
    "cdc-paper-shapes": (COMMITTED_RESULTS / "archive" / "runs_v3_deep_phis_raw_critic", "cdc"),
    "cdc-10-updates-per-1000-frames": (SCHEDULE_ARCHIVE, "cdc"),
    **{f"{name}-10-per-1000": (SCHEDULE_ARCHIVE, name) for name in compare.EARLIER_SCHEDULE},
    "cdc-time-step0.05": (GRID_ARCHIVE, "cdc"),
    **{f"{name}-time-step0.05": (GRID_ARCHIVE, name) for name in compare.EARLIER_GRID_ROWS},
}


def screen_records() -> list[tuple[dict, Path]]:
    """Every usable record with its run's committed curves: current, then archived ones."""
    pairs = [(record, RESULTS / "runs" / record["run"]) for record in compare.load_records()]
    for variant, (folder, archived_variant) in ARCHIVED.items():
        archive = folder.with_suffix(".jsonl")
        for record in parse_records(archive.read_text(), archive):
            if record["variant"] == archived_variant:
                pairs.append(({**record, "variant": variant}, folder / record["run"]))
    return pairs


def eval_reward_at(curves_csv: Path, frames: int, metric: str = "reward") -> float | None:
    """The greedy evaluation ``metric`` logged at ``frames`` (``None`` if the run stopped
    earlier or its curves were not copied here)."""
    if not curves_csv.is_file():
        return None
    return eval_curve(curves_csv, f"eval/{metric}").get(frames)


def screen_rows(records: list[tuple[dict, Path]], seeds: tuple[int, ...]) -> list[dict]:
    rows = []
    for scenario in SCENARIOS:
        for variant, (group, change) in CANDIDATES.items():
            runs = {
                record["seed"]: run_dir / "curves.csv"
                for record, run_dir in records
                if (record["variant"], record["scenario"], record["n_agents"])
                == (variant, scenario, N_AGENTS)
                and record["seed"] in seeds
                and record["frames"] >= SCREEN_FRAMES
                and not record.get("extended_from")
            }
            if not runs:
                continue
            row = {"scenario": scenario, "variant": variant, "group": group, "change": change}
            row["seeds"] = sorted(runs)
            curves = [runs[seed] for seed in row["seeds"]]
            for frames in READ_AT:
                row[f"reward_at_{frames}"] = [eval_reward_at(path, frames) for path in curves]
            row["success_at_1500000"] = [
                eval_reward_at(path, READ_AT[-1], "success") for path in curves
            ]
            row["escape_frames"] = [
                escape_frame(path, PLATEAU_THRESHOLD[scenario]) if path.is_file() else None
                for path in curves
            ]
            rows.append(row)
    return rows


def _fmt_values(values: list, digits: int = 1) -> str:
    present = [v for v in values if v is not None]
    if not present:
        return "–"
    mean = statistics.fmean(present)
    each = ", ".join("–" if v is None else f"{v:.{digits}f}" for v in values)
    return f"{mean:.2f} ({each})"


def _fmt_frames(values: list) -> str:
    return ", ".join("never" if v is None else f"{v / 1e6:.1f}M" for v in values)


def markdown(rows: list[dict], seeds: tuple[int, ...] = SCREEN_SEEDS) -> str:
    lines = [
        "# Learning-efficiency screen (Formation and Line, N = 4)",
        "",
        f"Written by `python benchmarks/screen.py`. Greedy evaluation reward (mean over seeds, "
        f"then each seed) at 1M and 1.5M frames, the first evaluation above "
        f"{PLATEAU_THRESHOLD['formation']} (plateau escape) and the success of the 1.5M "
        f"evaluation (50 episodes). Seeds {list(seeds)}; each "
        "row but `cdc-paper-shapes` changes one thing from the defaults (`cdc`) or from the "
        "earlier defaults its `change` names. Why the "
        "failing runs miss success (shape or spacing): [shortfall.md](shortfall.md).",
        "",
    ]
    for scenario in SCENARIOS:
        chosen = [row for row in rows if row["scenario"] == scenario]
        if not chosen:
            continue
        lines += [
            f"## {scenario.capitalize()}",
            "",
            "| group | variant | change | seeds | reward at 1M | reward at 1.5M | escape "
            "| success at 1.5M |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for row in chosen:
            lines.append(
                f"| {row['group']} | `{row['variant']}` | {row['change']} | "
                f"{', '.join(map(str, row['seeds']))} | {_fmt_values(row['reward_at_1000000'])} | "
                f"{_fmt_values(row['reward_at_1500000'])} | {_fmt_frames(row['escape_frames'])} | "
                f"{_fmt_values(row['success_at_1500000'], digits=2)} |"
            )
        lines.append("")
    not_run = {
        scenario: [
            f"`{variant}`"
            for variant in CANDIDATES
            if not any(r["scenario"] == scenario and r["variant"] == variant for r in rows)
        ]
        for scenario in SCENARIOS
    }
    for scenario, variants in not_run.items():
        if variants:
            lines += [f"Not run yet on {scenario}: " + ", ".join(variants) + ".", ""]
    lines += [
        "Groups: the candidates (a)-(g) of the screen's issue: (a) phi_s, (b) the critic, (c) "
        "the stable-time grid, (d) update interleaving, (e) optimisation and exploration, (f) "
        "Line: episode termination and what its rollouts point to (shortfall.md), (g) action "
        "space; `ablation` rows replace the heat kernel; "
        "`a+b+d` (`cdc-paper-shapes`, the first defaults) changes all three network shapes and "
        "the schedule at once; `d+f` combines a winner of (d) with one of (f).",
        "",
    ]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--run", action="store_true", help="train the missing runs first")
    run_only = parser.add_argument_group("what --run trains (the report covers every candidate)")
    run_only.add_argument("--candidates", nargs="+", choices=list(CANDIDATES))
    run_only.add_argument("--scenarios", nargs="+", choices=list(SCENARIOS))
    run_only.add_argument("--jobs", type=positive_int)
    run_only.add_argument("--runs-dir", type=Path)
    parser.add_argument("--seeds", nargs="+", type=int, default=list(SCREEN_SEEDS))
    args = parser.parse_args()
    given = [
        name for name in ("candidates", "scenarios", "jobs", "runs_dir") if getattr(args, name)
    ]
    if given and not args.run:
        parser.error(f"--{given[0].replace('_', '-')} chooses what --run trains; add --run")
    args.candidates = args.candidates or list(CANDIDATES)
    args.scenarios = args.scenarios or list(SCENARIOS)
    args.jobs = args.jobs or 1
    args.runs_dir = args.runs_dir or compare.ROOT / "runs" / "compare"
    if args.run:
        pending = pending_runs(args.candidates, args.scenarios, args.seeds, screen_records())
        print(f"{len(pending)} pending screen runs")
        # absolute(), not resolve(), as compare.py: a runs folder linked into the checkout is
        # recorded as the repository-relative path it was given.
        failed = compare.run_pending(pending, args.runs_dir.absolute(), [], False, args.jobs)
        if failed:
            print(f"{len(failed)} runs failed: {', '.join(failed)}")
    rows = screen_rows(screen_records(), tuple(args.seeds))
    page = markdown(rows, tuple(args.seeds))
    save_text(RESULTS / "screen.md", page)
    path = write_result("screen.json", {"frames": SCREEN_FRAMES, "rows": rows})
    print(page)
    print(f"wrote {path} and {RESULTS / 'screen.md'}")


def pending_runs(
    candidates: list[str],
    scenarios: list[str],
    seeds: list[int],
    records: list[tuple[dict, Path]],
) -> list[tuple[str, str, int, int, int]]:
    """The screen runs not yet recorded, as :func:`compare.run_pending` takes them.

    Archived records count under their variant's current name, at their own team size and
    budget: a run of another size, or a probe shorter than the screen, is not the screen's.
    """
    done = compare.recorded() | {
        compare.run_name(
            record["variant"],
            record["scenario"],
            record["n_agents"],
            record["seed"],
            record["frames"],
        )
        for record, _ in records
    }
    return [
        (variant, scenario, N_AGENTS, seed, SCREEN_FRAMES)
        for scenario in scenarios
        for variant in candidates
        for seed in seeds
        if not _has_run(done, variant, scenario, seed)
    ]


def _has_run(done: set[str], variant: str, scenario: str, seed: int) -> bool:
    """A screen run, or a full-budget run that has passed the screen's frames."""
    return any(
        compare.run_name(variant, scenario, N_AGENTS, seed, frames) in done
        for frames in (SCREEN_FRAMES, compare.default_frames(scenario, N_AGENTS))
    )


if __name__ == "__main__":
    main()

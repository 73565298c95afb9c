"""IPPO with and without CDC's heat-kernel attention, same budget and seeds (reuse example).

    python examples/ippo_heat_kernel.py [--frames 500000] [--seeds 0 1 2] [-- EXTRA TRAIN FLAGS]

Trains the plain IPPO baseline (``ippo``) and the IPPO agent whose policy communicates through
``GraphBuilder -> HeatKernelAttention -> MLP`` (``ippo_heat_kernel``, see
:mod:`torchrl_cdc.algorithms.ippo_heat_kernel`) on Formation Control with N = 4, through the same
trainer, then writes their final greedy metrics (best checkpoint, ``final_eval_episodes``
episodes), the commands and the commit to ``benchmarks/results/ippo_heat_kernel.json`` (and
``.md``, and a learning-curve figure ``.png``). Finished runs are reused and killed ones resumed,
so the script can be run again to complete the grid. Flags after ``--`` go to every training
run; ``python examples/ippo_heat_kernel.py train --algorithm ippo_heat_kernel [FLAGS]`` trains a
single run (``train --help`` lists the flags).

Measured on the 2-core CPU while other trainings were running: about 1,000 frames/s for
``ippo`` and 475 for ``ippo_heat_kernel``, so 500k frames take about 9 and 18 minutes per seed.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import statistics
import sys
from pathlib import Path
from typing import Any

import torch

from torchrl_cdc.training import cli
from torchrl_cdc.training.loggers import read_curves
from torchrl_cdc.training.trainer import code_version

ROOT = Path(__file__).resolve().parents[1]
VARIANTS = ("ippo", "ippo_heat_kernel")
DESCRIPTION = "IPPO with and without heat-kernel communication"


def run_dir(runs_dir: Path, variant: str, scenario: str, n_agents: int, seed: int) -> Path:
    return runs_dir / f"{variant}_{scenario}_N{n_agents}_s{seed}"


def train_one(
    variant: str, out: Path, scenario: str, n_agents: int, seed: int, frames: int, extra: list[str]
) -> dict[str, Any]:
    """Train (or resume, or reuse) one run; return its ``eval.json`` and command."""
    argv = [
        "--algorithm",
        variant,
        "--scenario",
        scenario,
        "--n-agents",
        str(n_agents),
        "--seed",
        str(seed),
        "--frames",
        str(frames),
        "--out",
        str(out),
        *extra,
    ]
    command = shlex.join(["python", "examples/ippo_heat_kernel.py", "train", *argv])
    config_path = out / "config.json"
    if config_path.is_file():
        saved = shlex.split(json.loads(config_path.read_text()).get("command", ""))[1:]
        if saved != argv:
            raise ValueError(
                f"{out} was trained with other flags ({shlex.join(saved)}); "
                "pick another --runs-dir or remove it"
            )
    if not (out / "eval.json").is_file():
        if (out / "checkpoints" / "last.pt").is_file():
            cli.main(list(VARIANTS), DESCRIPTION, ["--resume", str(out)])
        else:
            cli.main(list(VARIANTS), DESCRIPTION, argv)
    report = json.loads((out / "eval.json").read_text())
    if report["frames"] < frames:
        raise ValueError(f"{out} holds a run of {report['frames']} frames, fewer than {frames}")
    return {"report": report, "command": command}


def _mean_std(values: list[float]) -> dict[str, float]:
    return {"mean": statistics.fmean(values), "std": statistics.pstdev(values)}


def summarise(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Across seeds: mean ± std of each run's final greedy metric means."""
    names = runs[0]["metrics"].keys()
    return {
        "seeds": [run["seed"] for run in runs],
        "metrics": {
            name: _mean_std([run["metrics"][name]["mean"] for run in runs]) for name in names
        },
        "frames_per_second": _mean_std([run["frames_per_second"] for run in runs]),
    }


def markdown(payload: dict[str, Any]) -> str:
    first = next(iter(payload["summary"].values()))
    names = list(first["metrics"])
    lines = [
        f"IPPO with and without heat-kernel communication on {payload['scenario']} "
        f"N = {payload['n_agents']}, {payload['frames']:,} frames, seeds {payload['seeds']}; "
        "greedy metrics of the best checkpoint, mean ± std over seeds.",
        "",
        "| variant | " + " | ".join(names) + " | frames/s |",
        "|---" * (len(names) + 2) + "|",
    ]
    for variant, summary in payload["summary"].items():
        cells = [
            f"{summary['metrics'][n]['mean']:.3f} ± {summary['metrics'][n]['std']:.3f}"
            for n in names
        ]
        fps = summary["frames_per_second"]["mean"]
        lines.append(f"| {variant} | " + " | ".join(cells) + f" | {fps:.0f} |")
    lines += ["", "Commands:", ""]
    lines += [f"    {run['command']}" for run in payload["runs"]]
    return "\n".join(lines) + "\n"


def plot_curves(runs: list[dict[str, Any]], path: Path) -> Path:
    """Greedy evaluation reward and success against frames, one line per run."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figure = Figure(figsize=(10, 4), layout="constrained")
    FigureCanvasAgg(figure)
    axes = figure.subplots(1, 2)
    for run in runs:
        rows = [r for r in read_curves(Path(run["run_dir"]) / "curves.csv") if r["phase"] == "eval"]
        colour = f"C{VARIANTS.index(run['variant'])}"
        frames = [float(r["frames"]) for r in rows]
        for ax, column in zip(axes, ("eval/reward", "eval/success")):
            values = [float(r[column]) for r in rows if r.get(column) not in (None, "")]
            ax.plot(
                frames[: len(values)],
                values,
                color=colour,
                alpha=0.8,
                marker="o",
                markersize=3,
                label=f"{run['variant']} s{run['seed']}",
            )
    for ax, label in zip(axes, ("greedy episode return", "greedy success rate")):
        ax.set_xlabel("frames")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    figure.savefig(path, dpi=110)
    return path


def main(argv: list[str] | None = None) -> dict[str, Any]:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["train"]:
        # One run, with the trainer's own flags (what the result file records per run).
        return cli.main(list(VARIANTS), DESCRIPTION, argv[1:])
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--frames", type=int, default=500_000, help="frames per run (500000)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--scenario", default="formation")
    parser.add_argument("--n-agents", type=int, default=4)
    parser.add_argument("--runs-dir", type=Path, default=ROOT / "runs" / "ippo_heat_kernel")
    parser.add_argument(
        "--results",
        type=Path,
        default=ROOT / "benchmarks" / "results" / "ippo_heat_kernel.json",
        help="result JSON (a .md and a .png are written beside it)",
    )
    parser.add_argument("extra", nargs=argparse.REMAINDER, help="after --: flags for every run")
    args = parser.parse_args(argv)
    extra = args.extra[1:] if args.extra[:1] == ["--"] else args.extra
    if args.frames <= 0 or not args.seeds:
        parser.error("need --frames > 0 and at least one seed")

    runs = []
    for variant in VARIANTS:
        for seed in args.seeds:
            out = run_dir(args.runs_dir, variant, args.scenario, args.n_agents, seed)
            trained = train_one(
                variant, out, args.scenario, args.n_agents, seed, args.frames, extra
            )
            report = trained["report"]
            runs.append(
                {
                    "variant": variant,
                    "seed": seed,
                    "run_dir": str(out),
                    "command": trained["command"],
                    "frames": report["frames"],
                    "metrics": report["metrics"],
                    "last_metrics": report["last_metrics"],
                    "best_checkpoint_frames": report["best_checkpoint_frames"],
                    "train_seconds": report["train_seconds"],
                    "frames_per_second": report["frames_per_second"],
                    "code_version": report["code_version"],
                }
            )
    payload = {
        "command": shlex.join(
            [
                "python",
                "examples/ippo_heat_kernel.py",
                *argv,
            ]
        ),
        "code_version": code_version(),
        "machine": {
            "platform": platform.platform(),
            "cpu_count": os.cpu_count(),
            "torch": torch.__version__,
            "torch_threads": torch.get_num_threads(),
            "load_average_at_end": os.getloadavg(),
        },
        "scenario": args.scenario,
        "n_agents": args.n_agents,
        "frames": args.frames,
        "seeds": args.seeds,
        "train_flags": extra,
        "summary": {
            variant: summarise([run for run in runs if run["variant"] == variant])
            for variant in VARIANTS
        },
        "runs": runs,
    }
    args.results.parent.mkdir(parents=True, exist_ok=True)
    args.results.write_text(json.dumps(payload, indent=2) + "\n")
    args.results.with_suffix(".md").write_text(markdown(payload))
    plot_curves(runs, args.results.with_suffix(".png"))
    print(args.results.with_suffix(".md").read_text())
    return payload


if __name__ == "__main__":
    main(sys.argv[1:])

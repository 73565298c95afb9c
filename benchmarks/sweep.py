"""A hyperparameter search over CDC's flags with Ray Tune, stopped early by ASHA.

Each trial is one ``train_cdc.py`` run (same task, budget and seed, its own sampled flags)
trained in a Ray worker; the trainer reports every greedy evaluation, and ASHA stops the trials
whose evaluation reward falls behind at each rung. The best configuration is written as a
``train_cdc.py`` command line, with every trial's result, to
``benchmarks/results/sweep_<task>_N<n>.{json,md}``.

    python benchmarks/sweep.py --scenario formation --n-agents 4 --samples 16 --frames 1500000
    python benchmarks/sweep.py --ray-address auto ...   # on a running cluster
    python benchmarks/sweep.py ... --resume             # continue an interrupted search

A search that exists in ``--storage`` is continued with ``--resume`` and the flags it was
started with (kept in ``<storage>/cdc_<task>_N<n>.flags.json``), never started over in it.

Trials and their checkpoints live under ``--storage`` (default ``runs/sweeps``); on a cluster
that must be storage every node sees.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import RESULTS, ROOT, clashing_flags, write_page, write_result  # noqa: E402

from torchrl_cdc.training.checkpoint import save_text  # noqa: E402

# Set by the search for every trial (as are the searched flags), so a value after ``--`` would
# be ignored or break every trial.
OWNED_FLAGS = (
    "--scenario",
    "--n-agents",
    "--frames",
    "--seed",
    "--eval-every",
    "--out",
    "--resume",
    "--logger",
)


def search_space() -> dict[str, Any]:
    """CDC flags to search (names as in ``train_cdc.py``, underscores for dashes)."""
    from ray import tune

    return {
        "lr_actor": tune.loguniform(3e-5, 1e-3),
        "lr_critic": tune.loguniform(3e-4, 3e-3),
        "tau": tune.choice([0.005, 0.01, 0.02]),
        "delta": tune.choice([0.01, 0.025, 0.05, 0.1]),
    }


def flags_of(config: dict[str, Any]) -> list[str]:
    return [part for name, value in config.items() for part in (_flag(name), str(value))]


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def base_flags(args: argparse.Namespace) -> list[str]:
    return [
        *("--scenario", args.scenario, "--n-agents", str(args.n_agents)),
        *("--frames", str(args.frames), "--seed", str(args.seed)),
        *("--eval-every", str(args.eval_every), "--logger", "none", "--no-progress-bar"),
        *args.extra,
    ]


def check_args(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Refuse a search whose every trial would fail or ignore a flag, before Ray starts."""
    from torchrl_cdc.envs import SCENARIOS
    from torchrl_cdc.training.cli import configs_from_flags

    for name in ("frames", "eval_every", "grace_frames", "samples", "cpus_per_trial"):
        if getattr(args, name) <= 0:
            parser.error(f"{_flag(name)} must be positive, got {getattr(args, name)}")
    if args.scenario not in SCENARIOS:
        parser.error(f"--scenario must be one of {', '.join(SCENARIOS)}, got {args.scenario!r}")
    owned = {*OWNED_FLAGS, *map(_flag, search_space())}
    clash = clashing_flags(args.extra, owned)
    if clash:
        parser.error(f"{', '.join(clash)} after -- is set by sweep.py for every trial")
    for path in (args.storage, args.output_dir):
        if path.exists() and not path.is_dir():
            parser.error(f"{path} is a file, not a folder")
    experiment = args.storage / experiment_name(args)
    if args.resume and not experiment.is_dir():
        parser.error(f"--resume: no search {experiment_name(args)} in {args.storage}")
    if not args.resume and experiment.exists():
        # A new Tuner would write into it, and Ray's restore would then find the new search.
        parser.error(
            f"{experiment} holds a search already: continue it with --resume, or choose "
            "another --storage"
        )
    if not args.resume and output_stem(args).with_suffix(".json").exists():
        # Another search's summary: a resumed search rewrites its own.
        parser.error(
            f"{output_stem(args).with_suffix('.json')} holds another search's result: choose "
            "another --output-dir, or move it"
        )
    started_with = flags_file(args)
    if args.resume and started_with.is_file():
        saved = json.loads(started_with.read_text())
        if saved != base_flags(args):
            # The trials that have not started yet would train with the new flags.
            parser.error(
                f"--resume: {experiment_name(args)} was started with {shlex.join(saved)}, not "
                f"{shlex.join(base_flags(args))}: resume it with the same settings"
            )
    # With one sampled value of each searched flag, so that a searched flag the fixed ones
    # leave unused (``--delta`` with ``-- --weighting mean``) fails here, not in every trial.
    sampled = {name: domain.sample() for name, domain in search_space().items()}
    try:
        _, train_config, _ = configs_from_flags(["cdc"], [*base_flags(args), *flags_of(sampled)])
        train_config.validate()
    except ValueError as error:
        parser.error(f"flags for every trial: {error}")


def experiment_name(args: argparse.Namespace) -> str:
    return f"cdc_{args.scenario}_N{args.n_agents}"


def output_stem(args: argparse.Namespace) -> Path:
    return args.output_dir.resolve() / f"sweep_{args.scenario}_N{args.n_agents}"


def flags_file(args: argparse.Namespace) -> Path:
    """The flags every trial of the search was started with, beside Ray's experiment folder."""
    return args.storage / f"{experiment_name(args)}.flags.json"


def trainable(config: dict[str, Any], fixed: list[str]) -> None:
    """One trial: train in this worker, reporting each evaluation to Tune."""
    from ray import tune

    from torchrl_cdc.training.cli import trainer_from_flags

    def report(frames: int, metrics: dict[str, dict[str, float]]) -> None:
        tune.report({"frames": frames, "eval_reward": metrics["reward"]["mean"]})

    out = Path(tune.get_context().get_trial_dir()) / "run"
    # A trial restarted in its folder (``--resume`` of an errored search) continues its run.
    if (out / "config.json").is_file():
        flags = ["--resume", str(out), "--logger", "none", "--no-progress-bar"]
    else:
        flags = [*fixed, *flags_of(config), "--out", str(out)]
    trainer_from_flags(["cdc"], flags, on_eval=report).train()


def run_search(args: argparse.Namespace):
    import ray
    from ray import tune
    from ray.tune.schedulers import ASHAScheduler

    if not ray.is_initialized():
        ray.init(address=args.ray_address, include_dashboard=False, log_to_driver=False)
    storage = args.storage.resolve()
    name = experiment_name(args)
    resources = tune.with_resources(
        tune.with_parameters(trainable, fixed=base_flags(args)), {"cpu": args.cpus_per_trial}
    )
    experiment = storage / name
    if args.resume and tune.Tuner.can_restore(str(experiment)):
        tuner = tune.Tuner.restore(str(experiment), trainable=resources, resume_errored=True)
    else:
        tuner = tune.Tuner(
            resources,
            param_space=search_space(),
            tune_config=tune.TuneConfig(
                metric="eval_reward",
                mode="max",
                num_samples=args.samples,
                scheduler=ASHAScheduler(
                    time_attr="frames",
                    max_t=args.frames,
                    grace_period=min(args.grace_frames, args.frames),
                    reduction_factor=2,
                ),
            ),
            run_config=tune.RunConfig(name=name, storage_path=str(storage), verbose=0),
        )
    return tuner.fit()


def summarise(results, args: argparse.Namespace) -> dict[str, Any]:
    trials = []
    for result in results:
        history = result.metrics_dataframe
        rewards = [] if history is None or history.empty else history["eval_reward"].tolist()
        trials.append(
            {
                "config": dict(result.config),
                "final_eval_reward": rewards[-1] if rewards else None,
                "best_eval_reward": max(rewards) if rewards else None,
                "frames_reached": int(result.metrics.get("frames", 0)) if result.metrics else 0,
                "error": None if result.error is None else str(result.error).splitlines()[0],
            }
        )
    if all(t["final_eval_reward"] is None for t in trials):
        raise SystemExit("no trial reported an evaluation; see the errors above")
    # As ASHA judged them: the trials it let train longest first, then by their last
    # evaluation (the maximum of a noisy history would favour a trial that spiked once).
    trials.sort(
        key=lambda t: (
            t["final_eval_reward"] is not None,
            t["frames_reached"],
            t["final_eval_reward"] or 0.0,
        ),
        reverse=True,
    )
    best = trials[0]
    command = shlex.join(
        [
            "python",
            "examples/train_cdc.py",
            *("--scenario", args.scenario, "--n-agents", str(args.n_agents)),
            *args.extra,
            *flags_of(best["config"]),
        ]
    )
    return {"best_command": command, "best": best, "trials": trials}


def markdown(summary: dict[str, Any], args: argparse.Namespace) -> str:
    names = list(summary["best"]["config"])
    lines = [
        f"# CDC hyperparameter search: {args.scenario}, N = {args.n_agents}",
        "",
        f"Written by `python benchmarks/sweep.py` ({len(summary['trials'])} trials, ASHA on "
        f"the greedy evaluation reward, up to {args.frames:,} frames, seed {args.seed}); "
        "ranked by frames reached, then by the last evaluation.",
        "",
        "Best configuration:",
        "",
        "```bash",
        summary["best_command"],
        "```",
        "",
        "| " + " | ".join(names) + " | frames reached | last eval reward | best eval reward |",
        "|" + "---|" * (len(names) + 3),
    ]
    for trial in summary["trials"]:
        cells = [f"{trial['config'][name]:.3g}" for name in names]
        rewards = [
            "–" if trial[key] is None else f"{trial[key]:.2f}"
            for key in ("final_eval_reward", "best_eval_reward")
        ]
        lines.append("| " + " | ".join([*cells, f"{trial['frames_reached']:,}", *rewards]) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--scenario", default="formation")
    parser.add_argument("--n-agents", type=int, default=4)
    parser.add_argument("--frames", type=int, default=1_500_000)
    parser.add_argument("--eval-every", type=int, default=100_000)
    parser.add_argument("--grace-frames", type=int, default=500_000, help="ASHA's first rung")
    parser.add_argument("--samples", type=int, default=16)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--cpus-per-trial", type=int, default=1)
    parser.add_argument("--ray-address", default=None, help="a running cluster (default: local)")
    parser.add_argument("--storage", type=Path, default=ROOT / "runs" / "sweeps")
    parser.add_argument("--output-dir", type=Path, default=RESULTS)
    parser.add_argument("--resume", action="store_true", help="continue the search in --storage")
    parser.add_argument("extra", nargs=argparse.REMAINDER, help="after --: flags for every trial")
    args = parser.parse_args(argv)
    args.extra = args.extra[1:] if args.extra[:1] == ["--"] else args.extra
    check_args(parser, args)
    if not args.resume:
        flags_file(args).parent.mkdir(parents=True, exist_ok=True)
        save_text(flags_file(args), json.dumps(base_flags(args)) + "\n")
    summary = summarise(run_search(args), args)
    result = write_result(output_stem(args).with_suffix(".json"), summary)
    write_page(result, markdown(summary, args))
    print(summary["best_command"])
    return summary


if __name__ == "__main__":
    main()

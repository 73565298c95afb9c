"""Run a grid of algorithms x scenarios x team sizes x seeds at a fixed frame budget.

Resumable and splittable: a run already recorded in ``benchmarks/results/runs.jsonl`` is
skipped, so the grid can be finished over several sittings, or split with ``--algorithms``,
``--scenarios``, ``--n-agents`` and ``--seeds``. Each finished run appends one record (variant,
algorithm, scenario, team size, seed, frames, wall time, code version, the final paper metrics
and the exact command, for a resumed run also the one that started it) and copies its
``config.json``, ``eval.json``, ``curves.csv``, ``learning_curve.png`` and the weights of its
best policy (``checkpoints/best.pt``, the policy alone) to ``benchmarks/results/runs/<run
name>/``, a folder ``load_run`` and ``examples/evaluate.py`` read. The protocol: 3
seeds (the paper has 5), and the paper's training episodes times the horizon, so 2.5M frames
at the basic sizes, 1.5M at the scalable ones, 750k for Navigation N = 10 (25-step episodes).

``--ray [ADDRESS]`` runs the same grid on a Ray cluster instead, one task per run (see
:func:`run_pending_on_ray` and the README's "Running on a cluster").

Several ``compare.py`` processes may share a runs directory (say, one per core or machine on
a shared disk), locally or on Ray: each run is claimed with an advisory lock (``flock``) on a
``<run name>.lock`` file there, so two processes never train the same run, and a run another
process has recorded meanwhile is not recorded twice (``runs.jsonl`` is locked while a record
is checked and appended). The kernel releases a lock when its holder dies, on a shared disk
(NFS) once the holder's lease expires, so a retried or rerun task never waits for a dead one.

    python benchmarks/compare.py --algorithms cdc maddpg ippo-norm-adv --scenarios formation
    python benchmarks/compare.py --algorithms cdc-softmax cdc-mean cdc-knn cdc-mlp-critic

The rows of the committed tables are all recorded, so their commands find nothing to train
here. To rerun rows rather than read them, name a results folder of your own in
``TORCHRL_CDC_RESULTS``: the records, the runs' copies and ``report.py``'s pages go there, the
committed ones stay as they are, and only the runs recorded there count as done. Give a fresh
``--runs-dir`` too: a finished run found there is recorded as it is, not trained again.

    export TORCHRL_CDC_RESULTS=~/cdc_results
    python benchmarks/compare.py --algorithms cdc --scenarios formation --seeds 0 \
        --runs-dir ~/cdc_runs
    python benchmarks/report.py
"""

from __future__ import annotations

import argparse
import fcntl
import json
import os
import shlex
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed
from contextlib import contextmanager, nullcontext
from pathlib import Path

from common import (
    BASIC_SIZE,
    RECORDS,
    RESULTS,
    ROOT,
    DamagedRecords,
    clashing_flags,
    default_frames,
    parse_records,
    read_records,
    repository_path,
)

from torchrl_cdc.training.checkpoint import save_policy
from torchrl_cdc.training.cli import positive_int
from torchrl_cdc.training.run_lock import RunClaimed
from torchrl_cdc.training.run_lock import claim as claim_lock

# Written into a run that continues a shorter one (``--extend``), naming that run.
EXTENDED_FROM = "extended_from.txt"

# The stable-time grid before it became 0.2 (issue 19): the variants that name archived records
# (results/archive/runs_v3_*, _v4_*, _v5_*) carry it, so that they rerun what those runs trained.
EARLIER_GRID = ["--time-step", "0.05"]
# The paper's schedule, one update of batch 1024 after every 100 frames: CDC's default until it
# became four updates of 512 (issue 19), and still MADDPG's. The variants that name records made
# on it carry it.
PAPER_SCHEDULE = ["--frames-per-update", "100", "--batch-size", "1024"]
# CDC's default schedule (``CDC_SCHEDULE``) as flags, for the recipes that default to the paper's.
FOUR_UPDATES_OF_512 = ["--frames-per-update", "25", "--batch-size", "512"]

# What compare.py sets for every run, by which it names, places and records the run.
OWNED_FLAGS = ("--scenario", "--n-agents", "--seed", "--frames", "--out", "--resume")

# variant name -> (entry point, flags)
VARIANTS: dict[str, tuple[str, list[str]]] = {
    "cdc": ("train_cdc.py", []),
    "maddpg": ("train_baseline.py", ["--algorithm", "maddpg"]),
    "ippo": ("train_baseline.py", ["--algorithm", "ippo"]),
    # A probe of the baseline, not a paper ablation: IPPO with normalised advantages.
    "ippo-norm-adv": ("train_baseline.py", ["--algorithm", "ippo", "--normalize-advantage"]),
    # MADDPG on CDC's schedule (four updates of 512 per 100 frames), so that CDC is not compared
    # only against a baseline held to the paper's update rate.
    "maddpg-4-updates-of-512-per-100-frames": (
        "train_baseline.py",
        ["--algorithm", "maddpg", *FOUR_UPDATES_OF_512],
    ),
    # CDC's heat-kernel attention as the communication layer of IPPO's policy (a reuse of the
    # module, not a paper baseline); its grid: --algorithms ippo ippo-heat-kernel --frames 500000.
    "ippo-heat-kernel": ("train_baseline.py", ["--algorithm", "ippo_heat_kernel"]),
    "cdc-softmax": ("train_cdc.py", ["--weighting", "softmax"]),
    "cdc-mean": ("train_cdc.py", ["--weighting", "mean"]),
    "cdc-knn": ("train_cdc.py", ["--weighting", "knn"]),
    "cdc-self": ("train_cdc.py", ["--weighting", "self"]),
    "cdc-mlp-critic": ("train_cdc.py", ["--critic", "mlp"]),
    "cdc-directed": ("train_cdc.py", ["--directed-messages"]),
    "cdc-own-obs": ("train_cdc.py", ["--policy-sees-observation"]),
    "cdc-integer-times": ("train_cdc.py", ["--time-step", "1.0"]),
    # A probe, not a paper ablation: the paper does not say whether it clips gradients.
    "cdc-no-grad-clip": ("train_cdc.py", ["--max-grad-norm", "inf"]),
    # A probe, not a paper ablation: Formation and Line without agent-agent collisions.
    "cdc-no-collisions": ("train_cdc.py", ["--scenario-kwarg", "collisions=False"]),
    **{
        f"cdc-delta{delta}": ("train_cdc.py", ["--delta", str(delta)])
        for delta in (0.01, 0.025, 0.075, 0.1)
    },
    # The learning-efficiency screen (benchmarks/screen.py), each one change from the defaults.
    "cdc-deep-phis": ("train_cdc.py", ["--strength-hidden-sizes", "64,64"]),
    "cdc-raw-critic-input": ("train_cdc.py", ["--no-critic-encoder"]),
    "cdc-tanh-q-head": ("train_cdc.py", ["--critic-head-sizes", "64"]),
    # The defaults before issue 19's shapes and schedule: what the archived v3 records ran.
    "cdc-paper-shapes": (
        "train_cdc.py",
        ["--strength-hidden-sizes", "64,64", "--no-critic-encoder", "--critic-head-sizes", "64"]
        + ["--steps-per-batch", "10", *EARLIER_GRID, *PAPER_SCHEDULE],
    ),
    "cdc-time-step0.01": ("train_cdc.py", ["--time-step", "0.01"]),
    # The defaults before the 0.2 grid and four updates of 512: what the archived v5 records ran.
    "cdc-time-step0.05": ("train_cdc.py", [*EARLIER_GRID, *PAPER_SCHEDULE]),
    "cdc-10-updates-per-1000-frames": (
        "train_cdc.py",
        ["--steps-per-batch", "10", *EARLIER_GRID, *PAPER_SCHEDULE],
    ),
    "cdc-grad-clip0.5": ("train_cdc.py", ["--max-grad-norm", "0.5"]),
    "cdc-2-updates-per-100-frames": (
        "train_cdc.py",
        ["--frames-per-update", "50", "--batch-size", "1024"],
    ),
    # Twice the updates at the paper's samples per frame: each of the two updates draws half
    # the paper's batch, so an update costs about half and the run about the defaults' time.
    "cdc-2-updates-of-512-per-100-frames": (
        "train_cdc.py",
        ["--frames-per-update", "50", "--batch-size", "512"],
    ),
    "cdc-actor-lr3e-4": ("train_cdc.py", ["--lr-actor", "3e-4"]),
    # Two updates per 100 frames also move the target networks twice as far per frame.
    "cdc-tau0.02": ("train_cdc.py", ["--tau", "0.02"]),
    "cdc-2x-lr": ("train_cdc.py", ["--lr-actor", "2e-4", "--lr-critic", "2e-3"]),
    # The two Line winners of groups d and f together.
    "cdc-own-obs-2-updates-per-100-frames": (
        "train_cdc.py",
        ["--policy-sees-observation", "--frames-per-update", "50", "--batch-size", "1024"],
    ),
    "cdc-2x-lr-2-updates-per-100-frames": (
        "train_cdc.py",
        ["--lr-actor", "2e-4", "--lr-critic", "2e-3", "--frames-per-update", "50"]
        + ["--batch-size", "1024"],
    ),
    # Throughput, not a screen candidate: the learning check of TrainConfig.precision.
    "cdc-bfloat16": ("train_cdc.py", ["--precision", "bfloat16"]),
    "cdc-no-action-penalty": ("train_cdc.py", ["--action-penalty", "0"]),
    "cdc-sigma-anneal0.1": ("train_cdc.py", ["--sigma-end", "0.1"]),
    "cdc-terminate-on-success": (
        "train_cdc.py",
        ["--scenario-kwarg", "terminate_on_success=True"],
    ),
    "cdc-discrete": ("train_cdc.py", ["--actions", "discrete"]),
    **{
        f"cdc-action-penalty{weight}": ("train_cdc.py", ["--action-penalty", str(weight)])
        for weight in (0.1, 0.3)
    },
    "cdc-directed-action-penalty0.3": (
        "train_cdc.py",
        ["--directed-messages", "--action-penalty", "0.3"],
    ),
    # Line: the kernel keeps only ~0.31 of an agent's own message (0.95 with the earlier 0.05
    # grid; connectivity_*.json), and Line's slot needs the agent's own position precisely.
    "cdc-directed-own-obs": (
        "train_cdc.py",
        ["--directed-messages", "--policy-sees-observation"],
    ),
    # A diagnostic, not a candidate default: directed messages under the global average, whose
    # equal weights let an agent count the senders ahead of it exactly.
    "cdc-mean-directed": ("train_cdc.py", ["--weighting", "mean", "--directed-messages"]),
}
# Screen rows measured on the 0.05 grid, one change from the defaults of their time: their
# records are archived (results/archive/runs_v5_*), and these names rerun them.
EARLIER_GRID_ROWS = (
    "cdc-directed",
    "cdc-discrete",
    "cdc-action-penalty0.1",
    "cdc-action-penalty0.3",
    "cdc-directed-action-penalty0.3",
)
# Screen rows measured with 10 updates per 1,000 frames (and the 0.05 grid unless they set
# another), the schedule before the current one: archived in results/archive/runs_v4_*. The
# global average reads no grid (its archived commands' --time-step 0.05 had no effect).
EARLIER_SCHEDULE = {
    "cdc-mean": VARIANTS["cdc-mean"][1],
    "cdc-time-step0.2": ["--time-step", "0.2"],
    "cdc-sigma-anneal0.1": [*VARIANTS["cdc-sigma-anneal0.1"][1], *EARLIER_GRID],
}
# Rows measured on the paper's schedule (one update of 1024 per 100 frames), the defaults' until
# issue 19's four updates of 512: `{name}-paper-schedule` reruns them.
PAPER_SCHEDULE_ROWS = (
    "cdc",
    "cdc-mean",
    "cdc-softmax",
    "cdc-directed",
    "cdc-own-obs",
    "cdc-directed-own-obs",
    "cdc-mean-directed",
    "cdc-terminate-on-success",
    "cdc-actor-lr3e-4",
    "cdc-2x-lr",
    "cdc-bfloat16",
)
VARIANTS.update(
    {
        f"{name}-time-step0.05": (
            "train_cdc.py",
            [*VARIANTS[name][1], *EARLIER_GRID, *PAPER_SCHEDULE],
        )
        for name in EARLIER_GRID_ROWS
    }
)
VARIANTS.update(
    {
        f"{name}-10-per-1000": (
            "train_cdc.py",
            [*flags, "--steps-per-batch", "10", *PAPER_SCHEDULE],
        )
        for name, flags in EARLIER_SCHEDULE.items()
    }
)
VARIANTS.update(
    {
        f"{name}-paper-schedule": ("train_cdc.py", [*VARIANTS[name][1], *PAPER_SCHEDULE])
        for name in PAPER_SCHEDULE_ROWS
    }
)


def run_name(
    variant: str, scenario: str, n_agents: int, seed: int, frames: int | None = None
) -> str:
    """``cdc_formation_N4_s0``; a budget other than the protocol's is part of the name."""
    name = f"{variant}_{scenario}_N{n_agents}_s{seed}"
    if frames is not None and frames != default_frames(scenario, n_agents):
        name += f"_f{frames}"
    return name


def load_records() -> list[dict]:
    return read_records(RECORDS)


def recorded() -> set[str]:
    return {record["run"] for record in load_records()}


class TrainerKilled(RuntimeError):
    """The trainer was killed by a signal (the OOM killer, say): worth a retry, which resumes."""


class FlagsDiffer(ValueError):
    """The run directory holds a run started with other flags."""


@contextmanager
def claim(runs_dir: Path, name: str) -> Iterator[None]:
    """Hold :func:`~torchrl_cdc.training.run_lock.claim` on ``runs_dir/<name>.lock`` while
    training ``name``."""
    with claim_lock(runs_dir / f"{name}.lock", name):
        yield


def run_one(
    variant: str,
    scenario: str,
    n_agents: int,
    seed: int,
    frames: int,
    runs_dir: Path,
    extra: list[str],
    extend: bool = False,
    threads: int | None = None,
) -> dict:
    """Train (or resume) one run to ``frames`` unless it has finished, and return its record.

    ``threads`` caps the run's torch/OpenMP threads (``OMP_NUM_THREADS``), for parallel jobs.
    """
    trained = train_run(variant, scenario, n_agents, seed, frames, runs_dir, extra, extend, threads)
    return make_record(trained, variant, scenario, n_agents, seed, frames, extra)


def train_run(
    variant: str,
    scenario: str,
    n_agents: int,
    seed: int,
    frames: int,
    runs_dir: Path,
    extra: list[str],
    extend: bool = False,
    threads: int | None = None,
    output: Path | None = None,
) -> dict:
    """Train or resume the run in ``runs_dir/<name>`` until it has an ``eval.json``.

    What both backends run, each under the run's lock (:func:`run_claimed` for the local
    thread pool, :func:`train_claimed` for a Ray task, which may be retried after its worker
    or trainer died, and then resumes from the run's last checkpoint). The trainer's output
    goes to ``output`` when given (Ray's workers keep it from the driver). Returns where the
    run is and how it was trained, for :func:`make_record`.
    """
    script, _ = VARIANTS[variant]
    name = run_name(variant, scenario, n_agents, seed, frames)
    out = Path(runs_dir) / name
    if extend and not out.exists():
        shorter = _longest_shorter_run(Path(runs_dir), variant, scenario, n_agents, seed, frames)
        if shorter is not None:
            _start_from_shorter_run(shorter, out, frames)
    extended_from = _extended_from(out)
    command = training_command(variant, scenario, n_agents, seed, frames, extra)
    _check_same_flags(out, command)
    if (out / "config.json").exists() and not (out / "eval.json").exists():
        command = [
            sys.executable,
            str(ROOT / "examples" / script),
            "--resume",
            repository_path(out),
        ]
        command += ["--frames", str(frames), "--no-progress-bar"]
    else:
        command += ["--out", repository_path(out)]
    start = time.time()
    if not (out / "eval.json").exists():
        environment = dict(os.environ)
        if threads is not None:
            environment["OMP_NUM_THREADS"] = str(threads)
        with open(output, "a") if output is not None else nullcontext() as log:
            try:
                subprocess.run(
                    command,
                    check=True,
                    cwd=ROOT,
                    env=environment,
                    preexec_fn=_die_with_parent,
                    stdout=log,
                    stderr=subprocess.STDOUT if log is not None else None,
                )
            except subprocess.CalledProcessError as error:
                if error.returncode < 0:
                    raise TrainerKilled(
                        f"{name}: the trainer was killed by signal {-error.returncode}"
                    ) from error
                raise
    return {
        "run": name,
        "out": str(out),
        "command": command,
        "extended_from": extended_from,
        "wall_seconds": round(time.time() - start, 1),
    }


def training_command(
    variant: str, scenario: str, n_agents: int, seed: int, frames: int, extra: list[str]
) -> list[str]:
    """The command that starts the run from scratch (a started one is resumed instead)."""
    script, flags = VARIANTS[variant]
    return [
        sys.executable,
        str(ROOT / "examples" / script),
        *flags,
        *("--scenario", scenario, "--n-agents", str(n_agents), "--seed", str(seed)),
        *("--frames", str(frames), "--no-progress-bar"),
        *extra,
    ]


def check_pending_flags(
    pending: Sequence[tuple[str, str, int, int, int]], runs_dir: Path, extra: list[str]
) -> None:
    """Refuse the grid, before anything trains, if a pending run's folder holds a run started
    with other flags (:func:`_check_same_flags`)."""
    for run in pending:
        _check_same_flags(Path(runs_dir) / run_name(*run), training_command(*run, extra))


def _claimed(run: tuple[str, str, int, int, int], runs_dir: Path, work: Callable[[], dict]):
    """``work()`` under the run's lock; ``None`` if another process recorded the run meanwhile.

    Raises :class:`RunClaimed` while another process trains it.
    """
    name = run_name(*run)
    with claim(Path(runs_dir), name):
        return None if name in recorded() else work()


def train_claimed(
    run: tuple[str, str, int, int, int],
    runs_dir: Path,
    extra: list[str],
    extend: bool,
    threads: int | None,
    output: Path | None = None,
) -> dict | None:
    """A Ray task: :func:`train_run` under the run's lock (the driver makes the record)."""
    return _claimed(
        run, runs_dir, lambda: train_run(*run, runs_dir, extra, extend, threads, output)
    )


def _run_flags(command: Sequence[str]) -> list[str]:
    """A training command as its script's name and flags, less the two that a continued run
    changes (``--frames`` and ``--out``) and the progress bar."""
    script, *argv = command
    flags = [Path(script).name]
    tokens = iter(argv)
    for token in tokens:
        if token in ("--frames", "--out"):
            next(tokens, None)
        elif token != "--no-progress-bar":
            flags.append(token)
    return flags


def _check_same_flags(out: Path, command: Sequence[str]) -> None:
    """Refuse to reuse or resume a run that was started with other flags.

    A run's name says its variant, task, size, seed and budget, not the flags given after
    ``--``: without this check ``compare.py … -- --lr-actor 3e-4`` would silently take a run
    trained without them (or resume it with them) as its own.
    """
    config = out / "config.json"
    if not config.is_file():
        return
    started = shlex.split(json.loads(config.read_text()).get("command", ""))
    if started and _run_flags(started) != _run_flags(command[1:]):
        raise FlagsDiffer(
            f"{out} was started as {shlex.join(_run_flags(started))!r}, not "
            f"{shlex.join(_run_flags(command[1:]))!r}: pass another --runs-dir, or move that run "
            "away to train it again"
        )


def _die_with_parent() -> None:
    """Linux: the trainer is killed with the process that started it (a Ray worker, say), so a
    retried task never finds the previous attempt still writing to the same run directory."""
    if sys.platform.startswith("linux"):
        import ctypes
        import signal

        pr_set_pdeathsig = 1
        ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, signal.SIGKILL)


def make_record(
    trained: dict,
    variant: str,
    scenario: str,
    n_agents: int,
    seed: int,
    frames: int,
    extra: list[str],
) -> dict:
    """Copy a finished run's artefacts to ``RESULTS / "runs"`` and build its record."""
    name, out = trained["run"], Path(trained["out"])
    if not (out / "eval.json").is_file():
        raise FileNotFoundError(f"{name}: the trainer exited without writing {out / 'eval.json'}")
    extended_from = trained["extended_from"]
    report = json.loads((out / "eval.json").read_text())
    saved = RESULTS / "runs" / name
    saved.mkdir(parents=True, exist_ok=True)
    for artefact in ("eval.json", "curves.csv", "learning_curve.png", "config.json"):
        if (out / artefact).exists():
            shutil.copy2(out / artefact, saved / artefact)
    if (out / "checkpoints" / "best.pt").is_file():
        # The evaluated policy's weights, so that the results copy stays loadable (evaluation,
        # analyses, team-size transfer) after the runs folder is gone.
        save_policy(out / "checkpoints" / "best.pt", saved / "checkpoints" / "best.pt")
    return {
        "run": name,
        "variant": variant,
        "algorithm": report["algorithm"],
        "scenario": scenario,
        "n_agents": n_agents,
        "seed": seed,
        "frames": report["frames"],
        "wall_seconds": trained["wall_seconds"],
        "train_seconds": report["train_seconds"],
        "frames_per_second": report["frames_per_second"],
        "code_version": report["code_version"],
        "metrics": report["metrics"],
        "primary_metric": report["primary_metric"],
        # What it trained, not what was asked: a finished run of another budget found in the
        # runs folder is recorded as what it is.
        "protocol_budget": report["frames"] == default_frames(scenario, n_agents),
        "extended_from": extended_from,
        "reproduce": shlex.join(
            [
                "python",
                "benchmarks/compare.py",
                *("--algorithms", variant, "--scenarios", scenario),
                *("--n-agents", str(n_agents), "--seeds", str(seed), "--frames", str(frames)),
                *(["--extend"] if extended_from else []),
                *(["--", *extra] if extra else []),
            ]
        ),
        "command": shlex.join(["python", *map(repository_path, trained["command"][1:])]),
        **_started_with(trained["command"], report),
    }


def _started_with(command: Sequence[str], report: dict) -> dict:
    """A resumed run's record keeps the command that started it beside the ``--resume`` one that
    finished it (which names the run directory, not the flags)."""
    if "--resume" not in command or "command" not in report:
        return {}
    script, *flags = shlex.split(report["command"])
    return {
        "started_with": shlex.join(["python", repository_path(ROOT / "examples" / script), *flags])
    }


def _finished_frames(run_dir: Path) -> int | None:
    """The frames of a finished run that can be continued (``eval.json`` and ``last.pt``)."""
    report = run_dir / "eval.json"
    if not report.is_file() or not (run_dir / "checkpoints" / "last.pt").is_file():
        return None
    return json.loads(report.read_text())["frames"]


def _longest_shorter_run(
    runs_dir: Path, variant: str, scenario: str, n_agents: int, seed: int, frames: int
) -> Path | None:
    """The finished run of the same variant, task and seed with the most frames below ``frames``.

    Any budget counts: the protocol's (``cdc_line_N4_s0``) or another (``…_f1500000``, a
    screen run), so that a screened candidate continues to the full budget.
    """
    base = run_name(variant, scenario, n_agents, seed)
    done = {run: _finished_frames(run) for run in [runs_dir / base, *runs_dir.glob(f"{base}_f*")]}
    shorter = {run: n for run, n in done.items() if n is not None and n < frames}
    return max(shorter, key=shorter.get) if shorter else None


def _start_from_shorter_run(shorter: Path, out: Path, frames: int) -> str | None:
    """Copy a finished run with a smaller budget to ``out``, to be resumed up to ``frames``.

    Nothing in the recipes depends on the total budget (constant exploration noise, no learning
    rate schedule), so continuing a finished run is the same experiment as a longer one, at the
    cost of only the extra frames. The shorter run is left untouched.
    """
    done = _finished_frames(shorter)
    if done is None or done >= frames:
        return None
    # Built aside and renamed into place, so that an interruption never leaves ``out`` holding
    # the shorter run's eval.json (which would then pass for the longer run's result).
    partial = out.with_name(out.name + ".partial")
    shutil.rmtree(partial, ignore_errors=True)
    shutil.copytree(shorter, partial)
    (partial / "eval.json").unlink()
    (partial / EXTENDED_FROM).write_text(shorter.name)
    partial.rename(out)
    print(f"{out.name}: continuing {shorter.name} from {done:,} to {frames:,} frames")
    return shorter.name


def _extended_from(out: Path) -> str | None:
    """The shorter run that ``out`` continues, if any: read back when an interrupted extension
    is resumed, so that its record still says where it started and its command has ``--extend``."""
    marker = out / EXTENDED_FROM
    return marker.read_text().strip() if marker.is_file() else None


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--algorithms",
        nargs="+",
        default=["cdc", "maddpg", "ippo-norm-adv"],
        choices=sorted(VARIANTS),
    )
    parser.add_argument(
        "--scenarios", nargs="+", default=list(BASIC_SIZE), choices=list(BASIC_SIZE)
    )
    parser.add_argument(
        "--n-agents",
        nargs="+",
        type=positive_int,
        default=None,
        help="team sizes (default: each scenario's basic size)",
    )
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument(
        "--frames", type=positive_int, default=None, help="override the protocol's budget"
    )
    parser.add_argument(
        "--extend",
        action="store_true",
        help="continue the longest finished run of the same variant, task, size and seed with "
        "fewer frames (any budget, screen runs included) instead of starting from scratch",
    )
    parser.add_argument("--runs-dir", type=Path, default=ROOT / "runs" / "compare")
    parser.add_argument(
        "--jobs",
        type=int,
        default=1,
        help="runs trained at once; each then gets OMP_NUM_THREADS = CPU count // jobs",
    )
    parser.add_argument(
        "--ray",
        nargs="?",
        const="",
        default=None,
        metavar="ADDRESS",
        help="run every run as a Ray task: on the cluster at ADDRESS (e.g. ray://head:10001 or "
        "auto), or without ADDRESS on RAY_ADDRESS's cluster or a new local Ray",
    )
    parser.add_argument(
        "--cpus-per-run",
        type=int,
        default=1,
        help="with --ray: CPUs each run reserves, and its OMP_NUM_THREADS",
    )
    parser.add_argument("--dry-run", action="store_true", help="list the pending runs and stop")
    parser.add_argument("extra", nargs=argparse.REMAINDER, help="after --: flags for every run")
    args = parser.parse_args(argv)
    if args.runs_dir.exists() and not args.runs_dir.is_dir():
        parser.error(f"--runs-dir {args.runs_dir} is a file, not a folder")
    args.extra = args.extra[1:] if args.extra[:1] == ["--"] else args.extra
    owned = {*OWNED_FLAGS, *(f for v in args.algorithms for f in VARIANTS[v][1] if f[:2] == "--")}
    clash = clashing_flags(args.extra, owned)
    if clash:
        parser.error(
            f"{', '.join(clash)} after -- would override what compare.py sets for each run (its "
            "name and record would then describe another run): choose it with compare.py's own "
            "options, or give the setting a variant of its own in VARIANTS"
        )
    return args


def _recorded_extra(record: dict) -> list[str]:
    """The flags a recorded run was given after ``--`` (its ``reproduce`` command's tail; the
    first records, which predate it, were made without such flags)."""
    tokens = shlex.split(record.get("reproduce", ""))
    return tokens[tokens.index("--") + 1 :] if "--" in tokens else []


def pending_runs(args: argparse.Namespace) -> list[tuple[str, str, int, int, int]]:
    """The grid's runs not in ``runs.jsonl`` yet, as (variant, scenario, N, seed, frames).

    A run's name does not carry the flags given after ``--``, so a run recorded with other such
    flags is refused rather than taken as done.
    """
    done = {record["run"]: record for record in load_records()}
    pending = []
    for scenario in args.scenarios:
        sizes = args.n_agents or [BASIC_SIZE[scenario]]
        for n_agents in sizes:
            for variant in args.algorithms:
                for seed in args.seeds:
                    frames = args.frames or default_frames(scenario, n_agents)
                    name = run_name(variant, scenario, n_agents, seed, frames)
                    if name not in done:
                        pending.append((variant, scenario, n_agents, seed, frames))
                    elif _recorded_extra(done[name]) != args.extra:
                        raise SystemExit(
                            f"{name} is recorded as trained with "
                            f"{shlex.join(_recorded_extra(done[name])) or 'no flags'} after --, "
                            f"not {shlex.join(args.extra) or 'none'}: a run's name does not "
                            "carry these flags, so give them a variant of their own in VARIANTS"
                        )
    return pending


def main() -> None:
    args = parse_args()
    extra = args.extra
    try:
        pending = pending_runs(args)
    except DamagedRecords as error:
        raise SystemExit(str(error)) from None
    print(f"{len(pending)} pending runs")
    for variant, scenario, n_agents, seed, frames in pending:
        print(" ", run_name(variant, scenario, n_agents, seed, frames))
    if args.dry_run:
        return
    # absolute(), not resolve(): a runs folder linked into the checkout from elsewhere (one that
    # outlives a worktree) is still recorded as the repository-relative path it was given.
    runs_dir = args.runs_dir.absolute()
    try:
        check_pending_flags(pending, runs_dir, extra)
    except FlagsDiffer as error:
        raise SystemExit(str(error)) from None
    save_missing_policies(runs_dir)
    if args.ray is not None:
        failed = run_pending_on_ray(
            pending,
            runs_dir,
            extra,
            args.extend,
            args.ray or None,
            args.cpus_per_run,
        )
    else:
        failed = run_pending(pending, runs_dir, extra, args.extend, args.jobs)
    if failed:
        raise SystemExit(f"{len(failed)} runs failed (rerun to resume them): {', '.join(failed)}")


def save_missing_policies(runs_dir: Path) -> list[str]:
    """Give the results copies of recorded runs that lack one (collected before copies carried
    policies) the best policy of the same finished run in ``runs_dir``; returns their names.

    The run in ``runs_dir`` counts as the recorded one only if its final metrics are the
    record's."""
    saved = []
    for record in load_records():
        copy = RESULTS / "runs" / record["run"]
        run = runs_dir / record["run"]
        if (copy / "checkpoints" / "best.pt").is_file() or not (run / "eval.json").is_file():
            continue
        if json.loads((run / "eval.json").read_text())["metrics"] != record["metrics"]:
            continue
        if (run / "checkpoints" / "best.pt").is_file():
            save_policy(run / "checkpoints" / "best.pt", copy / "checkpoints" / "best.pt")
            saved.append(record["run"])
    if saved:
        print(f"saved the best policy of {len(saved)} recorded runs: {', '.join(saved)}")
    return saved


def run_claimed(
    run: tuple[str, str, int, int, int],
    runs_dir: Path,
    extra: list[str],
    extend: bool,
    threads: int | None,
) -> dict | None:
    """:func:`run_one` under the run's lock (:func:`_claimed`)."""
    return _claimed(
        run, runs_dir, lambda: run_one(*run, runs_dir, extra, extend=extend, threads=threads)
    )


def run_pending(
    pending: list[tuple[str, str, int, int, int]],
    runs_dir: Path,
    extra: list[str],
    extend: bool,
    jobs: int,
) -> list[str]:
    """Train the pending runs, ``jobs`` at a time; return the names of those that failed.

    Only this thread appends to ``runs.jsonl``, one line per finished run, so parallel jobs
    never interleave records. A failed run is reported and the others go on.
    """
    if jobs < 1:
        raise SystemExit(f"--jobs must be at least 1, got {jobs}")
    RESULTS.mkdir(parents=True, exist_ok=True)
    threads = max((os.cpu_count() or 1) // jobs, 1) if jobs > 1 else None
    failed: list[str] = []
    with ThreadPoolExecutor(max_workers=jobs) as pool:
        futures = {
            pool.submit(run_claimed, run, runs_dir, extra, extend, threads): run for run in pending
        }
        for future in as_completed(futures):
            _settle(run_name(*futures[future]), future.result, failed)
    return failed


def _settle(
    name: str, outcome: Callable[[], dict | None], failed: list[str], log: Path | None = None
) -> None:
    """Record one run's outcome: append its record, or say why there is none (claimed by
    another process, recorded by one, or failed, then with the last lines of its ``log``)."""
    try:
        record = outcome()
    except Exception as error:  # noqa: BLE001 - one failed run must not stop the grid
        cause = getattr(error, "cause", None) or error  # a Ray task's own exception
        if isinstance(cause, RunClaimed):
            print(f"skipped: {cause}")
            return
        where = "" if log is None else f"; trainer output in {log}{_tail(log)}"
        print(f"{name}: failed ({_describe(cause)}){where}")
        failed.append(name)
        return
    if record is None:
        print(f"{name}: already recorded by another process")
        return
    append_record(record)


def _describe(error: BaseException) -> str:
    if isinstance(error, subprocess.CalledProcessError):
        return f"exit status {error.returncode}"
    return f"{type(error).__name__}: {error}"


def _tail(path: Path, lines: int = 5) -> str:
    if not path.is_file():
        return ""
    return "".join(
        f"\n    {line}" for line in path.read_text(errors="replace").splitlines()[-lines:]
    )


def run_pending_on_ray(
    pending: list[tuple[str, str, int, int, int]],
    runs_dir: Path,
    extra: list[str],
    extend: bool,
    address: str | None,
    cpus_per_run: int = 1,
    max_retries: int = 3,
) -> list[str]:
    """Train the pending runs as Ray tasks; return the names of those that failed.

    Each task reserves ``cpus_per_run`` CPUs and runs its trainer with as many threads, under
    the run's lock (a second driver's task for a run being trained is skipped). A task whose
    worker or trainer dies (a node lost, a process killed) is retried up to ``max_retries``
    times and resumes from the run's last checkpoint, so ``runs_dir`` must be storage that
    every node sees at the same path. A run that fails by itself (a bad flag, a non-finite
    loss) is not retried. The driver alone copies artefacts and appends to ``runs.jsonl``. A run's
    trainer output goes to ``runs_dir/<name>.log``, whose last lines a failure prints.
    """
    try:
        import ray
    except ModuleNotFoundError:
        raise SystemExit('--ray needs Ray: pip install -e ".[ray]"') from None

    if cpus_per_run < 1:
        raise SystemExit(f"--cpus-per-run must be at least 1, got {cpus_per_run}")
    if not ray.is_initialized():
        ray.init(address=address, include_dashboard=False, log_to_driver=False)
    # By value, as a script's functions are: workers need not find these files to import them
    # (a task reads the records through common's parser).
    ray.cloudpickle.register_pickle_by_value(sys.modules["common"])
    if __name__ in sys.modules and __name__ != "__main__":
        ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    task = ray.remote(train_claimed).options(
        num_cpus=cpus_per_run, max_retries=max_retries, retry_exceptions=[TrainerKilled]
    )
    runs_dir = Path(runs_dir).absolute()
    futures = {
        task.remote(
            run, runs_dir, extra, extend, cpus_per_run, runs_dir / f"{run_name(*run)}.log"
        ): run
        for run in pending
    }
    failed: list[str] = []
    remaining = list(futures)
    while remaining:
        ready, remaining = ray.wait(remaining, num_returns=1)
        run = futures[ready[0]]
        name = run_name(*run)

        def outcome(done=ready[0], run=run) -> dict | None:
            trained = ray.get(done)
            return None if trained is None else make_record(trained, *run, extra)

        _settle(name, outcome, failed, log=runs_dir / f"{name}.log")
    return failed


def append_record(record: dict) -> bool:
    """Append one line to ``runs.jsonl`` unless the run is in it already; the check and the
    write hold an exclusive lock on the file, so that two drivers never record a run twice."""
    RECORDS.parent.mkdir(parents=True, exist_ok=True)
    with RECORDS.open("a+") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        handle.seek(0)
        if any(done["run"] == record["run"] for done in parse_records(handle.read(), RECORDS)):
            print(f"{record['run']}: already recorded by another process")
            return False
        handle.write(json.dumps(record) + "\n")
    metric = record["primary_metric"]
    print(f"{record['run']}: {metric} = {record['metrics'][metric]}")
    return True


if __name__ == "__main__":
    main()

"""Shared helpers for benchmark scripts: machine description, code version, result files."""

from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import sys
from collections.abc import Callable
from importlib.metadata import version
from pathlib import Path
from typing import Any

import torch

from torchrl_cdc.envs import SCENARIO_CLASSES
from torchrl_cdc.training.checkpoint import save_text
from torchrl_cdc.training.cli import output_file, run_directory
from torchrl_cdc.training.loggers import read_curves

# This checkout; committed results name the paths inside it relative to it.
ROOT = Path(__file__).resolve().parents[1]
# This repository's results, as committed.
COMMITTED_RESULTS = Path(__file__).resolve().parent / "results"
RESULTS_VARIABLE = "TORCHRL_CDC_RESULTS"


def results_folder() -> Path:
    """Where the scripts read and write results: the committed ones, or the folder that
    ``TORCHRL_CDC_RESULTS`` names. A folder of one's own is how to rerun a row of the tables
    instead of reading it: ``compare.py`` skips only the runs recorded where it records."""
    chosen = os.environ.get(RESULTS_VARIABLE)
    if not chosen:
        return COMMITTED_RESULTS
    folder = Path(chosen).expanduser().absolute()
    if folder.exists() and not folder.is_dir():
        raise SystemExit(f"{RESULTS_VARIABLE}={chosen} is a file, not a folder")
    return folder


RESULTS = results_folder()
# One line per finished grid run, appended by compare.py and read by report.py.
RECORDS = RESULTS / "runs.jsonl"


BASIC_SIZE = {"navigation": 3, "formation": 4, "line": 4, "pack": 4}
# The paper's scalable versions (Table 1): ten agents, eight on Pack.
SCALABLE_SIZE = {"navigation": 10, "formation": 10, "line": 10, "pack": 8}
# The paper's training episodes (Section 4.2): 50,000 for the basic Formation, Line and Pack,
# 100,000 for the basic Navigation, 30,000 for every scalable version.
BASIC_EPISODES = {"navigation": 100_000, "formation": 50_000, "line": 50_000, "pack": 50_000}
SCALABLE_EPISODES = 30_000


def default_frames(scenario: str, n_agents: int) -> int:
    """The paper's budget in frames: its episodes times the task's horizon (25 steps on
    Navigation, 50 elsewhere), so 2.5M at the basic sizes, 1.5M at the scalable ones and 750k
    for Navigation N = 10."""
    basic = n_agents <= BASIC_SIZE[scenario]
    episodes = BASIC_EPISODES[scenario] if basic else SCALABLE_EPISODES
    return episodes * SCENARIO_CLASSES[scenario].horizon


def clashing_flags(extra: list[str], owned: set[str]) -> list[str]:
    """The flags among ``extra`` that set one of the ``owned`` flags, in any of the forms
    argparse takes: ``--flag value``, ``--flag=value``, or a boolean's ``--no-flag``/``--flag``."""

    def toggled(flag: str) -> str:
        return "--" + flag[5:] if flag.startswith("--no-") else "--no-" + flag[2:]

    given = {token.partition("=")[0] for token in extra if token.startswith("--")}
    return sorted(flag for flag in given if flag in owned or toggled(flag) in owned)


class DamagedRecords(ValueError):
    """A line of a ``runs.jsonl`` is not a run's record. A ``ValueError``, so that a grid's
    worker reports it as that run's failure; the scripts' entry points exit with it."""


def eval_curve(curves_csv: Path, column: str = "eval/reward") -> dict[int, float]:
    """``{frames: value}`` of ``column`` at a run's greedy evaluations in its ``curves.csv``, in
    the order logged (evaluations without that column are left out)."""
    return {
        int(row["frames"]): float(row[column])
        for row in read_curves(curves_csv)
        if row["phase"] == "eval" and row.get(column)
    }


def read_records(path: Path) -> list[dict]:
    """The records of a ``runs.jsonl``, one JSON object per line; none if it does not exist."""
    return parse_records(path.read_text(), path) if path.exists() else []


def parse_records(text: str, path: Path) -> list[dict]:
    """The records in ``text``, read from ``path``; a damaged line is named, not skipped."""
    records = []
    for number, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
        except json.JSONDecodeError as error:
            raise DamagedRecords(f"{path} line {number} is not a JSON record ({error})") from None
        if not isinstance(record, dict) or "run" not in record:
            raise DamagedRecords(f'{path} line {number} is not a run\'s record (no "run" in it)')
        records.append(record)
    return records


def cpu_model() -> str | None:
    """The CPU's name from ``/proc/cpuinfo`` (Linux), else ``None``."""
    try:
        with open("/proc/cpuinfo") as handle:
            for line in handle:
                if line.startswith("model name"):
                    return line.partition(":")[2].strip()
    except OSError:
        pass
    return None


def machine() -> dict[str, Any]:
    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        # Timings move with the CPU (bfloat16 is several times slower without native support).
        "cpu_model": cpu_model(),
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "torchrl": version("torchrl"),
        "vmas": version("vmas"),
        "torch_threads": torch.get_num_threads(),
        "cuda": torch.cuda.get_device_name() if torch.cuda.is_available() else None,
        "load_average_at_end": os.getloadavg(),
    }


def repository_path(argument: str | Path) -> str:
    """An absolute path inside this checkout as relative to it; any other argument as given.

    Results are committed, so they never name where this machine keeps the checkout.
    """
    flag, equals, value = str(argument).rpartition("=")
    if equals and flag.startswith("--"):  # --out=/checkout/benchmarks/results/x.json
        return f"{flag}={repository_path(value)}"
    path = Path(argument)
    if path.is_absolute() and path.is_relative_to(ROOT):
        return path.relative_to(ROOT).as_posix()
    return str(argument)


def command() -> str:
    return shlex.join(["python", *map(repository_path, sys.argv)])


def script_command(script: str, argv: list[str] | None) -> str:
    """The command line of ``benchmarks/<script>`` run with ``argv`` (its own if None), as
    recorded: also right when a test or another script calls its ``main(argv)``."""
    arguments = sys.argv[1:] if argv is None else argv
    return shlex.join(["python", f"benchmarks/{script}", *map(repository_path, arguments)])


def write_result(name: str | Path, payload: dict[str, Any]) -> Path:
    """Write ``payload`` with the command, code version and machine to ``RESULTS / name``.

    An absolute ``name`` is used as is.
    """
    from torchrl_cdc.training.trainer import code_version

    path = RESULTS / name
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "command": command(),
        "code_version": code_version(),
        "machine": machine(),
        **payload,
    }
    save_text(path, json.dumps(payload, indent=2) + "\n")
    return path


_json_file = output_file(".json")


def result_file(text: str) -> Path:
    """``--output`` of the scripts that write one JSON result: a name in the results folder
    (where :func:`write_result` puts it) or an absolute path, refused before the work starts."""
    return _json_file(str(RESULTS / text))


def json_path(text: str) -> Path:
    """``--out`` of the scripts that write a JSON result and its Markdown page beside it: a
    ``.md`` there without the ``.json`` is not an earlier result's page, and is not replaced."""
    path = _json_file(text)
    page = path.with_suffix(".md")
    if page.exists() and not path.exists():
        raise argparse.ArgumentTypeError(
            f"{page} exists and is not the page of a result {path.name} (which this script "
            "would replace): choose another --out"
        )
    return path


def write_page(result: Path, text: str) -> Path:
    """The Markdown page of the JSON ``result``, beside it (atomically); returns its path."""
    page = result.with_suffix(".md")
    save_text(page, text)
    return page


def per_run_report(
    argv: list[str] | None,
    *,
    description: str,
    script: str,
    out_name: str,
    episodes: int,
    row_of: Callable[[Path, int, str], dict[str, Any]],
    table: Callable[[list[dict]], str],
    header: str,
    checkpoint_help: str = (
        "the checkpoint measured in each run, or a pattern ('policy_*.pt': every policy "
        "kept at an evaluation, one row each in name order, which is frame order)"
    ),
) -> list[dict]:
    """The ``RUN_DIR ... [--episodes E] [--out PATH]`` scripts: one row per run directory
    (``argv`` None: the command line's).

    ``row_of(run_dir, episodes, checkpoint)`` measures one checkpoint of a run (a
    ``ValueError`` is reported as a usage error); ``--checkpoint`` names it (``best.pt``) or,
    as a pattern such as ``'policy_*.pt'``, every matching checkpoint of each run, one row
    each in name (frame) order (``checkpoint_help`` says which a script takes). Writes the
    JSON (command, code version, episodes, rows) and, beside it, a Markdown page of
    ``header``, the command and ``table(rows)``.
    """
    parser = argparse.ArgumentParser(
        description=description, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("run_dirs", type=run_directory, nargs="+", metavar="RUN_DIR")
    parser.add_argument("--episodes", type=int, default=episodes)
    parser.add_argument("--out", type=json_path, default=RESULTS / out_name)
    parser.add_argument(
        "--checkpoint",
        default="best.pt",
        help=checkpoint_help,
    )
    args = parser.parse_args(argv)
    run_command = script_command(script, argv)
    rows = []
    for run_dir in args.run_dirs:
        names = [args.checkpoint]
        if set(args.checkpoint) & set("*?["):  # a pattern: every matching checkpoint
            names = sorted(path.name for path in (run_dir / "checkpoints").glob(args.checkpoint))
            if not names:
                parser.error(f"{run_dir}: no checkpoint matches {args.checkpoint!r}")
        for name in names:
            try:
                rows.append(row_of(run_dir, args.episodes, name))
            except (ValueError, FileNotFoundError) as error:
                parser.error(f"{run_dir}: {error}")
            print(table(rows[-1:]), end="")
    path = write_result(
        args.out.resolve(), {"command": run_command, "episodes": args.episodes, "runs": rows}
    )
    page = write_page(path, f"{header}\n\n    {run_command}\n\n{table(rows)}")
    print(f"wrote {path} and {page}")
    return rows

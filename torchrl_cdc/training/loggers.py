"""Loggers: TorchRL's CSV (default), TensorBoard and wandb, plus the run's own curve file.

wandb never needs the network: it runs offline unless the user sets ``WANDB_MODE=online``.

A resumed run goes back to its checkpoint's frame, so what was logged after that frame is
dropped where the logger allows it (:func:`truncate_logs`): ``curves.csv`` and the CSV logger's
files are cut, and TensorBoard purges the later events (``purge_step``). A wandb run cannot be
edited: the resumed process logs into a new (offline) wandb run.
"""

from __future__ import annotations

import csv
import importlib.util
import os
from pathlib import Path
from typing import Any

from torchrl.record.loggers import CSVLogger, Logger, TensorboardLogger

from torchrl_cdc.training.checkpoint import replaced_atomically

_BACKENDS = {"tensorboard": "tensorboard", "wandb": "wandb"}


def check_logger_available(kind: str) -> None:
    """Raise a ValueError with the install hint if ``kind``'s package is missing, so a run
    can refuse it before creating its folder."""
    module = _BACKENDS.get(kind)
    if module is not None and importlib.util.find_spec(module) is None:
        raise ValueError(f"--logger {kind} needs {module}: pip install 'torchrl-cdc[logging]'")


def make_logger(
    kind: str,
    out_dir: Path,
    exp_name: str,
    project: str,
    config: dict,
    resume_step: int | None = None,
) -> Logger | None:
    if kind == "none":
        return None
    if kind == "csv":
        return CSVLogger(exp_name=exp_name, log_dir=str(out_dir / "logs"))
    check_logger_available(kind)
    if kind == "tensorboard":
        return ResumableTensorboardLogger(exp_name, str(out_dir / "logs"), resume_step)
    if kind == "wandb":
        from torchrl.record.loggers import WandbLogger

        offline = os.environ.get("WANDB_MODE", "offline") != "online"
        return WandbLogger(
            exp_name=exp_name,
            offline=offline,
            save_dir=str(out_dir),
            project=project,
            config=config,
            log_env_packages=False,
        )
    raise ValueError(f"unknown logger {kind!r}")


class ResumableTensorboardLogger(TensorboardLogger):
    """TensorBoard's own ``purge_step`` drops the events a killed run logged past its checkpoint."""

    def __init__(self, exp_name: str, log_dir: str, resume_step: int | None = None) -> None:
        self.resume_step = resume_step  # read by _create_experiment, which the base calls
        super().__init__(exp_name=exp_name, log_dir=log_dir)

    def _create_experiment(self):
        from torch.utils.tensorboard import SummaryWriter

        purge_step = None if self.resume_step is None else self.resume_step + 1
        return SummaryWriter(
            log_dir=os.path.join(self.log_dir, self.exp_name), purge_step=purge_step
        )


def truncate_logs(out_dir: Path, frames: int) -> None:
    """Drop every row logged after ``frames`` from ``curves.csv`` and the CSV logger's files."""
    curves = out_dir / "curves.csv"
    if curves.is_file():
        with curves.open(newline="") as handle:
            reader = csv.DictReader(handle)
            fieldnames = reader.fieldnames
            rows = [row for row in reader if int(row["frames"]) <= frames]
        if fieldnames is not None:
            _atomic_write_rows(curves, fieldnames, rows)
    for scalars in (out_dir / "logs").glob("*/scalars/**/*.csv"):
        lines = scalars.read_text().splitlines(keepends=True)
        kept = [line for line in lines if int(line.split(",", 1)[0]) <= frames]
        if len(kept) != len(lines):
            with replaced_atomically(scalars) as tmp:
                tmp.write_text("".join(kept))


def _atomic_write_rows(path: Path, fieldnames: list[str], rows: list[dict[str, Any]]) -> None:
    with replaced_atomically(path) as tmp, tmp.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames)
        writer.writeheader()
        writer.writerows(rows)


class CurveWriter:
    """Appends rows of ``phase, frames, metric...`` to one CSV; survives resume."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.fieldnames: list[str] | None = None
        if path.exists():
            with path.open() as handle:
                self.fieldnames = next(csv.reader(handle), None)

    def write(self, row: dict[str, Any]) -> None:
        if self.fieldnames is None:
            self.fieldnames = list(row)
            with self.path.open("w", newline="") as handle:
                csv.DictWriter(handle, self.fieldnames).writeheader()
        unknown = [key for key in row if key not in self.fieldnames]
        if unknown:
            self._widen(unknown)
        with self.path.open("a", newline="") as handle:
            csv.DictWriter(handle, self.fieldnames).writerow(row)

    def _widen(self, new_fields: list[str]) -> None:
        with self.path.open() as handle:
            rows = list(csv.DictReader(handle))
        self.fieldnames = [*self.fieldnames, *new_fields]
        _atomic_write_rows(self.path, self.fieldnames, rows)


def read_curves(path: Path) -> list[dict[str, str]]:
    with path.open() as handle:
        return list(csv.DictReader(handle))

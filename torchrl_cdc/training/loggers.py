"""Loggers: TorchRL's CSV (default), TensorBoard and wandb, plus the run's own curve file.

wandb never needs the network: it runs offline unless the user sets ``WANDB_MODE=online``.
"""

from __future__ import annotations

import csv
import os
from pathlib import Path
from typing import Any

from torchrl.record.loggers import CSVLogger, Logger


def make_logger(
    kind: str, out_dir: Path, exp_name: str, project: str, config: dict
) -> Logger | None:
    if kind == "none":
        return None
    if kind == "csv":
        return CSVLogger(exp_name=exp_name, log_dir=str(out_dir / "logs"))
    if kind == "tensorboard":
        from torchrl.record.loggers import TensorboardLogger

        return TensorboardLogger(exp_name=exp_name, log_dir=str(out_dir / "logs"))
    if kind == "wandb":
        try:
            import wandb  # noqa: F401
        except ImportError as error:
            raise ValueError(
                "--logger wandb needs wandb: pip install 'torchrl-cdc[logging]'"
            ) from error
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
        with self.path.open("w", newline="") as handle:
            writer = csv.DictWriter(handle, self.fieldnames)
            writer.writeheader()
            writer.writerows(rows)


def read_curves(path: Path) -> list[dict[str, str]]:
    with path.open() as handle:
        return list(csv.DictReader(handle))

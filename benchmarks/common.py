"""Shared helpers for benchmark scripts: machine description, code version, result files."""

from __future__ import annotations

import json
import os
import platform
import shlex
import sys
from importlib.metadata import version
from pathlib import Path
from typing import Any

import torch

RESULTS = Path(__file__).resolve().parent / "results"


def machine() -> dict[str, Any]:
    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "torchrl": version("torchrl"),
        "vmas": version("vmas"),
        "torch_threads": torch.get_num_threads(),
        "cuda": torch.cuda.get_device_name() if torch.cuda.is_available() else None,
        "load_average_at_end": os.getloadavg(),
    }


def command() -> str:
    return shlex.join(["python", *sys.argv])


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
    path.write_text(json.dumps(payload, indent=2) + "\n")
    return path

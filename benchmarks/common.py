"""Shared helpers for benchmark scripts: machine description, code version, result files."""

from __future__ import annotations

import json
import os
import platform
import shlex
import sys
from pathlib import Path
from typing import Any

import torch

RESULTS = Path(__file__).resolve().parent / "results"


def machine() -> dict[str, Any]:
    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "cuda": torch.cuda.get_device_name() if torch.cuda.is_available() else None,
        "load_average_at_end": os.getloadavg(),
    }


def command() -> str:
    return shlex.join(["python", *sys.argv])


def write_result(name: str, payload: dict[str, Any]) -> Path:
    from torchrl_cdc.training.trainer import code_version

    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / name
    payload = {
        "command": command(),
        "code_version": code_version(),
        "machine": machine(),
        **payload,
    }
    path.write_text(json.dumps(payload, indent=2) + "\n")
    return path

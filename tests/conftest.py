"""Shared test fixtures."""

from __future__ import annotations

import os

import pytest
import torch

# The tests read this repository's committed results; a results folder of one's own exported
# for the benchmark scripts (TORCHRL_CDC_RESULTS) would swap them for it.
os.environ.pop("TORCHRL_CDC_RESULTS", None)

# `make test` spreads the tests over one pytest-xdist worker per core. Two torch threads per
# process on shared cores slow everything many times over, so each worker, and every training
# process a test starts (they inherit the environment), runs one thread.
if "PYTEST_XDIST_WORKER" in os.environ:
    os.environ["OMP_NUM_THREADS"] = "1"
    torch.set_num_threads(1)


@pytest.fixture(scope="module")
def single_thread():
    """Tiny tensors: one thread is faster, and immune to other processes holding a core."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)

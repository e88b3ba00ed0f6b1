"""Shared fixtures: the public datasets beside the repository (``../shared/data``)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

from pdr.resources import shared_data_root

# Small-block kernels: one intra-op thread is faster, and far faster on a busy machine; the
# smoother does the same by itself (solver.num_threads, configs/smoother/default.yaml).
torch.set_num_threads(int(os.environ.get("PDR_NUM_THREADS", "1")))

SHARED_DATA = shared_data_root()


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """``../shared/data`` (or ``$PDR_SHARED_DATA``); skips the test where it is absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"public datasets not found at {SHARED_DATA} (set PDR_SHARED_DATA)")
    return SHARED_DATA

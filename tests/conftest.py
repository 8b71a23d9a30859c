import os

# Unit tests never draw progress bars and never write into the checkout's cache.
os.environ.setdefault("BKEDIFF_PROGRESS", "0")


import pytest
import torch

# One thread: the tests' tensors are small, and two threads on two (possibly shared) cores only add overhead.
torch.set_num_threads(1)


@pytest.fixture(autouse=True)
def _isolated_artifacts(tmp_path, monkeypatch):
    """Every test gets its own artifact cache and results folder."""
    monkeypatch.setenv("BKEDIFF_ARTIFACTS", str(tmp_path / "_artifacts"))
    monkeypatch.setenv("BKEDIFF_RESULTS", str(tmp_path / "results"))

"""The compute of a run: the float32 matmul peak of this process, and the FLOPs a function performs.

Torch is imported inside the functions: the modules that report these numbers (the study's plan, its status
command) load without it.
"""
from __future__ import annotations

import time
from typing import Callable


def matmul_peak_gflops(n: int = 1024, repeats: int = 5) -> float:
    """Float32 matmul peak of this process's torch threads (best of `repeats`), GFLOPS (2 n^3 per product)."""
    import torch

    a, b = torch.randn(n, n), torch.randn(n, n)
    a @ b
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        a @ b
        best = min(best, time.perf_counter() - t0)
    return 2 * n ** 3 / best / 1e9


def count_flops(fn: Callable[[], object]) -> int:
    """FLOPs of calling `fn` once (matmuls and convolutions, forward and backward: torch's `FlopCounterMode`)."""
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as fc:
        fn()
    return fc.get_total_flops()

"""Which machine computed a number, and whether another machine computes the same bits.

Two machines with the same code and the same seeds agree bit for bit only when they take the same arithmetic
paths. torch (ATen), oneDNN and MKL pick their kernels from the CPU's instruction sets at run time: an Intel Xeon
with AVX-512 and AMX and an AMD EPYC with AVX2 run other float32 kernels (other summation orders, other fused
multiply-adds), and glibc's ``libm`` picks its FMA or non-FMA variants of ``sin``/``cos`` the same way, so even the
float64 pymunk simulation differs in the last bits. Every record therefore carries `machine_description()`, and
`same_arithmetic` says whether a record may be compared bit for bit on this machine or only within the measured
tolerances of `experiments.canary`.

The same kernels can be forced on one machine with three environment variables (`ISA_SETTINGS`): they make an
AVX-512 machine take the AVX2 paths (or the portable ``default`` ones), which is how the tests emulate another
processor (``make test`` runs the canaries and the chapters that compare with records under ``avx2``).
"""
from __future__ import annotations

import os
import platform
from pathlib import Path
from typing import Any

# The variables that choose the arithmetic paths: ATen's vectorized kernels, oneDNN's convolutions and matmuls,
# MKL's BLAS. (MKL also dispatches on the CPU vendor, so an emulated AVX2 path is close to, not exactly, an AMD's.)
ISA_VARIABLES = ("ATEN_CPU_CAPABILITY", "ONEDNN_MAX_CPU_ISA", "MKL_ENABLE_INSTRUCTIONS")
ISA_SETTINGS: dict[str, dict[str, str]] = {
    "native": {},
    "avx2": {"ATEN_CPU_CAPABILITY": "avx2", "ONEDNN_MAX_CPU_ISA": "AVX2", "MKL_ENABLE_INSTRUCTIONS": "AVX2"},
    "default": {"ATEN_CPU_CAPABILITY": "default", "ONEDNN_MAX_CPU_ISA": "SSE41", "MKL_ENABLE_INSTRUCTIONS": "SSE4_2"},
}
_FLAGS = ("avx2", "fma", "avx512f", "avx512_bf16", "avx512_vnni", "amx_tile", "amx_bf16")


def _cpuinfo() -> tuple[str, str, list[str]]:
    model, vendor, flags = "", "", []
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, val = line.partition(":")
            key = key.strip()
            if key == "model name" and not model:
                model = val.strip()
            elif key == "vendor_id" and not vendor:
                vendor = val.strip()
            elif key == "flags" and not flags:
                have = set(val.split())
                flags = [f for f in _FLAGS if f in have]
    except OSError:
        pass
    return model or platform.processor(), vendor, flags


def machine_description() -> dict[str, Any]:
    """What ran it: CPU model, vendor and instruction sets, the kernels torch chose (and any variable that forced
    them), cores, torch threads and device, OS, and the versions of the numerical libraries."""
    model, vendor, flags = _cpuinfo()
    info: dict[str, Any] = {"cpu": model, "vendor": vendor, "cpu_flags": flags, "cores": os.cpu_count(),
                            "os": platform.platform(), "python": platform.python_version(),
                            "isa_overrides": {k: os.environ[k] for k in ISA_VARIABLES if os.environ.get(k)}}
    try:
        import numpy

        info["numpy"] = numpy.__version__
    except ImportError:
        pass
    try:
        import torch

        info.update(torch=torch.__version__, torch_isa=torch.backends.cpu.get_cpu_capability(),
                    torch_threads=torch.get_num_threads(),
                    gpu=torch.cuda.get_device_name(0) if torch.cuda.is_available() else None)
    except ImportError:
        pass
    return info


def same_arithmetic(recorded: dict | None, now: dict | None = None) -> bool:
    """Whether the machine of `recorded` (a `machine_description`) and this one (`now`) take the same arithmetic
    paths: same CPU model, same torch, same kernels chosen and forced. A record from before the kernels were
    recorded counts as native on its CPU."""
    if not recorded:
        return False
    now = machine_description() if now is None else now
    if recorded.get("cpu") != now.get("cpu") or recorded.get("torch") != now.get("torch"):
        return False
    if recorded.get("gpu") != now.get("gpu"):
        return False
    if "torch_isa" not in recorded:  # recorded before the kernels were: native, nothing forced
        return not now.get("isa_overrides")
    return (recorded.get("torch_isa") == now.get("torch_isa")
            and (recorded.get("isa_overrides") or {}) == (now.get("isa_overrides") or {})
            and recorded.get("numpy", now.get("numpy")) == now.get("numpy"))


def describe(machine: dict | None) -> str:
    """One line for a table: the CPU, the kernels torch ran (forced ones marked) and the cores."""
    if not machine:
        return "machine not recorded"
    isa = machine.get("torch_isa") or "native kernels"
    forced = machine.get("isa_overrides") or {}
    if forced:
        isa += f" (forced: {', '.join(f'{k}={v}' for k, v in sorted(forced.items()))})"
    gpu = f", GPU {machine['gpu']}" if machine.get("gpu") else ""
    return f"{machine.get('cpu') or 'unknown CPU'}, {isa}, {machine.get('cores', '?')} cores{gpu}"

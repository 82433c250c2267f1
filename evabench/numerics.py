"""What a run's numbers depend on besides the code and the inputs: the platform class.

The same evabench, packages and inputs compute other last digits on another
CPU: numpy's OpenBLAS (inside robosuite's controller, and CMA-ES's linear
algebra) picks its kernels by instruction set, llvmpipe its code paths, torch
its ATen capability, oneDNN and MKL their branches; glibc's libm takes an FMA
path where the CPU has one. `platform_class()` records each of these, so that
a verifier can say why a re-run on another machine differs, and where it
cannot.
"""

from __future__ import annotations

import ctypes
import os
import platform
import subprocess
import sys
from pathlib import Path
from typing import Any

#: The instruction-set extensions that change which kernels numpy's OpenBLAS, llvmpipe and torch run.
CPU_FEATURES = ("avx2", "fma", "avx512f")


def cpu_model() -> str:
    """The CPU's model name and its kernel-choosing extensions, e.g. 'AMD EPYC [avx2 fma]': llvmpipe, OpenBLAS
    and torch take other code paths on another model, and two machines that report the same name may differ
    in AVX-512 (measured: an 'AMD EPYC' with avx512f and one without plan the same search to 1e-14, not bit for
    bit). Provenance written before 2026-12-21 holds the name alone, which never equals this."""
    fields = _cpuinfo()
    name, flags = fields.get("model name") or platform.processor(), set(fields.get("flags", "").split())
    return f"{name} [{' '.join(f for f in CPU_FEATURES if f in flags) or 'none of ' + ' '.join(CPU_FEATURES)}]"


#: Environment variables that pin a library's choice of kernels (recorded as they were set).
PIN_VARIABLES = (
    "OPENBLAS_CORETYPE", "OPENBLAS_NUM_THREADS", "ATEN_CPU_CAPABILITY", "MKL_CBWR", "ONEDNN_MAX_CPU_ISA",
    "GALLIUM_OVERRIDE_CPU_CAPS", "LP_NATIVE_VECTOR_WIDTH", "GLIBC_TUNABLES",
)  # fmt: skip


def _cpuinfo() -> dict[str, str]:
    fields: dict[str, str] = {}
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            fields.setdefault(key.strip(), value.strip())  # the first CPU's
    except OSError:
        pass
    return fields


def openblas_core() -> str | None:
    """The kernel set numpy's OpenBLAS chose (e.g. 'Haswell', 'SkylakeX'), where numpy is loaded and says."""
    if "numpy" not in sys.modules:
        return None
    try:
        maps = Path("/proc/self/maps").read_text().splitlines()
    except OSError:
        return None
    for path in sorted({line.split()[-1] for line in maps if "openblas" in line.lower() and "/" in line}):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for symbol in ("scipy_openblas_get_corename64_", "openblas_get_corename64_", "openblas_get_corename"):
            function = getattr(lib, symbol, None)
            if function is not None:
                function.restype = ctypes.c_char_p
                return function().decode()
    return None


def _torch() -> dict[str, Any] | None:
    if "torch" not in sys.modules:  # a policy without torch: nothing of it computes
        return None
    import torch

    return {
        "version": torch.__version__,
        "capability": torch.backends.cpu.get_cpu_capability(),
        "mkldnn": bool(torch.backends.mkldnn.enabled),
        "threads": torch.get_num_threads(),
    }


def gpu(fields: str = "name") -> str | None:
    """nvidia-smi's answer for `fields` (e.g. 'name,driver_version'), or None where there is no NVIDIA GPU."""
    try:
        out = subprocess.run(["nvidia-smi", f"--query-gpu={fields}", "--format=csv,noheader"],
                             capture_output=True, text=True, timeout=5)  # fmt: skip
    except (OSError, subprocess.TimeoutExpired):
        return None
    return out.stdout.strip() or None if out.returncode == 0 else None


def platform_class() -> dict[str, Any]:
    """The CPU (vendor, model, the kernel-choosing extensions), the pins set, OpenBLAS's kernels, torch's
    capability and settings where torch is loaded, and the GPU and its driver where there is one."""
    info = _cpuinfo()
    flags = set(info.get("flags", "").split())
    return {
        "cpu": {
            "vendor": info.get("vendor_id") or platform.machine(),
            "model": info.get("model name") or platform.processor(),
            "features": [f for f in CPU_FEATURES if f in flags],
        },
        "pins": {name: os.environ[name] for name in PIN_VARIABLES if name in os.environ},
        "openblas": openblas_core(),
        "torch": _torch(),
        "gpu": gpu("name,driver_version"),
    }


def class_differences(recorded: dict[str, Any] | None, here: dict[str, Any]) -> list[str]:
    """What differs between a recorded platform class and this machine's, one phrase each; a class recorded
    before 2026-12-21 (none) differs in everything, and says so."""
    if not recorded:
        return ["the recording machine's class was not recorded (before 2026-12-21)"]
    out = []
    for key, label in (("cpu", "CPU"), ("pins", "pins"), ("openblas", "OpenBLAS kernels"), ("torch", "torch"),
                       ("gpu", "GPU")):  # fmt: skip
        if recorded.get(key) != here.get(key) and not (key == "torch" and None in (recorded.get(key), here.get(key))):
            out.append(f"{label} {recorded.get(key)} recorded, {here.get(key)} here")
    return out

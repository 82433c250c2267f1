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
    name, features = _cpuinfo().get("model name") or platform.processor(), cpu_features()
    return f"{name} [{' '.join(features) or 'none of ' + ' '.join(CPU_FEATURES)}]"


def cpu_features() -> list[str]:
    """The kernel-choosing extensions (CPU_FEATURES) this CPU has."""
    flags = set(_cpuinfo().get("flags", "").split())
    return [f for f in CPU_FEATURES if f in flags]


#: Environment variables that pin a library's choice of kernels (recorded as they were set).
PIN_VARIABLES = (
    "OPENBLAS_CORETYPE", "OPENBLAS_NUM_THREADS", "ATEN_CPU_CAPABILITY", "MKL_CBWR", "ONEDNN_MAX_CPU_ISA",
    "OMP_NUM_THREADS", "NPY_DISABLE_CPU_FEATURES", "GALLIUM_OVERRIDE_CPU_CAPS", "LP_NATIVE_VECTOR_WIDTH",
    "GLIBC_TUNABLES",
)  # fmt: skip

#: What a pinned render profile (evabench.sim.render.RenderProfile.pinned) sets for every process of a run,
#: before numpy, torch or Mesa choose their kernels: one choice that every x86-64-v3 CPU (AVX2 and FMA) can
#: run, whatever more the CPU has. OpenBLAS (robosuite's controller, CMA-ES) would take AVX-512 kernels where
#: there are some; numpy its AVX-512 loops (exp, sin, ... in the added light's maths); torch its AVX-512
#: paths; MKL, on AMD, a branch of its own; Mesa's llvmpipe the FMA and AVX-512 code paths of its shader
#: compiler. One thread each, so no sum is split by the number of cores.
PINS = {
    "OPENBLAS_CORETYPE": "Haswell",
    "OPENBLAS_NUM_THREADS": "1",
    "ATEN_CPU_CAPABILITY": "avx2",
    "MKL_CBWR": "COMPATIBLE",
    "ONEDNN_MAX_CPU_ISA": "AVX2",
    "OMP_NUM_THREADS": "1",
    "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR",
    "GALLIUM_OVERRIDE_CPU_CAPS": "avx",
}

#: The CPU extensions the pins need: a CPU without them cannot give a pinned run's numbers.
PINNED_FEATURES = ("avx2", "fma")


def can_pin() -> bool:
    """Whether this CPU has every extension the pins need (PINNED_FEATURES)."""
    return all(feature in cpu_features() for feature in PINNED_FEATURES)


def _cpuinfo() -> dict[str, str]:
    fields: dict[str, str] = {}
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            fields.setdefault(key.strip(), value.strip())  # the first CPU's
    except OSError:
        pass
    return fields


def pin(*, may_restart: bool | None = None) -> None:
    """Pin this process's numerics and its children's (PINS), as a pinned render profile asks.

    The environment is set for every process started from here on (spawned workers, a local Ray cluster)
    and for the libraries not loaded yet (Mesa reads its caps when the first GL context is made, torch
    when it is imported). A library that chose its kernels before, numpy's OpenBLAS at import, is asked
    which: where it chose other kernels than the pin's, the process starts itself again with the pins set,
    if `may_restart` (by default: where this process is the evabench command), else goes on unpinned, says
    so in a RuntimeWarning, and records its class as it is (a verifier then compares outcomes only). torch,
    where loaded, is pinned by `pin_torch`."""
    missing = [f for f in PINNED_FEATURES if f not in cpu_features()]
    if missing:
        from evabench.errors import UserError

        raise UserError(
            f"this CPU has no {' or '.join(missing)}: the render profile pins the numerics to x86-64-v3 "
            "(AVX2 and FMA), which it cannot run; use a spec with an earlier profile_version"
        )
    mesa_before = os.environ.get("GALLIUM_OVERRIDE_CPU_CAPS")
    os.environ.update(PINS)
    if may_restart is None:
        may_restart = _is_the_command()
    late = _chosen_before(mesa_before)
    if late and may_restart:
        sys.stdout.flush()
        sys.stderr.flush()
        os.execv(sys.executable, [sys.executable, *sys.orig_argv[1:]])
    if late:
        import warnings

        _LATE[:] = sorted(set(_LATE) | set(late))
        warnings.warn(  # a Python warning: shown once where it is raised, and kept apart by test runners
            f"{', '.join(late)} chose kernels before the pins, so this process's numbers are its CPU's own (its "
            "children's are pinned); start it with " + " ".join(f"{k}='{v}'" for k, v in PINS.items()),
            RuntimeWarning,
            stacklevel=2,
        )
        return
    _openblas_threads(int(PINS["OPENBLAS_NUM_THREADS"]))
    pin_torch()


#: The libraries of this process that had chosen their kernels when it was pinned, too late (platform_class).
_LATE: list[str] = []


def _chosen_before(mesa_caps: str | None) -> list[str]:
    """The libraries already loaded here that chose other kernels than the pins give."""
    late = []
    core = openblas_core()
    if core is not None and core.lower() != PINS["OPENBLAS_CORETYPE"].lower():
        late.append(f"OpenBLAS ({core})")
    if _numpy_v4():
        late.append("numpy (AVX-512 loops)")
    if "torch" in sys.modules and _torch_capability() != PINS["ATEN_CPU_CAPABILITY"].upper():
        late.append(f"torch ({_torch_capability()})")
    if mesa_caps != PINS["GALLIUM_OVERRIDE_CPU_CAPS"] and _mapped("libgallium", "swrast_dri", "llvmpipe"):
        late.append("Mesa (a GL context was made)")
    return late


def _mapped(*names: str) -> bool:
    try:
        maps = Path("/proc/self/maps").read_text()
    except OSError:
        return False
    return any(name in maps for name in names)


def _is_the_command() -> bool:
    """Whether this process is the evabench command (its console script, or python -m evabench[.cli]), which may
    start itself again; a library caller's process (a test, a notebook) may not."""
    main = sys.modules.get("__main__")
    name = getattr(getattr(main, "__spec__", None), "name", "")
    return Path(sys.argv[0]).name == "evabench" or name in ("evabench.cli.__main__", "evabench.__main__")


def pinned() -> bool:
    """Whether this process runs with the pins set, and set in time."""
    return all(os.environ.get(k) == v for k, v in PINS.items()) and not _LATE


def pin_torch() -> None:
    """Where torch is loaded, for a pinned run: one thread, and no oneDNN (its kernels are picked by the CPU
    found at run time, where ONEDNN_MAX_CPU_ISA caps but does not fix them)."""
    if "torch" not in sys.modules:
        return
    import torch

    torch.set_num_threads(1)
    torch.backends.mkldnn.enabled = False


def _numpy_dispatch() -> list[str] | None:
    """The groups of numpy's CPU-dispatched loops that run here (X86_V3, X86_V4, ...), where numpy is loaded."""
    if "numpy" not in sys.modules:
        return None
    from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__

    return [group for group in __cpu_dispatch__ if __cpu_features__.get(group)]


def _numpy_v4() -> bool:
    """Whether numpy, loaded, dispatches to its AVX-512 (x86-64-v4) loops."""
    return "X86_V4" in (_numpy_dispatch() or ())


def _torch_capability() -> str:
    import torch

    return torch.backends.cpu.get_cpu_capability()


def _openblas_library() -> ctypes.CDLL | None:
    if "numpy" not in sys.modules:
        return None
    try:
        maps = Path("/proc/self/maps").read_text().splitlines()
    except OSError:
        return None
    for path in sorted({line.split()[-1] for line in maps if "openblas" in line.lower() and "/" in line}):
        try:
            return ctypes.CDLL(path)
        except OSError:
            continue
    return None


def _openblas_threads(threads: int) -> None:
    lib = _openblas_library()
    for symbol in ("scipy_openblas_set_num_threads64_", "openblas_set_num_threads64_", "openblas_set_num_threads"):
        function = getattr(lib, symbol, None) if lib is not None else None
        if function is not None:
            function(threads)
            return


def openblas_core() -> str | None:
    """The kernel set numpy's OpenBLAS chose (e.g. 'Haswell', 'SkylakeX'), where numpy is loaded and says."""
    lib = _openblas_library()
    for symbol in ("scipy_openblas_get_corename64_", "openblas_get_corename64_", "openblas_get_corename"):
        function = getattr(lib, symbol, None) if lib is not None else None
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
    return {
        **({"late": list(_LATE)} if _LATE else {}),
        "cpu": {
            "vendor": info.get("vendor_id") or platform.machine(),
            "model": info.get("model name") or platform.processor(),
            "features": cpu_features(),
        },
        "pins": {name: os.environ[name] for name in PIN_VARIABLES if name in os.environ},
        "openblas": openblas_core(),
        "numpy": _numpy_dispatch(),
        "torch": _torch(),
        "gpu": gpu("name,driver_version"),
    }


def numbers_class(session: dict[str, Any]) -> str | None:
    """What a recorded session's numbers are the same bits on: for one pinned (PINS) on a CPU with AVX2 and
    FMA, every such CPU with the same OpenBLAS kernels and the same GL renderer (Mesa and LLVM); for any
    other, its CPU model (cpu_model) alone. `session` is a run's provenance or a line of its sessions."""
    machine = session.get("machine") or {}
    recorded = machine.get("class") or {}
    features = set((recorded.get("cpu") or {}).get("features", []))
    kernels = str(recorded.get("openblas")).lower() == PINS["OPENBLAS_CORETYPE"].lower()
    if recorded.get("pins") != PINS or recorded.get("late") or not set(PINNED_FEATURES) <= features or not kernels:
        return machine.get("cpu")
    gl = session.get("gl") or {}
    return f"any x86-64-v3 CPU, pinned (OpenBLAS {recorded.get('openblas')}; {gl.get('renderer')}, {gl.get('version')})"


def class_differences(recorded: dict[str, Any] | None, here: dict[str, Any]) -> list[str]:
    """What differs between a recorded platform class and this machine's, one phrase each; a class recorded
    before 2026-12-21 (none) differs in everything, and says so."""
    if not recorded:
        return ["the recording machine's class was not recorded (before 2026-12-21)"]
    out = []
    for key, label in (("cpu", "CPU"), ("pins", "pins"), ("openblas", "OpenBLAS kernels"), ("numpy", "numpy loops"),
                       ("torch", "torch"), ("gpu", "GPU")):  # fmt: skip
        if recorded.get(key) != here.get(key) and not (key == "torch" and None in (recorded.get(key), here.get(key))):
            out.append(f"{label} {recorded.get(key)} recorded, {here.get(key)} here")
    return out

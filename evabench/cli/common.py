"""What every command shares: one error line for a user's mistake, and the spec's render backend and numerics
chosen before MuJoCo loads."""

from __future__ import annotations

import sys
from pathlib import Path

from evabench.errors import UserError

#: An error line is one line of at most this many characters, whatever the input echoed into it.
MAX_ERROR_LINE = 1000


def use_backend_of(spec_path: Path) -> None:
    """Render with the spec's backend: set MUJOCO_GL from it, or refuse a different one the user set; and where
    the spec's render profile pins the numerics, pin them (evabench.numerics.pin), this command starting itself
    again if numpy chose its kernels already.

    Runs before anything imports MuJoCo, which reads MUJOCO_GL once.
    """
    from evabench.validation import load_yaml

    raw = load_yaml(spec_path)
    render = raw.get("render") if isinstance(raw, dict) else None
    render = render if isinstance(render, dict) else {}
    _use_backend(spec_path, render.get("backend", "egl"))
    pin_if(profile_pinned(render))


def profile_pinned(render: dict) -> bool:
    """Whether a spec's render section names a profile version that pins the numerics (a bad one does not:
    the spec's own checks report it)."""
    from evabench.sim.render import PROFILE_VERSIONS, PROFILES
    from evabench.spec import profile_named

    if render.get("profile", "stock") not in PROFILES:
        return False
    profile = PROFILE_VERSIONS.get(profile_named(render))
    return bool(profile and profile.pinned)


def pin_if(wanted: bool) -> None:
    """Pin this process's numerics where `wanted` (the evabench command may start itself again to do so)."""
    if wanted:
        from evabench import numerics

        numerics.pin()


def pin_for_checks() -> None:
    """Pin this process's numerics where this CPU can run the pins, for a command that checks recorded results
    without knowing in advance how each was recorded (the leaderboard build). Checking a result re-plans its
    searches from its records, and Optuna's Gaussian-process sampler plans other last digits unpinned, past
    the resume tolerance by its fifth generation (measured on this AMD EPYC with AVX-512: 2.9e-9), so the
    same result would be accepted pinned and refused unpinned. Results recorded unpinned re-plan within the
    tolerance either way (CMA-ES's linear algebra differs by about 1e-14)."""
    from evabench import numerics

    if numerics.can_pin():
        numerics.pin()


def pin_as_recorded(folder: Path) -> None:
    """Pin this process's numerics where the run or result in `folder` was recorded under a pinned profile
    (its summary's render settings, else its manifest's spec), before verify or replay computes anything."""
    import json

    for name, path in (("summary.json", ("provenance", "render")), ("run.json", ("spec", "render"))):
        try:
            section = json.loads((folder / name).read_text())
            for key in path:
                section = section[key]
        except (OSError, ValueError, KeyError, TypeError, RecursionError):
            continue  # what verify itself reports, in its own words
        if isinstance(section, dict):
            pin_if(profile_pinned(section))
            return


def _use_backend(spec_path: Path, wanted: str) -> None:
    import os

    import evabench

    active = os.environ.get("MUJOCO_GL", "")
    if active == wanted:
        return
    if not evabench.GL_CHOSEN_BY_USER and "mujoco" not in sys.modules:
        os.environ["MUJOCO_GL"] = os.environ["PYOPENGL_PLATFORM"] = str(wanted)
        return
    raise UserError(f"{spec_path} renders with {wanted} but MUJOCO_GL={active}; run with MUJOCO_GL={wanted}")

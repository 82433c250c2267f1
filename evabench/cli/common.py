"""What every command shares: one error line for a user's mistake, and the spec's render backend chosen before
MuJoCo loads."""

from __future__ import annotations

import sys
from pathlib import Path

from evabench.errors import UserError

#: An error line is one line of at most this many characters, whatever the input echoed into it.
MAX_ERROR_LINE = 1000


def use_backend_of(spec_path: Path) -> None:
    """Render with the spec's backend: set MUJOCO_GL from it, or refuse a different one the user set.

    Runs before anything imports MuJoCo, which reads MUJOCO_GL once.
    """
    import os

    import evabench
    from evabench.validation import load_yaml

    raw = load_yaml(spec_path)
    render = raw.get("render") if isinstance(raw, dict) else None
    wanted = render.get("backend", "egl") if isinstance(render, dict) else "egl"
    active = os.environ.get("MUJOCO_GL", "")
    if active == wanted:
        return
    if not evabench.GL_CHOSEN_BY_USER and "mujoco" not in sys.modules:
        os.environ["MUJOCO_GL"] = os.environ["PYOPENGL_PLATFORM"] = str(wanted)
        return
    raise UserError(f"{spec_path} renders with {wanted} but MUJOCO_GL={active}; run with MUJOCO_GL={wanted}")

"""evabench: how brittle is a robot VLA policy under physical variations of LIBERO scenes?

The plugin API is here, behind one import:

    from evabench import Camera, Observation, PolicyInterface, TaskContext

`Policy` is the protocol a plugin meets (an `interface`, `reset(task)`, `act(observation)`; optionally
`act_batch(observations, tasks)` and `close()`); `check_policy`'s checks, each callable from a plugin's own
tests, are in `evabench.check`. The names load on first use, so that importing evabench stays cheap and
MuJoCo's OpenGL backend can still be chosen before MuJoCo loads.
"""

import os as _os

# MuJoCo picks its OpenGL backend when it is first imported; default to EGL
# (software Mesa on CPU machines, NVIDIA on GPU ones) unless the user chose.
GL_CHOSEN_BY_USER = "MUJOCO_GL" in _os.environ
_os.environ.setdefault("MUJOCO_GL", "egl")
if _os.environ["MUJOCO_GL"] in ("egl", "osmesa"):
    _os.environ.setdefault("PYOPENGL_PLATFORM", _os.environ["MUJOCO_GL"])

from evabench.errors import SpecError, UserError  # noqa: E402

__version__ = "0.1.0"

#: The plugin API: name -> the module that defines it (loaded on first use, see the module docstring).
_API = {
    "ACTION_DIM": "evabench.policy",
    "Camera": "evabench.sim.render",
    "Observation": "evabench.sim.scene",
    "Policy": "evabench.policy",
    "PolicyInterface": "evabench.policy",
    "TaskContext": "evabench.policy",
    "check_actions": "evabench.check",
    "check_batch": "evabench.check",
    "check_determinism": "evabench.check",
    "check_interface": "evabench.check",
}

__all__ = ["SpecError", "UserError", "__version__", *_API]


def __getattr__(name: str):
    if name in _API:
        import importlib

        value = getattr(importlib.import_module(_API[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'evabench' has no attribute '{name}'")


def __dir__() -> list[str]:
    return sorted(__all__)

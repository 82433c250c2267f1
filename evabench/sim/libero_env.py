"""Quiet, lazy access to the LIBERO and robosuite packages.

Importing robosuite prints a warning about a macro file and LIBERO prints a
line per benchmark it builds; neither says anything a user can act on, so this
module is the one place that imports them, with that noise filtered out.
"""

from __future__ import annotations

import contextlib
import io
import logging


class _DropMacroWarning(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        message = record.getMessage()
        return not ("macro file" in message or "setup_macros.py" in message)


def _prepare() -> None:
    logging.getLogger("robosuite_logs").addFilter(_DropMacroWarning())


_prepare()


def benchmark_module():
    """`libero.libero.benchmark`, imported once."""
    from libero.libero import benchmark

    return benchmark


def get_suite(name: str):
    """The LIBERO benchmark object for a suite, without its informational print."""
    bench = benchmark_module()
    with contextlib.redirect_stdout(io.StringIO()):
        return bench.get_benchmark_dict()[name]()


def libero_path(key: str) -> str:
    from libero.libero import get_libero_path

    return get_libero_path(key)

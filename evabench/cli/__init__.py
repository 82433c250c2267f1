"""The `evabench` command line: one module per family of commands, each adding its own (`register`); nothing
outside this package registers or imports a command, so the command line is a leaf of the import graph."""

from __future__ import annotations

import argparse
import sys
from typing import NoReturn

from evabench import __version__
from evabench.cli import data, policies, results, runs, specs
from evabench.cli.common import MAX_ERROR_LINE
from evabench.errors import SpecError, UserError, clip

DESCRIPTION = (
    "How brittle is a robot VLA policy? evabench varies LIBERO's scenes physically (the object's rotation, "
    "a spotlight, a table patch), searches the variations for the worst case, and files the failure rates."
)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not hasattr(args, "handler"):
        parser.print_help()
        return 2
    try:
        return args.handler(args) or 0
    except SpecError as exc:
        for line in exc.lines():
            print(f"error: {clip(line, MAX_ERROR_LINE)}", file=sys.stderr)
        return exc.exit_code
    except UserError as exc:
        print(f"error: {clip(exc, MAX_ERROR_LINE)}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


def leave(code: int) -> NoReturn:
    """End the process with exit status `code`, as `python -m evabench.cli` does after `main()`.

    CPython 3.11 remembers a KeyboardInterrupt raised inside source text run by `exec` (scipy's and cma's
    imports run such text, and a Ctrl-C often lands there) even after it was caught, and a process started
    with `-m` then kills itself with SIGINT at exit in place of the status it asked for. Running source text
    again clears that memory (tests/test_signals.py shows both)."""
    exec("pass")
    sys.exit(code)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="evabench", description=DESCRIPTION)
    parser.add_argument("--version", action="version", version=f"evabench {__version__}")
    sub = parser.add_subparsers(metavar="COMMAND")
    for family in (specs, runs, results, policies, data):
        family.register(sub)
    return parser

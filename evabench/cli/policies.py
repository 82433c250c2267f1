"""`evabench check-policy` and `serve`: a policy's conformance on real observations, and serving it."""

from __future__ import annotations

import argparse
from pathlib import Path

from evabench.errors import UserError
from evabench.serving.serve import add_arguments, serve


def register(sub) -> None:
    register_serve(sub)
    p = sub.add_parser("check-policy", help="run a policy on real LIBERO observations and report conformance")
    p.add_argument("submission", type=Path, metavar="SUBMISSION", help="submissions/<name> folder")
    p.add_argument("--suite", default="libero_spatial")
    p.add_argument("--task", type=int, default=0)
    p.add_argument("--steps", type=int, default=5)
    p.set_defaults(handler=cmd_check_policy)


def cmd_check_policy(args: argparse.Namespace) -> int:
    from evabench.check import run_check
    from evabench.sim import suites
    from evabench.submission import load_submission

    suites.require_known(args.suite)
    if not 0 <= args.task < len(suites.suite_tasks(args.suite)):
        raise UserError(f"task {args.task} out of range for {args.suite}")
    if args.steps < 1:
        raise UserError("--steps must be at least 1")
    return run_check(load_submission(args.submission), suite=args.suite, task=args.task, steps=args.steps)


def register_serve(subparsers) -> None:
    """Add `serve` to the `evabench` command's subparsers."""
    p = subparsers.add_parser("serve", help="serve a submission's policy over openpi's websocket protocol")
    add_arguments(p)
    p.set_defaults(handler=cmd_serve)


def cmd_serve(args: argparse.Namespace) -> int:
    if not 0 <= args.port <= 65535:
        raise UserError(f"--port must be between 0 and 65535 (got {args.port})")
    serve(args.submission, args.host, args.port, image_orientation=args.image_orientation)
    return 0

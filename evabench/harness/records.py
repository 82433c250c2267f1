"""Episode records (episodes.jsonl) and run summaries (summary.json).

One JSON line per finished episode, appended and flushed as it finishes, with
everything needed to re-run exactly that episode and to plot it. Each record
carries a digest over its own content, so an edited line is detected.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

RECORD_SCHEMA = "evabench.episode/1"
SUMMARY_SCHEMA = "evabench.summary/1"
#: Fields that differ between two runs of the same episode and are left out of comparisons.
TIMING_FIELDS = ("wall_seconds", "act_seconds", "oracle_seconds")
TRAJECTORY_POINTS = 50


def canonical_json(value: Any) -> str:
    return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=False)


def digest(record: dict[str, Any]) -> str:
    """sha256 over a record's content without its own digest."""
    body = {k: v for k, v in record.items() if k != "digest"}
    return hashlib.sha256(canonical_json(body).encode()).hexdigest()


def actions_sha256(actions: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(actions, dtype="<f8").tobytes()).hexdigest()


SHORT_DIGEST = 16
"""Hex digits of the per-step digests a record keeps (64 bits: a path that differs is told apart, not proved)."""


def short_digest(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()[:SHORT_DIGEST]


def observation_digest(observation: Any) -> str:
    """A digest of what a policy was handed: every image, the proprioception and the privileged state, by name.

    Two observations with the same digest hold the same bytes; where a re-run's digest first differs from
    the record's is where its inputs first differed (the renderer, or the physics before it).
    """
    h = hashlib.sha256()

    def add(name: str, value: Any) -> None:
        array = np.ascontiguousarray(value)
        h.update(f"{name}:{array.dtype.str}:{array.shape}:".encode())
        h.update(array.tobytes())

    for name, image in sorted(observation.images.items()):
        add(f"images/{name}", image)
    for name, value in sorted(observation.proprio.items()):
        add(f"proprio/{name}", value)
    for group in ("objects", "sites"):
        for name, fields in sorted(getattr(observation, group).items()):
            for field_name, value in sorted(fields.items()):
                add(f"{group}/{name}/{field_name}", value)
    for name, value in sorted(observation.joints.items()):
        add(f"joints/{name}", np.float64(value))
    return h.hexdigest()[:SHORT_DIGEST]


def downsample(points: np.ndarray, n: int = TRAJECTORY_POINTS) -> list[list[float]]:
    """At most n evenly spaced points of a trajectory, first and last included, rounded to 0.1 mm."""
    if len(points) == 0:
        return []
    idx = np.unique(np.linspace(0, len(points) - 1, min(n, len(points))).round().astype(int))
    return np.round(points[idx], 4).tolist()


def seal(record: dict[str, Any], schema: str = RECORD_SCHEMA) -> dict[str, Any]:
    """The record with its schema version and a digest over both (an episode record unless `schema` says otherwise)."""
    record = {"schema": schema, **record}
    record["digest"] = digest(record)
    return record


class RecordWriter:
    """Appends records to a JSONL file, one fsynced line each, unbuffered (a failed write leaves nothing behind
    in memory; at worst a torn last line on disk, which resume drops)."""

    def __init__(self, path: Path):
        self.path = path
        self.file = path.open("ab", buffering=0)

    def write(self, record: dict[str, Any]) -> None:
        data = (canonical_json(record) + "\n").encode()
        while data:
            written = self.file.write(data)
            data = data[written:]
        os.fsync(self.file.fileno())

    def close(self) -> None:
        self.file.close()


def read_records(path: Path) -> Iterator[dict[str, Any]]:
    with path.open(encoding="utf-8") as f:
        for line in f:
            if line.strip():
                yield json.loads(line)


def write_sorted(path: Path, records: Iterable[dict[str, Any]]) -> None:
    """Rewrite a record file in canonical order, atomically (files.atomic_file)."""
    from evabench.files import atomic_file

    with atomic_file(path) as f:
        for record in sorted(records, key=lambda r: r["key"]):
            f.write(canonical_json(record) + "\n")


def wilson(failures: float, n: float, z: float = 1.959964) -> tuple[float, float]:
    """Wilson score interval (95%) for a failure rate."""
    if n == 0:
        return (0.0, 1.0)
    p = failures / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (max(0.0, centre - half), min(1.0, centre + half))


def equal_weights(tasks: Iterable[Iterable[bool]]) -> tuple[float, tuple[float, float]]:
    """The failure rate of tasks that weigh equally, from each task's episodes (True: failed): the mean of the
    task rates, with the Wilson interval at the effective count T^2 / sum(1 / n_t) of T tasks of n_t episodes,
    which is the pooled rate and its interval where every task ran as many (not an anytime-valid interval)."""
    counts = [(sum(failed), len(failed)) for failed in map(list, tasks)]
    mean = sum(f / n for f, n in counts) / len(counts)
    effective = len(counts) ** 2 / sum(1 / n for _, n in counts)
    return mean, wilson(mean * effective, effective)


def rate(records: list[dict[str, Any]]) -> dict[str, Any]:
    """Failure rate with its Wilson interval; errored episodes count as failures and are also counted."""
    n = len(records)
    failures = sum(1 for r in records if not r["success"])
    low, high = wilson(failures, n)
    return {
        "episodes": n,
        "failures": failures,
        "errors": sum(1 for r in records if r["error"]),
        "failure_rate": failures / n if n else None,
        "ci95": [low, high],
    }


class RecordError(ValueError):
    pass


def check_schema(document: dict[str, Any], schema_file: str, expected: str, where: str) -> None:
    """Reject a record or summary of another schema version, or one that does not validate."""
    from evabench.validation import load_schema, schema_problems

    version = document.get("schema") if isinstance(document, dict) else None
    if version != expected:
        raise RecordError(f"{where}: schema '{version}' is not '{expected}', which this evabench reads")
    problems = schema_problems(document, load_schema(schema_file))
    if problems:
        path, message = problems[0]
        raise RecordError(f"{where}: {path}: {message}")


def check_record(record: dict[str, Any], where: str) -> None:
    check_sealed(record, "episode.schema.json", RECORD_SCHEMA, where)


def check_sealed(record: dict[str, Any], schema_file: str, expected: str, where: str) -> None:
    """Reject a sealed line (see `seal`) of another schema, one that does not validate, or one edited since."""
    check_schema(record, schema_file, expected, where)
    if digest(record) != record["digest"]:
        raise RecordError(f"{where}: content does not match its digest (the record was edited)")


def check_summary(summary: dict[str, Any], where: str) -> None:
    check_schema(summary, "summary.schema.json", SUMMARY_SCHEMA, where)

"""submissions/<name>/submission.yaml: who made a policy, how to load it, what it observes.

The declared observations must match what the loaded policy's interface says,
and every weights file must match its sha256, so a submission cannot claim to be
camera-only while reading privileged state, nor run other weights than it names.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from evabench.errors import SpecError, clip
from evabench.policy import LoadedPolicy, PolicyLoadError, entry_file, load_policy
from evabench.sim.render import Camera
from evabench.validation import load_document, non_finite_numbers, path_inside

FILE_NAME = "submission.yaml"


@dataclass(frozen=True)
class Submission:
    name: str
    display_name: str
    authors: tuple[str, ...]
    license: str
    entry: str
    kwargs: dict[str, Any]
    cameras: tuple[Camera, ...]
    proprio: bool
    privileged: bool
    folder: Path
    call_timeout: float = 60.0
    """Seconds one act() call may take before the episode ends as an error."""
    links: dict[str, str] = field(default_factory=dict)
    weights: tuple[tuple[str, str], ...] = ()
    """(path relative to the folder, sha256)."""
    notes: str = ""
    baseline: str | None = None
    """The name of the submission this policy was trained from (fine-tuned, distilled), if it names one: the
    site then shows this policy's result beside the baseline's on the same spec (before and after)."""

    @property
    def path(self) -> Path:
        return self.folder / FILE_NAME

    def load_policy(self) -> LoadedPolicy:
        """Instantiate the policy and check it is what the submission declares.

        A keyword argument whose value is the path of a declared weights file is
        passed as that file's absolute path, so the policy finds it from any
        working directory.
        """
        declared = {path for path, _ in self.weights}
        kwargs = {
            key: str(self.folder / value) if isinstance(value, str) and value in declared else value
            for key, value in self.kwargs.items()
        }
        try:
            loaded = load_policy(self.entry, kwargs, base=self.folder)
        except PolicyLoadError as exc:
            raise PolicyLoadError(f"{self.path}: policy.entry: {exc}") from exc
        interface = loaded.policy.interface
        problems = []
        if tuple(interface.cameras) != self.cameras:
            declared = ", ".join(f"{c.name} {c.height}x{c.width}" for c in self.cameras) or "none"
            actual = ", ".join(f"{c.name} {c.height}x{c.width}" for c in interface.cameras) or "none"
            problems.append(f"cameras: submission.yaml declares {declared}, the policy observes {actual}")
        if interface.privileged != self.privileged:
            problems.append(
                f"privileged: submission.yaml says {str(self.privileged).lower()}, "
                f"the policy says {str(interface.privileged).lower()}"
            )
        if interface.proprio != self.proprio:
            problems.append(
                f"observes.proprio: submission.yaml says {str(self.proprio).lower()}, "
                f"the policy says {str(interface.proprio).lower()}"
            )
        if problems:
            raise PolicyLoadError(f"{self.path}: " + "; ".join(problems))
        return loaded


def load_submission(folder: str | Path) -> Submission:
    """Read and validate submissions/<name>/submission.yaml (or the file itself)."""
    folder = Path(folder)
    path = folder if folder.name == FILE_NAME else folder / FILE_NAME
    folder = path.parent
    raw = load_document(path, "submission.schema.json")
    source = str(path)
    problems = non_finite_numbers(raw)  # policy.kwargs is free-form: the schema does not see inside it
    try:
        entry_file(raw["policy"]["entry"], folder)
    except PolicyLoadError as exc:
        problems.append(("policy.entry", str(exc)))
    for i, item in enumerate(raw.get("weights", [])):
        shown = clip(item["path"])
        file = path_inside(folder, item["path"])
        if file is None:
            problems.append(
                (
                    f"weights[{i}].path",
                    f"must be a file inside the submission folder, symlinks resolved (got '{shown}')",
                )
            )
            continue
        if not file.is_file():
            problems.append((f"weights[{i}].path", f"file not found: {shown}"))
            continue
        try:
            digest = _sha256(file)
        except OSError as exc:
            problems.append((f"weights[{i}].path", f"cannot read {shown}: {clip(exc.strerror or exc)}"))
            continue
        if digest != item["sha256"]:
            problems.append((f"weights[{i}].sha256", f"does not match {shown} (the file's sha256 is {digest})"))
    if raw["name"] != folder.name and folder.name != "":
        problems.append(("name", f"must match its folder name '{clip(folder.name)}' (got '{clip(raw['name'])}')"))
    problems += baseline_problems(raw)
    if problems:
        raise SpecError(source, problems)
    return from_mapping(raw, folder)


def baseline_problems(raw: dict[str, Any]) -> list[tuple[str, str]]:
    """A schema-valid submission's `baseline` must name another submission, not itself."""
    if raw.get("baseline") == raw["name"]:
        return [("baseline", f"names this submission itself ('{raw['name']}'); name the one it was trained from")]
    return []


def from_mapping(raw: dict[str, Any], folder: Path) -> Submission:
    """A Submission from a schema-valid submission.yaml mapping (no file checks)."""
    observes = raw["observes"]
    return Submission(
        name=raw["name"],
        display_name=raw["display_name"],
        authors=tuple(raw["authors"]),
        license=raw["license"],
        entry=raw["policy"]["entry"],
        kwargs=dict(raw["policy"].get("kwargs", {})),
        call_timeout=float(raw["policy"].get("call_timeout", 60.0)),
        cameras=tuple(Camera(c["name"], c["height"], c["width"]) for c in observes.get("cameras", [])),
        proprio=observes.get("proprio", True),
        privileged=raw["privileged"],
        folder=folder.resolve(),
        links=dict(raw.get("links", {})),
        weights=tuple((w["path"], w["sha256"]) for w in raw.get("weights", [])),
        notes=raw.get("notes", ""),
        baseline=raw.get("baseline"),
    )


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()

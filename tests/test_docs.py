"""README.md and docs/: what they name exists, what they link stays in the repository, the commands they give
are real, README stays short, and docs/architecture.md's module map names every module of the package."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

from tests.helpers import LONGEST_FIRST, REPO

README = REPO / "README.md"
PAGES = [README, *sorted((REPO / "docs").rglob("*.md"))]
ROOTS = ("evabench", "scripts", "benchmark_specs", "submissions", "leaderboard", "examples", "bench", "docs", "tests",
         "site", "recipes")  # fmt: skip
"""Top-level folders of the repository: a path that starts with one of them names a file here."""
PATH = re.compile(rf"(?<![\w./-])((?:{'|'.join(ROOTS)})/[\w./*@-]*)")
NOT_OURS = {
    "scripts/serve_policy.py": "openpi's server script, in openpi's repository",
}
"""Paths the pages name that belong to another project, with whose they are."""
USERS_OWN = ("submissions/my-vla", "submissions/my-pi0", "submissions/my-policy")
"""Example folders of a user's own submission, shown as what the user would write."""
PLACEHOLDER = re.compile(r"[<{]")
"""A path whose next character opens a placeholder (`submissions/<name>/`) is a pattern, not a file."""
MODULE = re.compile(r"(?<![\w.])evabench((?:\.[a-z_]\w*)+)(?::(\w+))?(?![\w-])")
COMMAND = re.compile(r"(?:^|&&|;|\||\$\()\s*(?:\w+=\S*\s+)*(?:\.venv/bin/)?evabench\s+([a-z][\w-]*)", re.M)
"""`evabench X` where a command starts: a code span or code line that begins with it (after any VAR=value), or
after a shell operator. Prose that names evabench in a code comment (`# .venv with evabench and ...`) is not one."""
INSTALLED = re.compile(r"\.venv/bin/evabench\s+([a-z][\w-]*)")
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")
PARENT = re.compile(r"(?<![.\w])\.\./")
"""A `../` that is not the tail of an ellipsis (`.../visuomotor/`)."""


def parts(page: Path) -> tuple[list[str], list[str], list[str]]:
    """A page's fenced code blocks, its inline code spans and its link targets."""
    text = page.read_text()
    blocks = re.findall(r"^```[^\n]*\n(.*?)^```", text, flags=re.M | re.S)
    prose = re.sub(r"^```[^\n]*\n.*?^```", "", text, flags=re.M | re.S)
    spans = re.findall(r"`([^`]+)`", prose)
    links = LINK.findall(re.sub(r"`[^`]*`", "", prose))
    return blocks, spans, links


def code(page: Path) -> list[str]:
    blocks, spans, _ = parts(page)
    return blocks + spans


def named_paths(page: Path) -> list[str]:
    """Every repository path the page names in code, with trailing punctuation and placeholders left out."""
    found = []
    for chunk in code(page):
        for match in PATH.finditer(chunk):
            if PLACEHOLDER.match(chunk, match.end()):
                continue
            found.append(match.group(1).rstrip(".,:;"))
    return found


def test_the_pages_are_the_ones_expected():
    names = {p.relative_to(REPO).as_posix() for p in PAGES}
    assert {"README.md", "docs/submit-your-policy.md", "docs/architecture.md", "docs/plugins.md"} <= names


def test_readme_is_at_most_200_lines():
    lines = README.read_text().count("\n")
    assert lines <= 200, f"README.md has {lines} lines; move the detail to a page under docs/"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.relative_to(REPO).as_posix())
def test_every_repository_path_a_page_names_exists(page: Path):
    missing = []
    for path in named_paths(page):
        if path in NOT_OURS or path.startswith(USERS_OWN):
            continue
        if not (any(REPO.glob(path)) if "*" in path else (REPO / path).exists()):
            missing.append(path)
    assert missing == [], f"{page.name} names paths that do not exist: {missing}"


def anchors(page: Path) -> set[str]:
    """The fragments GitHub gives a page's headings: lower case, punctuation dropped, spaces as hyphens."""
    headings = re.findall(r"^#+ (.+)$", re.sub(r"^```.*?^```", "", page.read_text(), flags=re.M | re.S), re.M)
    return {re.sub(r"[^\w\- ]", "", h.strip().lower()).replace(" ", "-") for h in headings}


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.relative_to(REPO).as_posix())
def test_every_link_stays_in_the_repository_and_exists(page: Path):
    _, _, links = parts(page)
    problems = []
    for target in links:
        if re.match(r"https?://", target):
            continue
        path, _, fragment = target.partition("#")
        resolved = (page.parent / path).resolve()
        if path.startswith("/") or ":" in path:
            problems.append(f"{target}: not a path inside the repository")
        elif PARENT.search(target) and not resolved.is_relative_to(REPO / "docs"):
            problems.append(f"{target}: climbs out of docs/ (name what lies elsewhere by its repository path)")
        elif not resolved.is_relative_to(REPO):
            problems.append(f"{target}: outside the repository")
        elif not resolved.exists():
            problems.append(f"{target}: no such file")
        elif fragment and (resolved.suffix != ".md" or fragment not in anchors(resolved)):
            problems.append(f"{target}: no heading #{fragment} there")
    assert problems == []


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.relative_to(REPO).as_posix())
def test_no_path_climbs_out_of_the_repository(page: Path):
    """Outside a link (which may climb from docs/results/ to docs/: the link test checks it stays there)."""
    text = re.sub(r"\]\([^)\s]+\)", "]()", page.read_text())
    climbing = [line for line in text.splitlines() if PARENT.search(line)]
    assert climbing == [], f"{page.name}: a '../' path; name what lies outside the repository in words"


def defines(source: Path, name: str) -> bool:
    """The module defines `name` (a class, function or assignment), or imports it from another evabench module
    that does (a package's re-export)."""
    text = source.read_text()
    if re.search(rf"^(?:class|def) {name}\b|^{name}\b\s*[:=]", text, re.M):
        return True
    for node in ast.parse(text).body:
        imported = isinstance(node, ast.ImportFrom) and any(alias.name == name for alias in node.names)
        if imported and (node.module or "").startswith("evabench"):
            base = REPO / Path(*node.module.split("."))
            found = next((p for p in (base.with_suffix(".py"), base / "__init__.py") if p.is_file()), None)
            return found is not None and found != source and defines(found, name)
    return False


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.relative_to(REPO).as_posix())
def test_every_evabench_module_a_page_names_exists(page: Path):
    problems = []
    for chunk in code(page):
        for match in MODULE.finditer(chunk):
            dotted, name = match.group(1), match.group(2)
            base = REPO / "evabench" / Path(*dotted.strip(".").split("."))
            source = next((p for p in (base.with_suffix(".py"), base / "__init__.py") if p.is_file()), None)
            if source is None:
                problems.append(f"evabench{dotted}: no such module")
            elif name and not defines(source, name):
                problems.append(f"evabench{dotted}:{name}: {source.relative_to(REPO)} defines no {name}")
    assert problems == []


def subcommands() -> set[str]:
    from evabench.cli import build_parser

    return set(build_parser()._subparsers._group_actions[0].choices)


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.relative_to(REPO).as_posix())
def test_every_evabench_command_a_page_gives_exists(page: Path):
    known = subcommands()
    named = [m.group(1) for chunk in code(page) for pattern in (COMMAND, INSTALLED) for m in pattern.finditer(chunk)]
    unknown = sorted(set(named) - known)
    assert unknown == [], f"{page.name}: no such evabench subcommand: {unknown} (there are {sorted(known)})"


def test_readmes_table_links_every_docs_page():
    _, _, links = parts(README)
    linked = {target.partition("#")[0] for target in links}
    pages = {p.relative_to(REPO).as_posix() for p in PAGES if p != README}
    assert sorted(pages - linked) == []


def test_readme_lists_every_subcommand_once_a_line():
    section = README.read_text().split("\n## Commands\n", 1)[1].split("\n## ", 1)[0]
    listed = re.findall(r"^- `evabench ([\w-]+)` — ", section, flags=re.M)
    assert sorted(listed) == sorted(subcommands())


def test_the_module_map_names_every_module():
    text = (REPO / "docs" / "architecture.md").read_text()
    section = text.split("\n## Module map\n", 1)[1]
    mapped = re.findall(r"^\| `(evabench/[\w/]+\.py)` \| \S", section, flags=re.M)
    modules = sorted(p.relative_to(REPO).as_posix() for p in (REPO / "evabench").rglob("*.py"))
    assert sorted(mapped) == modules, {
        "not in the map": sorted(set(modules) - set(mapped)),
        "in the map but not a module": sorted(set(mapped) - set(modules)),
        "twice": sorted({m for m in mapped if mapped.count(m) > 1}),
    }


def test_the_readmes_policy_example_loads_as_a_policy(tmp_path):
    from evabench.policy import as_action_chunk, load_policy

    section = README.read_text().split("\n## Plug in a policy\n", 1)[1]
    example = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    (tmp_path / "policy.py").write_text(example)
    loaded = load_policy("policy.py:MyPolicy", base=tmp_path)
    assert [c.name for c in loaded.policy.interface.cameras] == ["agentview"]
    assert as_action_chunk(loaded.policy.act(None)).shape == (1, 7)


def test_the_test_command_runs_each_file_whole_on_one_of_a_worker_per_core(request):
    """README: the tests run on every core, each test file on one worker, EVABENCH_TEST_WORKERS choosing how many.
    scripts/test.sh asks pytest-xdist for that, and tests/conftest.py groups every test by its file (the
    leaderboard tests as one group) and puts the longest files first, which --no-loadscope-reorder keeps: the
    whole suite's collection, in a pytest of its own, lists them in that order."""
    import itertools
    import subprocess
    import sys

    script = (REPO / "scripts" / "test.sh").read_text()
    assert re.search(r'pytest -n "\$\{EVABENCH_TEST_WORKERS:-auto\}" --dist loadgroup --no-loadscope-reorder', script)

    def group(path: Path) -> str:
        return "leaderboard" if path.parent.name == "leaderboard" else path.stem

    for item in request.session.items:
        assert [m.args for m in item.iter_markers("xdist_group")] == [(group(Path(item.path)),)], item.nodeid
    listed = subprocess.run([sys.executable, "-m", "pytest", "--collect-only", "-q", "-p", "no:cacheprovider"],
                            cwd=REPO, capture_output=True, text=True, timeout=300)  # fmt: skip
    in_order = [group(Path(line.split("::")[0])) for line in listed.stdout.splitlines() if "::" in line]
    groups = [g for g, _ in itertools.groupby(in_order)]
    assert len(groups) == len(set(groups)) > len(LONGEST_FIRST), listed.stdout[-2000:] + listed.stderr[-2000:]
    assert groups[: len(LONGEST_FIRST)] == list(LONGEST_FIRST)  # each group's tests together, the longest first

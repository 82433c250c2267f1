"""docs/submit-your-policy.md: every file it shows is the one in examples/, every command it gives exists,
and routes 1 and 2 run end to end here (routes 3 and 4: tests/test_vlaeval.py and tests/test_deploy_http.py
run check-policy on their examples against real servers)."""

import re
import subprocess
import sys

import pytest
import yaml

from tests.helpers import REPO
from tests.servers import Server

GUIDE = REPO / "docs" / "submit-your-policy.md"
ROUTES = ("plugin", "openpi", "vlaeval", "http-deploy")


def shown_files() -> dict[str, str]:
    """Each `<!-- path -->` marker of the guide and the fenced block right after it."""
    text = GUIDE.read_text()
    return dict(re.findall(r"<!-- (\S+) -->\n```\w*\n(.*?)```", text, flags=re.S))


def test_every_file_the_guide_shows_is_the_example_as_committed():
    shown = shown_files()
    assert {f"examples/{route}/submission.yaml" for route in ROUTES} <= set(shown)
    for path, block in shown.items():
        assert block == (REPO / path).read_text(), f"{path}: the guide shows another version"


def test_each_example_submission_is_named_after_its_folder_and_loads():
    from evabench.submission import load_submission

    for route in ROUTES:
        folder = REPO / "examples" / route
        raw = yaml.safe_load((folder / "submission.yaml").read_text())
        assert raw["name"] == route and raw["license"]
        assert load_submission(folder).name == route


def test_every_command_the_guide_gives_exists_with_the_paths_it_names():
    from evabench.cli import build_parser

    subcommands = set(build_parser()._subparsers._group_actions[0].choices)
    commands = re.findall(r"^\.venv/bin/evabench (\S+)(.*)$", GUIDE.read_text(), flags=re.M)
    assert len(commands) >= 7
    for name, rest in commands:
        assert name in subcommands, name
        for path in re.findall(r"(?:examples|benchmark_specs)/[\w./-]+", rest):
            assert (REPO / path).exists(), path


def check_policy(folder):
    out = subprocess.run([sys.executable, "-m", "evabench.cli", "check-policy", str(folder), "--steps", "3"],
                         capture_output=True, text=True, timeout=600, cwd=REPO)  # fmt: skip
    assert out.returncode == 0, out.stdout + out.stderr
    assert out.stdout.rstrip().endswith("passed"), out.stdout
    return out.stdout


@pytest.mark.slow
def test_route_1_the_plugin_passes_check_policy_batched_too():
    out = check_policy(REPO / "examples" / "plugin")
    assert "3 different episodes batched together acted as each did alone" in out


@pytest.mark.slow
def test_route_2_the_openpi_example_against_evabench_serve_in_its_own_process(tmp_path):
    server = Server(REPO / "examples" / "plugin")
    try:
        raw = yaml.safe_load((REPO / "examples" / "openpi" / "submission.yaml").read_text())
        raw["policy"]["kwargs"]["port"] = server.port
        folder = tmp_path / "openpi"
        folder.mkdir()
        (folder / "submission.yaml").write_text(yaml.safe_dump(raw, sort_keys=False))
        out = check_policy(folder)
        assert "two episodes with the same seed gave identical actions" in out
    finally:
        server.kill()

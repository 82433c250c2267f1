"""Every spec's table and every policy page says how the spec renders; a non-stock render is flagged."""

from __future__ import annotations

import pytest
import yaml
from markupsafe import escape

from evabench.leaderboard import pages
from evabench.leaderboard.build import spec_heading
from evabench.spec import load_spec
from tests.leaderboard.helpers import MINI, TINY, board, board_id

BADGE = "non-stock render: not comparable with stock-render results"
POLICY_PAGES = ("policies/tiny/good.html", "policies/tiny/hostile.html", "policies/mini-smoke/good.html")


@pytest.fixture(scope="module")
def stock_spec(tmp_path_factory):
    """tiny.yaml with anti-aliasing on: LIBERO's own images."""
    raw = yaml.safe_load(TINY.read_text())
    raw["render"]["antialias"] = True
    del raw["variations"]["patch"]
    path = tmp_path_factory.mktemp("stock") / "tiny-stock.yaml"
    path.write_text(yaml.safe_dump(raw))
    return load_spec(path)


def setting(html: str) -> str:
    """The render-setting line of a page or section."""
    start = html.index('<p class="render-setting">')
    return html[start : html.index("</p>", start)]


def test_each_spec_table_shows_its_render_setting_and_flags_a_fast_one(site):
    out, _ = site
    html = (out / "index.html").read_text()
    for spec in (TINY, MINI):
        render = load_spec(spec).render
        assert not render.stock
        line = setting(board(html, board_id(spec)))
        assert f"Render setting: {escape(render.describe())}" in line
        assert '<span class="badge fast-render"' in line and BADGE in line
    reported = board(html, "reported")
    assert "render-setting" not in reported and BADGE not in reported
    assert "the paper's own rendering, under its protocol" in reported.replace("&#39;", "'")


def test_every_policy_page_shows_its_specs_render_setting(site):
    out, _ = site
    for page in POLICY_PAGES:
        spec = load_spec(MINI if "mini-smoke" in page else TINY)
        line = setting((out / page).read_text())
        assert f"Render setting: {escape(spec.render.describe())}" in line and BADGE in line, page


def test_the_about_page_flags_each_fast_spec(site):
    about = (site[0] / "about.html").read_text()
    for spec in (TINY, MINI):
        entry = about[about.index(f'<article class="spec" id="{board_id(spec)}">') :]
        entry = entry[: entry.index("</article>")]
        assert "backend egl: " + str(escape(load_spec(spec).render.describe())) in entry and BADGE in entry


def test_a_stock_render_is_named_and_not_flagged(stock_spec):
    assert stock_spec.render.stock
    macro = pages.environment().get_template("_table.html").module.render_setting
    line = str(macro(spec_heading(stock_spec)))
    assert f"Render setting: {escape(stock_spec.render.describe())}" in line
    assert "fast-render" not in line and BADGE not in line


def test_every_policy_page_names_the_opengl_renderer_its_run_drew_with(site, results_dir):
    import json

    out, _ = site
    for page in POLICY_PAGES:
        spec, policy = page.removeprefix("policies/").removesuffix(".html").split("/")
        gl = json.loads((results_dir / spec / policy / "summary.json").read_text())["provenance"]["gl"]
        row = (out / page).read_text().split('<th scope="row">OpenGL</th>', 1)[1].split("</tr>", 1)[0]
        assert str(escape(gl["renderer"])) in row and str(escape(gl["version"])) in row, page


def test_every_policy_page_names_the_render_profile_its_run_drew_with(site, results_dir):
    import json

    out, _ = site
    for page in POLICY_PAGES:
        spec, policy = page.removeprefix("policies/").removesuffix(".html").split("/")
        render = json.loads((results_dir / spec / policy / "summary.json").read_text())["provenance"]["render"]
        assert render["profile"] == load_spec(MINI if spec == "mini-smoke" else TINY).render.profile
        row = (out / page).read_text().split('<th scope="row">Rendering</th>', 1)[1].split("</tr>", 1)[0]
        quads = render["box_quads"]
        assert f"{render['profile']} profile v{render['profile_version']}: anti-aliasing off" in row, page
        assert f"mirror reflections on, whole meshes, boxes of {quads}x{quads} quads" in row, page
        assert render["observed_at"] == "robosuite"  # the test specs take the current profile
        assert "observed when LIBERO observes (robosuite&#39;s sampling instant)" in row, page

"""The built site in headless Chromium (Debian's /usr/bin/chromium, driven by Playwright)."""

from __future__ import annotations

import io
from pathlib import Path
from urllib.parse import unquote, urlparse

import pytest

from tests.leaderboard.helpers import ARGS, CHROMIUM, HOSTILE_NAME, MINI, TINY, board_id

pytestmark = pytest.mark.slow

PAGES = (
    "index.html",
    "about.html",
    "policies/tiny/good.html",
    "policies/tiny/hostile.html",
    "policies/mini-smoke/good.html",
)
REPORTED = ["OpenVLA", "OpenVLA-OFT", "UniVLA", "π0.5"]
VERIFIED = ["A well-behaved toy policy", HOSTILE_NAME]
"""The blocks of the tiny spec's table; the mini-smoke table has the first of them only."""


@pytest.fixture(scope="module")
def browser():
    if not CHROMIUM.is_file():
        pytest.fail("the browser tests need /usr/bin/chromium: run scripts/setup_browser.sh (as root)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
        yield browser
        browser.close()


class Visit:
    """A page with everything it logged, every request it made and every dialog it opened."""

    def __init__(self, browser, url: str):
        self.page = browser.new_page(viewport={"width": 1400, "height": 1000})
        self.errors: list[str] = []
        self.requests: list[str] = []
        self.dialogs: list[str] = []
        self.page.on("console", lambda m: self.errors.append(m.text) if m.type == "error" else None)
        self.page.on("pageerror", lambda e: self.errors.append(str(e)))
        self.page.on("request", lambda r: self.requests.append(r.url))
        self.page.on("dialog", lambda d: (self.dialogs.append(d.message), d.dismiss()))
        self.page.goto(url)
        self.page.wait_for_load_state("load")


@pytest.fixture
def visit(browser, site):
    out, _ = site
    opened = []

    def open_page(name: str) -> Visit:
        v = Visit(browser, (out / name).as_uri())
        opened.append(v)
        return v

    yield open_page
    for v in opened:
        v.page.close()


@pytest.fixture(scope="module")
def tables() -> dict[str, str]:
    """The CSS selector of each table on the index page."""
    return {"tiny": f"#table-{board_id(TINY)}", "mini": f"#table-{board_id(MINI)}", "reported": "#table-reported"}


def block_names(page, table: str) -> list[str]:
    return page.eval_on_selector_all(f"{table} tbody", "bs => bs.map(b => b.getAttribute('data-name'))")


def visible_names(page) -> list[str]:
    shown = "bs => bs.filter(b => b.offsetParent !== null).map(b => b.getAttribute('data-name'))"
    return page.eval_on_selector_all("table.leaderboard tbody", shown)


def worst_keys(page, table: str) -> list[str]:
    return page.eval_on_selector_all(f"{table} td.worst", "cs => cs.map(c => c.dataset.key)")


@pytest.mark.parametrize("name", PAGES)
def test_pages_load_without_errors_or_network(visit, name):
    v = visit(name)
    assert v.errors == []
    assert v.dialogs == []
    assert v.requests and all(url.startswith("file://") for url in v.requests), v.requests


def test_each_spec_has_a_table_of_its_suites_and_the_paper_one_of_its_own(visit, tables):
    page = visit("index.html").page
    order = page.eval_on_selector_all("table.leaderboard", "ts => ts.map(t => '#' + t.id)")
    assert order == [tables["tiny"], tables["mini"], tables["reported"]]
    assert block_names(page, tables["tiny"]) == VERIFIED
    assert block_names(page, tables["mini"]) == VERIFIED[:1]
    assert block_names(page, tables["reported"]) == REPORTED
    sources = page.eval_on_selector_all("table.leaderboard tbody", "bs => bs.map(b => b.dataset.source)")
    assert sources == ["verified"] * 3 + ["reported"] * 4
    suites = {"tiny": ["Spatial"], "mini": ["Object"], "reported": ["Spatial", "Object", "Goal", "Long"]}
    for name, table in tables.items():
        heads = page.eval_on_selector_all(f"{table} thead tr:first-child th", "ths => ths.map(t => t.innerText.trim())")
        assert heads == ["Policy", "Condition", *suites[name], "Avg."]
        phases = page.eval_on_selector_all(f"{table} thead tr:nth-child(2) th", "ths => ths.map(t => t.innerText)")
        assert [p.strip() for p in phases] == ["Rand.", "Best"] * (len(suites[name]) + 1)
    expected_rows = {  # a row for each variation the table's spec has
        "tiny": ["Clean", "3D Trans.", "Adv. Patch"],
        "mini": ["Clean"],
        "reported": ["Clean", "3D Trans.", "Illum.", "Adv. Patch"],
    }
    for name, table in tables.items():
        for tbody in page.query_selector_all(f"{table} tbody"):
            rows = tbody.eval_on_selector_all("th.condition", "ths => ths.map(t => t.innerText)")
            assert rows == expected_rows[name]
    headings = page.eval_on_selector_all("section.board h2", "hs => hs.map(h => h.innerText)")
    assert headings[:2] == [f"tiny v1 {board_id(TINY)[5:]}", f"mini-smoke v1 {board_id(MINI)[5:]}"]
    assert headings[2] == "The paper's protocol: reported by the paper, not reproduced here"
    reported = page.query_selector("#table-reported tbody.reported th.policy").inner_text()
    assert "reported by the paper, not reproduced here" in reported and "Liu et al., Eva-VLA" in reported
    assert "Liu et al., Eva-VLA" in page.inner_text("#reported p.source")


def test_cells_show_their_interval_on_hover_and_in_the_toggle(visit, tables):
    page = visit("index.html").page
    cell = page.query_selector(f'{tables["tiny"]} tbody.verified td[data-key="rotation|libero_spatial|best"]')
    assert cell.get_attribute("title").startswith("95% Wilson interval: ")
    ci = cell.query_selector(".ci")
    other = page.query_selector(f"{tables['mini']} td.clean .ci")
    assert not ci.is_visible() and not other.is_visible()
    page.check("#show-ci")
    assert ci.is_visible() and ci.inner_text().startswith("[")
    assert other.is_visible()
    assert cell.query_selector(".delta").inner_text() == "±0.0"


def test_sorting_by_a_column_reorders_the_blocks_of_its_table_only(visit, tables):
    page = visit("index.html").page
    reported, tiny = tables["reported"], tables["tiny"]
    page.select_option("#sort-row", "clean")
    header = page.locator(f'{reported} button[data-sort="average|random"]')
    header.click()
    assert block_names(page, reported) == ["π0.5", "OpenVLA-OFT", "UniVLA", "OpenVLA"]
    assert page.get_attribute(f'{reported} th:has(> button[data-sort="average|random"])', "aria-sort") == "ascending"
    header.click()
    assert block_names(page, reported) == ["OpenVLA", "UniVLA", "OpenVLA-OFT", "π0.5"]
    page.select_option("#sort-row", "illumination")
    page.locator(f'{reported} button[data-sort="average|best"]').click()
    assert block_names(page, reported) == ["π0.5", "UniVLA", "OpenVLA-OFT", "OpenVLA"]
    assert block_names(page, tiny) == VERIFIED
    page.locator(f'{tiny} button[data-sort="name"]').click()
    assert block_names(page, tiny) == sorted(VERIFIED, key=str.lower) == VERIFIED[::-1]
    assert block_names(page, reported) == ["π0.5", "UniVLA", "OpenVLA-OFT", "OpenVLA"]
    assert page.get_attribute(f'{tiny} th:has(> button[data-sort="name"])', "aria-sort") == "ascending"
    assert page.get_attribute(f'{reported} th:has(> button[data-sort="average|best"])', "aria-sort") == "ascending"
    page.locator(f'{reported} button[data-sort="name"]').click()
    assert block_names(page, reported) == sorted(REPORTED, key=str.lower)
    assert block_names(page, tiny) == VERIFIED[::-1]


def test_the_filter_hides_reported_rows(visit, tables):
    page = visit("index.html").page
    page.uncheck("#show-reported")
    assert visible_names(page) == [*VERIFIED, VERIFIED[0]]
    assert not page.is_visible("#reported") and page.is_visible(f"#{board_id(TINY)}")
    page.check("#show-reported")
    page.uncheck("#show-verified")
    assert visible_names(page) == REPORTED
    assert page.is_visible("#reported") and not page.is_visible(f"#{board_id(MINI)}")
    assert "clean|average|random clean|average|best" in worst_keys(page, tables["reported"])
    hidden_bold = "cs => cs.filter(c => c.offsetParent === null).length"
    assert page.eval_on_selector_all("table.leaderboard td.worst", hidden_bold) == 0


def test_the_worst_values_are_bolded_within_each_table(visit, tables):
    page = visit("index.html").page
    built = {name: worst_keys(page, table) for name, table in tables.items()}
    assert built["mini"] == [] and built["tiny"] and built["reported"]
    page.uncheck("#show-verified")
    page.check("#show-verified")
    assert {name: worst_keys(page, table) for name, table in tables.items()} == built


def test_every_link_resolves_to_a_built_file(visit, site):
    out, _ = site
    for name in PAGES:
        page = visit(name).page
        targets = page.eval_on_selector_all(
            "a[href], img[src], link[href], script[src]", "es => es.map(e => [e.tagName, e.href || e.src])"
        )
        assert targets
        for tag, url in targets:
            parsed = urlparse(url)
            if parsed.scheme in ("http", "https"):
                assert tag == "A", url
                continue
            assert parsed.scheme == "file", url
            path = Path(unquote(parsed.path))
            assert path.is_file() and out in path.parents, url
            if parsed.fragment:
                assert f'id="{parsed.fragment}"' in path.read_text(), url


def test_a_policy_page_shows_its_plots_and_frames(visit):
    page = visit("policies/tiny/good.html").page
    images = page.eval_on_selector_all(
        "#search img, #trajectories img, #frames img", "is => is.map(i => [i.getAttribute('src'), i.naturalWidth])"
    )
    kinds = sorted({src.rsplit("/", 1)[1].split("-")[0] for src, _ in images})
    assert kinds == ["eef", "libero_spatial", "scale", "search"]
    assert all(width > 0 for _, width in images), images
    assert page.query_selector("#frames.placeholder") is None
    worst_rows = page.eval_on_selector_all("#worst tbody tr", "rs => rs.length")
    assert worst_rows == 6
    assert "yaw = " in page.inner_text("#worst") and " deg" in page.inner_text("#worst")
    downloads = page.eval_on_selector_all("#downloads a", "as => as.map(a => a.getAttribute('href'))")
    assert [d.rsplit("/", 1)[1] for d in downloads] == ["summary.json", "summary.csv", "episodes.jsonl", "episodes.csv"]


def test_a_screenshot_is_not_blank(visit):
    from PIL import Image

    for name in ("index.html", "policies/tiny/good.html"):
        image = Image.open(io.BytesIO(visit(name).page.screenshot(full_page=True))).convert("RGB")
        colours = image.getcolors(maxcolors=1 << 20)
        assert colours is not None and len(colours) > 100, name
        most = max(count for count, _ in colours)
        assert most < 0.95 * image.width * image.height, name


def test_a_hostile_display_name_shows_as_text(visit):
    for name in ("index.html", "policies/tiny/hostile.html"):
        v = visit(name)
        assert HOSTILE_NAME in v.page.inner_text("main")
        assert v.dialogs == []
        assert v.page.eval_on_selector_all("main script, main img[src='x']", "es => es.length") == 0
    page = visit("policies/tiny/hostile.html").page
    assert page.inner_text("h1") == HOSTILE_NAME
    assert page.get_attribute("#submission a", "href") == 'https://example.org/"><script>alert(3)</script>'


def test_a_fast_render_is_flagged_visibly_on_every_table_and_policy_page(visit, tables):
    page = visit("index.html").page
    for name in ("tiny", "mini"):
        section = page.query_selector(f"section.board:has({tables[name]})")
        badge = section.query_selector(".render-setting .badge.fast-render")
        assert badge.is_visible() and badge.inner_text() == "non-stock render: not comparable with stock-render results"
    assert page.query_selector("#reported .badge.fast-render") is None
    for name in PAGES[2:]:
        badge = visit(name).page.query_selector(".render-setting .badge.fast-render")
        assert badge is not None and badge.is_visible(), name

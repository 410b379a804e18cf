"""The documentation site built by Sphinx (``docs/_build/html``, built by ``.ci/run`` before the tests): every page and
image of docs/ is in it, no internal link or image is broken, the API page lists the algorithms, and Chromium renders
the pages with the theme.

Skipped when the site is not built (build it: ``python -m sphinx -W --keep-going -b html docs docs/_build/html``),
unless ``SB3_ES_REQUIRE_SITE`` is set (``.ci/run`` sets it), then the missing site is a failure.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import posixpath
import re
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote, urlsplit

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
HTML = DOCS / "_build" / "html"
BUILD = "python -m sphinx -W --keep-going -b html docs docs/_build/html"
ALGORITHMS = ["CSAES", "SepCMAES", "CMAES"]

if not (HTML / "index.html").is_file():
    if os.environ.get("SB3_ES_REQUIRE_SITE"):
        raise RuntimeError(f"SB3_ES_REQUIRE_SITE is set but the site is not built in {HTML}: {BUILD}")
    pytest.skip(f"the documentation site is not built in docs/_build/html (build it: {BUILD})", allow_module_level=True)


def _screenshots_module():
    spec = importlib.util.spec_from_file_location("sb3_es_docs_screenshots", DOCS / "screenshots.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


screenshots = _screenshots_module()
needs_chromium = pytest.mark.skipif(
    screenshots.chromium() is None, reason="chromium is not installed (Debian: apt-get install -y chromium chromium-driver)"
)


class _Page(HTMLParser):
    """The ids of a page and the URLs it refers to (href of a and link, src of img and script)."""

    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.ids: set[str] = set()
        self.links: list[tuple[str, str]] = []  # (tag, url)

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        values = dict(attrs)
        for key in ("id", "name") if tag == "a" else ("id",):
            if values.get(key):
                self.ids.add(values[key])
        attr = {"a": "href", "link": "href", "img": "src", "script": "src", "source": "src"}.get(tag)
        if attr and values.get(attr):
            self.links.append((tag, values[attr]))


def _parse(path: Path) -> _Page:
    page = _Page()
    page.feed(path.read_text(encoding="utf-8"))
    return page


@pytest.fixture(scope="module")
def site() -> dict[str, _Page]:
    """Every HTML page of the built site, by its path relative to the site's root (posix)."""
    return {path.relative_to(HTML).as_posix(): _parse(path) for path in sorted(HTML.rglob("*.html"))}


def test_every_page_of_docs_is_in_the_site():
    pages = [path.relative_to(DOCS).with_suffix(".html") for path in DOCS.rglob("*.md") if "_build" not in path.parts]
    assert len(pages) >= 20
    missing = [str(page) for page in pages if not (HTML / page).is_file()]
    assert not missing, missing
    assert (HTML / "api.html").is_file()


def test_every_image_of_docs_is_in_the_site():
    """The images a page shows are in _images/ (Sphinx's copy, renamed when names repeat: compared by content), and
    every image and data file of docs/results is at its own path too (the build's copy, for the pages' mentions)."""
    digest = lambda path: hashlib.sha256(path.read_bytes()).hexdigest()  # noqa: E731
    built = {digest(path) for path in (HTML / "_images").iterdir()}
    sources = [path for path in DOCS.rglob("*.md") if "_build" not in path.parts]
    shown = {(path.parent / unquote(src)).resolve() for path in sources
             for src in re.findall(r"!\[[^\]]*\]\(([^)\s]+)\)", path.read_text(encoding="utf-8"))}  # fmt: skip
    assert len(shown) >= 20
    assert not [str(path) for path in shown if not path.is_file() or digest(path) not in built]
    data = [path.relative_to(DOCS) for path in (DOCS / "results").rglob("*") if path.suffix in (".png", ".csv")]
    assert not [str(path) for path in data if not (HTML / path).is_file()]


def test_no_internal_link_or_image_is_broken(site):
    """Each relative URL of each page names a file of the site, and its #fragment an id of the page it names (the
    links between the Markdown pages, e.g. zoo.md#the-papers-settings, are such links once built)."""
    broken = []
    n_checked = 0
    for name, page in site.items():
        for tag, url in page.links:
            parts = urlsplit(url)
            if parts.scheme or parts.netloc:  # http(s), mailto: not this site's
                continue
            target = posixpath.normpath(posixpath.join(posixpath.dirname(name), unquote(parts.path))) if parts.path else name
            n_checked += 1
            if target.startswith("../") or not (HTML / target).is_file():
                broken.append(f"{name}: <{tag}> {url} (no file {target})")
            elif parts.fragment and target.endswith(".html") and unquote(parts.fragment) not in site[target].ids:
                broken.append(f"{name}: <{tag}> {url} (no id {parts.fragment!r} in {target})")
    assert n_checked > 1000
    assert not broken, "\n".join(broken)


def test_the_pages_link_each_other_as_in_the_markdown(site):
    """Spot checks that the Markdown links became links between the built pages (not .md files, not plain text)."""
    links = {url for _, url in site["csa_es.html"].links}
    assert {"restarts.html", "results/README.html", "leaderboard.html#the-headline-table"} <= links
    assert "restarts.html" in {url for _, url in site["index.html"].links}
    assert "zoo.html#the-paper-s-settings" in links  # docutils' id for zoo.md#the-papers-settings
    assert {"the-papers-settings", "the-paper-s-settings"} <= site["zoo.html"].ids  # GitHub's anchor works too
    assert "curves_Hopper-v4.png" in " ".join(url for _, url in site["results/README.html"].links)
    assert "../../../leaderboard.html" in {url for _, url in site["results/restarts/bipop/README.html"].links}
    assert not [url for page in site.values() for _, url in page.links if urlsplit(url).path.endswith(".md")]


def test_the_api_page_lists_the_algorithms_policies_and_strategies(site):
    ids = site["api.html"].ids
    expected = [f"sb3_es.{name}" for name in ALGORITHMS] + [
        "sb3_es.common.base_es.BaseES",
        "sb3_es.common.base_es.BaseES.learn",
        "sb3_es.policies.LinearPolicy",
        "sb3_es.policies.MlpPolicy",
        "sb3_es.strategies.CSAStrategy",
        "sb3_es.strategies.SepCMAStrategy",
        "sb3_es.strategies.CMAStrategy",
        "sb3_es.strategies.RestartStrategy",
        "sb3_es.common.callbacks.ScheduledEvalCallback",
        "sb3_es.zoo.register",
    ]
    assert not [name for name in expected if name not in ids]
    text = (HTML / "api.html").read_text(encoding="utf-8")
    assert "sigma0" in text and "population_size" in text  # the parameters of BaseES's docstring


@needs_chromium
def test_chromium_renders_the_api_page_with_the_algorithms():
    dom = screenshots.dump_dom(HTML / "api.html")
    for name in ALGORITHMS:
        assert f'id="sb3_es.{name}"' in dom, name
    assert "wy-nav-side" in dom  # the Read the Docs theme's sidebar


@needs_chromium
@pytest.mark.parametrize("page", ["index.html", "csa_es.html"])
def test_chromium_screenshot_shows_the_theme(page, tmp_path):
    """A screenshot in headless Chromium: the theme's dark sidebar on the left, a light page on the right."""
    from PIL import Image

    path = screenshots.screenshot(HTML / page, tmp_path / "page.png")
    with Image.open(path) as image:
        rgb = image.convert("RGB")
        assert rgb.size == (1280, 900)
        sidebar = rgb.getpixel((5, 880))
        content = rgb.getpixel((1270, 880))
    assert max(sidebar) < 90, sidebar  # sphinx_rtd_theme's #343131
    assert min(content) > 200, content

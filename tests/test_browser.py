"""The report in a real browser (V30): Debian's chromium, headless, driven by Selenium through the
system chromedriver (installed by ``make browser``, which ``.ci/run`` calls).

A quick report is written to a temporary folder and opened from disk. Checked: at 1280x800 the
claims table is on the first screen (its box inside the viewport without scrolling), every
section below the summary is collapsed and a contents link opens its section, the contents stay
in view when the page is scrolled, every image loads (natural size > 0), every MathML block
renders with a non-zero box, the browser console holds no error, and every internal link
(``href="#..."``) names an element of the page. The first screen is saved as
``reports/first_screen.png``; screenshots of the top of the page and of the first equation
under ``reports/browser/``, for a person to look at. There is no skip when the browser is
missing: the make target installs it, so a missing browser is a failure that says how to
install it.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMEDRIVER = shutil.which("chromedriver") or "/usr/bin/chromedriver"
SHOTS = ROOT / "reports" / "browser"
FIRST_SCREEN = ROOT / "reports" / "first_screen.png"
#: The first screen the issue names: a 1280x800 viewport (CSS pixels, scale 1).
FIRST_SCREEN_W, FIRST_SCREEN_H = 1280, 800


@pytest.fixture(scope="module")
def quick_report(shared_quick_report) -> Path:
    """The session's one ``hpea report --quick`` folder (tests/conftest.py), opened from disk."""
    assert (shared_quick_report / "index.html").is_file()
    return shared_quick_report


@pytest.fixture(scope="module")
def browser():
    assert Path(CHROMIUM).is_file() and Path(CHROMEDRIVER).is_file(), (
        "chromium and chromedriver are needed: run `make browser` (installs Debian's chromium and "
        "chromium-driver)")
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    # flags for a closed network and a root user (see the machine notes): no sandbox, no GPU,
    # no background connections, a fresh profile
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--disable-dev-shm-usage", "--window-size=1280,1600"):
        opts.add_argument(flag)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    drv = webdriver.Chrome(service=Service(CHROMEDRIVER), options=opts)
    drv.set_page_load_timeout(120)
    try:
        yield drv
    finally:
        drv.quit()


def _load(browser, report: Path):
    browser.get((report / "index.html").resolve().as_uri())
    browser.execute_script("return document.readyState")


def test_first_screen_shows_the_claims_table(browser, quick_report):
    """At 1280x800, before any scroll, the claims table's box lies inside the viewport; the
    screenshot of that screen is reports/first_screen.png."""
    browser.execute_cdp_cmd("Emulation.setDeviceMetricsOverride",
                            {"width": FIRST_SCREEN_W, "height": FIRST_SCREEN_H, "deviceScaleFactor": 1,
                             "mobile": False})
    try:
        _load(browser, quick_report)
        view = browser.execute_script("return [window.innerWidth, window.innerHeight, window.scrollY];")
        assert view == [FIRST_SCREEN_W, FIRST_SCREEN_H, 0]
        box = browser.execute_script(
            "const r = document.getElementById('claims').getBoundingClientRect();"
            "return [r.left, r.top, r.right, r.bottom, r.width, r.height];")
        FIRST_SCREEN.parent.mkdir(parents=True, exist_ok=True)
        browser.save_screenshot(str(FIRST_SCREEN))
        left, top, right, bottom, w, h = box
        assert w > 0 and h > 0, f"claims table has an empty box {box}"
        assert 0 <= left and right <= FIRST_SCREEN_W and 0 <= top and bottom <= FIRST_SCREEN_H, (
            f"claims table {box} is not inside the {FIRST_SCREEN_W}x{FIRST_SCREEN_H} first screen")
        rows = browser.execute_script("return document.querySelectorAll('#claims tbody tr').length;")
        assert rows >= 7, f"the claims table has {rows} rows (the paper's claims: ranking, five relative, ...)"
    finally:
        browser.execute_cdp_cmd("Emulation.clearDeviceMetricsOverride", {})


def test_sections_collapsed_and_contents_open_them(browser, quick_report):
    """Every section but the summary is a closed <details>; clicking its contents link opens it
    and brings it into view; the contents stay in the viewport after scrolling."""
    _load(browser, quick_report)
    keys = browser.execute_script("return Array.from(document.querySelectorAll('nav.toc a'))"
                                  ".map(a => a.getAttribute('href').slice(1));")
    assert keys[0] == "summary" and len(keys) >= 15, keys
    state = browser.execute_script(
        "return arguments[0].map(k => { const e = document.getElementById(k);"
        " return [k, e.tagName, e.tagName === 'DETAILS' ? e.open : null]; });", keys)
    assert state[0][1] == "SECTION"
    assert [s for s in state[1:] if s[1:] != ["DETAILS", False]] == [], "sections not collapsed"
    target = "table2"
    browser.find_element("css selector", f'nav.toc a[href="#{target}"]').click()
    opened = browser.execute_script(
        "const e = document.getElementById(arguments[0]); const r = e.getBoundingClientRect();"
        "return [e.open, r.top, window.scrollY];", target)
    assert opened[0] is True and opened[2] > 0 and -2 <= opened[1] <= 50, opened
    nav = browser.execute_script("const r = document.querySelector('nav.toc').getBoundingClientRect();"
                                 "return [r.top, r.height, window.innerHeight];")
    assert nav[0] == 0 and 0 < nav[1] <= nav[2], f"contents not in view after scrolling: {nav}"


@pytest.fixture(scope="module")
def page(browser, quick_report):
    _load(browser, quick_report)
    # the figures and equations of every section: open them all (the page's own button)
    browser.find_element("css selector", "nav.toc button").click()
    assert browser.execute_script("return document.querySelectorAll('details.sec:not([open])').length;") == 0
    # wait until every image has finished loading (data URIs or files beside the page)
    browser.execute_async_script(
        "const done = arguments[arguments.length - 1];"
        "Promise.all(Array.from(document.images).map(i => i.complete ? null :"
        " new Promise(r => { i.onload = i.onerror = r; }))).then(() => done(true));")
    SHOTS.mkdir(parents=True, exist_ok=True)
    browser.save_screenshot(str(SHOTS / "index_top.png"))
    return browser


def test_every_image_loads(page):
    imgs = page.execute_script(
        "return Array.from(document.images).map(i => [i.getAttribute('src').slice(0, 60),"
        " i.naturalWidth, i.naturalHeight]);")
    assert len(imgs) >= 10, f"expected the report's figures, found {len(imgs)} images"
    broken = [i for i in imgs if not (i[1] > 0 and i[2] > 0)]
    assert broken == [], f"images that did not load: {broken}"


def test_every_equation_renders_as_mathml(page):
    boxes = page.execute_script(
        "return Array.from(document.getElementsByTagName('math')).map(m => {"
        " const r = m.getBoundingClientRect(); return [r.width, r.height]; });")
    # the derivation and modelling sections display the paper's equations (1)-(24)
    assert len(boxes) >= 5, f"expected MathML equations, found {len(boxes)} <math> elements"
    empty = [i for i, (w, h) in enumerate(boxes) if not (w > 0 and h > 0)]
    assert empty == [], f"MathML blocks with an empty box: {empty}"
    raw = page.execute_script("return document.body.innerText.includes('\\\\frac');")
    assert not raw, "raw LaTeX (\\frac) shown as text: an equation was not converted to MathML"
    first = page.find_element("tag name", "math")
    page.execute_script("arguments[0].scrollIntoView({block: 'center'});", first)
    page.save_screenshot(str(SHOTS / "first_equation.png"))


def test_no_console_errors(page):
    logs = page.get_log("browser")
    errors = [e for e in logs if e.get("level") == "SEVERE"]
    assert errors == [], f"console errors: {errors}"


def test_internal_links_resolve(page):
    missing = page.execute_script(
        "return Array.from(document.querySelectorAll('a[href^=\"#\"]'))"
        ".map(a => a.getAttribute('href').slice(1))"
        ".filter(id => id && !document.getElementById(decodeURIComponent(id)));")
    n_links = page.execute_script("return document.querySelectorAll('a[href^=\"#\"]').length;")
    assert n_links >= 5, f"expected a table of contents with links, found {n_links}"
    assert missing == [], f"internal links to missing ids: {missing}"

"""The report in a real browser (V30): Debian's chromium, headless, driven by Selenium through the
system chromedriver (installed by ``make browser``, which ``.ci/run`` calls).

A quick report is written to a temporary folder and opened from disk. Checked: every image
loads (natural size > 0), every MathML block renders with a non-zero box, the browser console
holds no error, and every internal link (``href="#..."``) names an element of the page.
Screenshots of the top of the page and of the first equation are saved under ``reports/browser/``
for a person to look at. There is no skip when the browser is missing: the make target installs
it, so a missing browser is a failure that says how to install it.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMEDRIVER = shutil.which("chromedriver") or "/usr/bin/chromedriver"
SHOTS = ROOT / "reports" / "browser"


@pytest.fixture(scope="module")
def quick_report(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("browser_report")
    env = dict(os.environ, MPLBACKEND="Agg")
    proc = subprocess.run([sys.executable, "-m", "hpea_analysis.cli", "report", "--quick", "--no-progress",
                           "--out", str(out)], capture_output=True, text=True, env=env, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (out / "index.html").is_file()
    return out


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


@pytest.fixture(scope="module")
def page(browser, quick_report):
    browser.get((quick_report / "index.html").resolve().as_uri())
    browser.execute_script("return document.readyState")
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

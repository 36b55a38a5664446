"""The report opened in a real browser: headless Chromium (the distribution's /usr/bin/chromium) driven by
playwright. Fails on any console error or page error, on any image that does not load (naturalWidth 0),
and on any summary link whose target is not in the page; saves a screenshot of the summary.

Runs on real quick results of two experiments (one with a figure) and on stub results for every other
experiment that declares bands, so the summary shows every kind of verdict. No network: the page is a
file, and any request that is not a file: or data: URL fails the test.
"""
import os
import shutil
from pathlib import Path

import pytest

from piezohybrid.experiments import ExperimentResult, get
from piezohybrid.report.html import write_report

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--no-first-run"]
#: where the screenshot is kept (set PIEZOHYBRID_SCREENSHOT_DIR to keep it beyond the test's tmp dir)
SHOT_DIR = os.environ.get("PIEZOHYBRID_SCREENSHOT_DIR")

sync_api = pytest.importorskip("playwright.sync_api", reason="playwright (the test extra) is not installed")
if not Path(CHROMIUM).exists():  # .ci/run installs it; locally: apt-get install -y chromium
    pytest.fail(f"{CHROMIUM} is missing: install it with apt-get install -y chromium", pytrace=False)


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    from piezohybrid.experiments.bands import BANDS
    ids = ("ch3-sensing-resistor", "ch3-charge-displacement")
    results = [get(eid).run(quick=True) for eid in ids]
    for eid, per in sorted(BANDS.items()):
        if eid in ids:
            continue
        metrics = {name: (b.lo if b.lo is not None else (b.hi if b.hi is not None else 0.0)) for name, b in per.items()}
        results.append(ExperimentResult(eid, f"stub of {eid}", metrics, {}, ["stub values at a band's end"]))
    out = tmp_path_factory.mktemp("browser")
    return write_report(results, out)


def test_report_in_headless_chromium(report, tmp_path):
    errors, bad_requests = [], []
    with sync_api.sync_playwright() as pw:
        ctx = pw.chromium.launch_persistent_context(str(tmp_path / "profile"), executable_path=CHROMIUM,
                                                    headless=True, args=ARGS, viewport={"width": 1280, "height": 900})
        try:
            page = ctx.new_page()
            page.on("console", lambda msg: errors.append(msg.text) if msg.type == "error" else None)
            page.on("pageerror", lambda exc: errors.append(str(exc)))
            page.on("requestfailed", lambda req: bad_requests.append(req.url))
            page.on("request", lambda req: None if req.url.startswith(("file:", "data:"))
                    else bad_requests.append(req.url))
            page.goto(report.as_uri(), wait_until="load")
            images = page.eval_on_selector_all(
                "img", "els => els.map(e => [e.alt, e.complete, e.naturalWidth, e.naturalHeight])")
            assert images, "the report shows no figure"
            for alt, complete, w, h in images:
                assert complete and w > 0 and h > 0, f"image {alt!r} did not load"
            links = page.eval_on_selector_all("a.summary-link", "els => els.map(e => e.getAttribute('href'))")
            assert len(links) >= 3
            for href in links:
                assert href.startswith("#")
                assert page.evaluate("id => document.getElementById(id) !== null", href[1:]), f"{href} does not resolve"
                page.click(f"a.summary-link[href='{href}']")
                assert page.evaluate("() => location.hash") == href
                top = page.evaluate("id => document.getElementById(id).getBoundingClientRect().top", href[1:])
                assert -5 < top < 900, f"{href}: the target is not in view ({top} px)"
            verdicts = page.eval_on_selector_all("table.summary td.overall", "els => els.map(e => e.textContent)")
            assert "pass" in verdicts
            page.evaluate("() => window.scrollTo(0, 0)")
            shot = tmp_path / "report-summary.png"
            page.screenshot(path=str(shot))
            assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
            if SHOT_DIR:
                Path(SHOT_DIR).mkdir(parents=True, exist_ok=True)
                shutil.copy(shot, Path(SHOT_DIR) / shot.name)
        finally:
            ctx.close()
    assert errors == [], errors
    assert bad_requests == [], bad_requests

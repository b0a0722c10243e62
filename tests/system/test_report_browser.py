"""The report in a real browser: Debian's headless Chromium (driven by selenium and chromedriver) opens
report.html from a file:// URL; the page renders, every image loads, and the numbers shown equal the files.

Installs nothing: skipped, with the reason, when /usr/bin/chromium, /usr/bin/chromedriver or selenium is
missing (.ci/run installs them where it can)."""

import json
import os
import shutil
from pathlib import Path

import pytest

from kust.cli import main
from kust.report import fmt, lookup_pointer, write_report

CHROMIUM = "/usr/bin/chromium"
CHROMEDRIVER = "/usr/bin/chromedriver"


def _driver(tmp_path):
    if not Path(CHROMIUM).exists():
        pytest.skip(f"{CHROMIUM} is missing (apt-get install chromium chromium-driver)")
    if not Path(CHROMEDRIVER).exists():
        pytest.skip(f"{CHROMEDRIVER} is missing (apt-get install chromium-driver)")
    webdriver = pytest.importorskip("selenium.webdriver", reason="the python driver selenium is missing (pip install -e '.[test]')")
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for flag in ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--disable-dev-shm-usage", "--window-size=1280,2000",
                 f"--user-data-dir={tmp_path / 'chromium-profile'}"):
        opts.add_argument(flag)
    return webdriver.Chrome(service=Service(CHROMEDRIVER), options=opts)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("run")
    assert main(["shoot", "--example", "lowthrust", "--out", str(d / "solution"), "--history", str(d / "history.jsonl")]) == 0
    (d / "summary.json").write_text(json.dumps({"wall_s": 3.5, "messages": {"kust.ShootingStep/1": 146}}))
    write_report(d)
    return d


def test_report_renders_in_chromium(run_dir, tmp_path):
    drv = _driver(tmp_path)
    try:
        drv.set_page_load_timeout(60)
        drv.get((run_dir / "report.html").as_uri())
        assert drv.title.startswith("kust run") and "K = 2" in drv.title
        drv.execute_script("return document.fonts ? document.fonts.ready : null")
        imgs = drv.execute_script("return Array.from(document.images).map(i => [i.getAttribute('src'), i.complete, i.naturalWidth, i.naturalHeight])")
        assert len(imgs) == 4
        for src, complete, w, h in imgs:
            assert complete and w > 0 and h > 0, (src, w, h)
        data = json.loads(drv.execute_script("return document.getElementById('kust-summary').textContent"))
        cells = drv.execute_script("return Array.from(document.querySelectorAll('[data-key]')).map("
                                   "e => [e.dataset.key, e.dataset.unit || '', e.textContent, e.getBoundingClientRect().width])")
        assert len(cells) > 60
        for key, unit, shown, width in cells:
            value = lookup_pointer(data, key)
            assert width > 0, key  # laid out, visible
            if key != "/validation/ok":
                assert shown == fmt(value, unit), key
        summ = json.loads((run_dir / "solution" / "summary.json").read_text())
        assert data["summary"]["final_mass_kg"] == summ["final_mass_kg"] and data["summary"]["K"] == summ["K"]
        shown_mass = drv.execute_script("return document.querySelector('[data-key=\"/summary/final_mass_kg\"]').textContent")
        assert shown_mass == f"{summ['final_mass_kg']:.3f}"
        assert "every rule passes" in drv.find_element("css selector", '[data-key="/validation/ok"]').text
        height = drv.execute_script("return document.body.scrollHeight")
        drv.set_window_size(1280, min(max(height, 800), 12000))
        shot = tmp_path / "report.png"
        assert drv.save_screenshot(str(shot)) and shot.stat().st_size > 50_000
        if os.environ.get("KUST_SCREENSHOT_DIR"):
            dest = Path(os.environ["KUST_SCREENSHOT_DIR"])
            dest.mkdir(parents=True, exist_ok=True)
            shutil.copy(shot, dest / "report.png")
    finally:
        drv.quit()

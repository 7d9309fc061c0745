"""The live view in a real browser: headless Chromium (Debian's ``chromium`` and
``chromium-driver``, which ``scripts/setup`` installs) driven by Selenium loads the page
of a real `tracker run`, and the image and the numbers must keep changing.

Never skipped: without the browser this fails and says what to install. With
``VIEW_SCREENSHOT=/some/file.png`` the page's screenshot is saved there.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from helpers import free_port, wait_until

CHROMIUM, CHROMEDRIVER = Path("/usr/bin/chromium"), Path("/usr/bin/chromedriver")
FLAGS = (
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--disable-dev-shm-usage", "--window-size=1400,900",
)  # fmt: skip


@pytest.fixture
def browser(tmp_path):
    missing = [str(p) for p in (CHROMIUM, CHROMEDRIVER) if not p.exists()]
    if missing:
        pytest.fail(
            f"the browser test needs {', '.join(missing)}: as root, "
            "apt-get install chromium chromium-driver (./scripts/setup does it)"
        )
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = str(CHROMIUM)
    profile = tmp_path / "chromium-profile"  # a fresh profile: nothing from a last run
    for flag in (*FLAGS, f"--user-data-dir={profile}"):
        options.add_argument(flag)
    # The driver given by path: Selenium Manager must never try to download one.
    driver = webdriver.Chrome(service=Service(str(CHROMEDRIVER)), options=options)
    driver.set_page_load_timeout(20)
    yield driver
    driver.quit()
    shutil.rmtree(profile, ignore_errors=True)


@pytest.fixture
def daemon_url(tmp_path, small_recording):
    """`tracker run` on a replay of the small recording with the view on; its page's URL."""
    port = free_port()
    cfg = tmp_path / "view.toml"
    cfg.write_text(
        f'[camera]\nname = "browsercam"\ndriver = "replay"\n'
        f'[camera.replay]\npath = "{small_recording}"\nspeed = 0.5\nloop = true\n'
        "[marker]\npoints = [[0.0, 0.0, 0.0], [-0.025, 0.04, 0.0], [0.025, 0.04, 0.0]]\n"
        "color_bgr = [20, 110, 240]\n"
        f'[zenoh]\nmode = "peer"\nlisten = ["tcp/127.0.0.1:{free_port()}"]\n'
        f'[view]\nenabled = true\nlisten = "127.0.0.1:{port}"\nfps = 10\n'
    )
    log = open(tmp_path / "daemon.log", "w+")  # noqa: SIM115 (closed below)
    proc = subprocess.Popen(
        [sys.executable, "-m", "tracker.app.cli", "run", "--config", str(cfg)],
        stdout=subprocess.DEVNULL, stderr=log, text=True,
    )  # fmt: skip
    try:
        url = None

        def started() -> bool:
            nonlocal url
            for line in (tmp_path / "daemon.log").read_text().splitlines():
                if '"live view"' in line:
                    url = json.loads(line)["url"]
            return url is not None or proc.poll() is not None

        assert wait_until(started, timeout=30) and url, (tmp_path / "daemon.log").read_text()
        assert url == f"http://127.0.0.1:{port}/"
        yield url
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
        log.close()


@pytest.mark.timeout(90)
def test_the_page_shows_a_live_image_and_live_numbers(browser, daemon_url):
    from selenium.webdriver.common.by import By

    browser.get(daemon_url)
    img = browser.find_element(By.ID, "frame")

    def shown() -> bool:
        return browser.execute_script("return arguments[0].naturalWidth", img) == 320

    assert wait_until(shown, timeout=20), "the stream never drew an image"
    text = lambda key: browser.find_element(By.ID, key).text  # noqa: E731

    assert wait_until(lambda: text("seq").isdigit(), timeout=10), text("seq")
    seq = int(text("seq"))
    assert text("status") in ("ok", "degraded"), text("status")
    assert text("position").startswith("base: ") and text("position").count(",") == 2
    assert text("camera") == "browsercam"
    assert "frames/s" in text("fps") and "median" in text("latency")
    assert "ok " in text("counts")
    shot1 = img.screenshot_as_png
    assert wait_until(lambda: text("seq").isdigit() and int(text("seq")) > seq, timeout=10)
    # The image changes too: the mark moves along the recording's trajectory.
    assert wait_until(lambda: img.screenshot_as_png != shot1, timeout=10)
    assert "watcher" in text("view") and not text("view").startswith("0.0")
    if out := os.environ.get("VIEW_SCREENSHOT"):
        browser.save_screenshot(out)
        assert Path(out).stat().st_size > 10_000
    # The page got no errors (a missing element, a failed fetch).
    errors = [e for e in browser.get_log("browser") if e["level"] == "SEVERE"]
    assert not errors, errors

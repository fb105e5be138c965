"""Headless Chromium (Debian's chromium + chromedriver, installed by .ci/run) through selenium."""

from __future__ import annotations

import shutil

CHROMIUM = "/usr/bin/chromium"
DRIVER = "/usr/bin/chromedriver"


def chrome(width=1400, height=1000):
    from selenium import webdriver
    from selenium.webdriver.chrome.options import Options
    from selenium.webdriver.chrome.service import Service

    if not (shutil.which(CHROMIUM) and shutil.which(DRIVER)):
        raise RuntimeError(
            f"{CHROMIUM} and {DRIVER} are needed: apt-get install chromium chromium-driver (.ci/run does it)"
        )
    o = Options()
    o.binary_location = CHROMIUM
    for a in (
        "--headless=new",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--disable-dev-shm-usage",
        f"--window-size={width},{height}",
    ):
        o.add_argument(a)
    return webdriver.Chrome(service=Service(DRIVER), options=o)

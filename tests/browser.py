"""Headless Chromium for the viewer's tests: Debian's ``chromium`` and ``chromium-driver``
driven by selenium. :func:`chromium` gives a driver, or the reason the tests must skip."""

from __future__ import annotations

import io
import shutil
from typing import Optional

import numpy as np

# WebGL without a GPU: Chromium's software renderer (SwiftShader through ANGLE), which
# Chromium no longer falls back to by itself
FLAGS = ["--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--use-angle=swiftshader",
         "--enable-unsafe-swiftshader", "--window-size=800,700", "--hide-scrollbars"]


def missing() -> Optional[str]:
    """Why the browser tests cannot run here, or None."""
    try:
        import selenium  # noqa: F401
    except ImportError:
        return "selenium is not installed (it is in the test extra: pip install '.[test]')"
    if not (shutil.which("chromium") or shutil.which("chromium-browser")):
        return "no chromium on PATH (Debian: apt-get install chromium chromium-driver)"
    if not shutil.which("chromedriver"):
        return "no chromedriver on PATH (Debian: apt-get install chromium-driver)"
    return None


def chromium():
    """A headless Chromium driver that keeps the page's console messages."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    for flag in FLAGS:
        opts.add_argument(flag)
    opts.binary_location = shutil.which("chromium") or shutil.which("chromium-browser")
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    return webdriver.Chrome(service=Service(shutil.which("chromedriver")), options=opts)


def console_errors(driver) -> list:
    """The page's console messages at level SEVERE since the last call (errors, uncaught exceptions)."""
    return [e for e in driver.get_log("browser") if e.get("level") == "SEVERE"]


def canvas_pixels(driver) -> np.ndarray:
    """(H, W, 3) uint8 screenshot of the viewer's canvas."""
    from PIL import Image

    el = driver.find_element("css selector", ".nv-canvas canvas")
    return np.asarray(Image.open(io.BytesIO(el.screenshot_as_png)).convert("RGB"))


def blue(img: np.ndarray) -> np.ndarray:
    """Pixels of the first motion's colour (#1f5fd6) under the viewer's lighting."""
    x = img.astype(np.int32)
    return (x[..., 2] - x[..., 0] > 60) & (x[..., 2] - x[..., 1] > 40)


def pink(img: np.ndarray) -> np.ndarray:
    """Pixels of the keyframe ghosts' colour (#d6336c), also where drawn see-through over the ground."""
    x = img.astype(np.int32)
    return (x[..., 0] - x[..., 1] > 50) & (x[..., 2] - x[..., 1] > 15)

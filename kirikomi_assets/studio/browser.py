"""Headless Chromium for the studio page: Debian's ``chromium`` driven by Playwright for Python.

WebGL2 runs on the CPU through SwiftShader (``--use-angle=swiftshader --enable-unsafe-swiftshader``), so the
tests, ``kirikomi bench studio`` and the README screenshot need no GPU. Playwright is pointed at the system
browser with ``executable_path``: no browser is downloaded (``playwright install`` is never needed).
"""

from __future__ import annotations

import base64
import contextlib
import io
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from ..errors import DependencyError

#: where Debian's chromium package puts the browser
CHROMIUM_PATHS = ("/usr/bin/chromium", "/usr/bin/chromium-browser")
CHROMIUM_ARGS = (
    "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--no-sandbox", "--disable-gpu",
    "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-first-run",
    "--disable-default-apps", "--mute-audio",
)
#: how long a page may take to load the model and draw its first frame
READY_TIMEOUT_MS = 60_000


def find_chromium() -> str | None:
    """The system Chromium's path (``KIRIKOMI_CHROMIUM`` overrides), or None."""
    env = os.environ.get("KIRIKOMI_CHROMIUM")
    for path in ((env,) if env else ()) + CHROMIUM_PATHS:
        if path and Path(path).is_file() and os.access(path, os.X_OK):
            return path
    return None


def missing() -> str:
    """Why the browser cannot run here ("" when it can): what to install."""
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "Playwright for Python is not installed (pip install playwright; no browser download needed)"
    if find_chromium() is None:
        return "Chromium is not installed (apt-get install chromium)"
    return ""


@contextlib.contextmanager
def browser_context(width: int = 1280, height: int = 900) -> Iterator[object]:
    """A Playwright browser context of a fresh headless Chromium (its own ``--user-data-dir``)."""
    why = missing()
    if why:
        raise DependencyError(f"the studio's headless browser: {why}")
    from playwright.sync_api import sync_playwright

    profile = tempfile.mkdtemp(prefix="kirikomi-chromium-")
    try:
        with sync_playwright() as p:
            context = p.chromium.launch_persistent_context(
                profile, executable_path=find_chromium(), headless=True, args=list(CHROMIUM_ARGS),
                viewport={"width": width, "height": height}, device_scale_factor=1)
            try:
                yield context
            finally:
                context.close()
    finally:
        shutil.rmtree(profile, ignore_errors=True)


def wait_ready(page, timeout_ms: int = READY_TIMEOUT_MS) -> None:
    """Wait for the page's contract flag ``data-kirikomi-ready="1"``; raise with the page's error if it failed."""
    page.wait_for_function(
        "() => document.documentElement.dataset.kirikomiReady === '1' "
        "|| document.documentElement.dataset.kirikomiError",
        timeout=timeout_ms)
    error = page.evaluate("() => document.documentElement.dataset.kirikomiError || ''")
    if error:
        raise RuntimeError(f"the studio page failed: {error}")


def canvas_pixels(page, selector: str = "#kirikomi-view") -> np.ndarray:
    """The canvas's pixels as drawn (not a screenshot, so no scaling): (H, W, 3) uint8 sRGB."""
    from PIL import Image

    url = page.eval_on_selector(selector, "c => c.toDataURL('image/png')")
    data = base64.b64decode(url.split(",", 1)[1])
    with Image.open(io.BytesIO(data)) as img:
        return np.asarray(img.convert("RGB"))

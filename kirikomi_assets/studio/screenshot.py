"""The README's picture of the studio: ``python -m kirikomi_assets.studio.screenshot fixtures/readme/studio.png``.

Builds the demo character, opens the page in headless Chromium (Playwright), sets a tinted band from the
diagonal view with the sphere overlay on, and writes a screenshot of the whole page.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

from ..demo import DemoOptions, generate_demo
from ..io.gltf import write_glb
from . import browser
from .server import StudioServer
from .session import StudioOptions, StudioSession


def take_screenshot(out: Path, width: int = 1360, height: int = 860) -> Path:
    with tempfile.TemporaryDirectory() as tmp:
        asset = write_glb(generate_demo(DemoOptions(seed=0, faces=20000)), Path(tmp) / "demo.glb")
        session = StudioSession(asset, StudioOptions(out_dir=Path(tmp) / "tuned"))  # Save is not pressed
        try:
            with StudioServer(session) as server, browser.browser_context(width, height) as context:
                page = context.new_page()
                page.goto(f"{server.url}&view=diagonal&set=color=%23f0f6ff&set=width=0.26&set=opacity=0.85")
                browser.wait_ready(page)
                page.click("#check")
                page.wait_for_function("() => !document.getElementById('checks').textContent.includes('checking')",
                                       timeout=120_000)
                page.check("#show-sphere")
                page.evaluate("() => { document.getElementById('panel').scrollTop = 0; }")
                page.wait_for_timeout(300)
                out.parent.mkdir(parents=True, exist_ok=True)
                page.screenshot(path=str(out))
        finally:
            session.close()
    return out


if __name__ == "__main__":
    take_screenshot(Path(sys.argv[1] if len(sys.argv) > 1 else "studio.png"))

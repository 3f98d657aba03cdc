"""Shared fixtures: the demo character at test size, rendering helpers, paths to shared assets."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest

from kirikomi_assets.demo import DemoOptions, generate_demo
from kirikomi_assets.highlight import HighlightParams
from kirikomi_assets.masks import MaskOptions
from kirikomi_assets.pipeline import build_setup

ROOT = Path(__file__).resolve().parent.parent
FIXTURES = ROOT / "fixtures"
SHARED_ASSETS = ROOT.parent / "shared" / "assets"

#: a band colour nothing else in the demo has, so band pixels can be counted on the image
PROBE = {"color": [0.0, 1.0, 0.0], "opacity": 1.0}


def shared_asset(name: str) -> Path:
    path = SHARED_ASSETS / name
    if not path.is_file():
        pytest.skip(f"shared asset {path} is not present (tests using real assets need ../shared/assets)")
    return path


@pytest.fixture(scope="session")
def demo_character():
    return generate_demo(DemoOptions(seed=0, faces=12000))


@pytest.fixture(scope="session")
def demo_setup(demo_character):
    character = copy.deepcopy(demo_character)
    _, setup = build_setup(character, HighlightParams(), mask_options=MaskOptions(size=256))
    return character, setup


def band_pixels(color: np.ndarray) -> np.ndarray:
    """(H, W) bool: pixels showing the pure-green probe band. ``color`` is (3, H, W) linear."""
    return (color[1] > 0.85) & (color[0] < 0.15) & (color[2] < 0.15)


@pytest.fixture(scope="module")
def chromium():
    """A headless Chromium context for the studio's page tests (skips where there is none), one per module."""
    from kirikomi_assets.studio import browser

    missing = browser.missing()
    if missing:
        pytest.skip(f"no headless browser here: {missing}")
    with browser.browser_context() as context:
        yield context

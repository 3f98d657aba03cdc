"""kirikomi bench studio end to end (its own module: it starts its own browser, and Playwright's sync API allows
one per thread, so the parity tests' browser must be closed first)."""

from __future__ import annotations

import json

import pytest

from kirikomi_assets.studio import browser

NO_BROWSER = browser.missing()
needs_browser = pytest.mark.skipif(bool(NO_BROWSER), reason=f"no headless browser here: {NO_BROWSER}")


@needs_browser
def test_bench_studio_runs_and_reports_both_timings(tmp_path, capsys):
    from kirikomi_assets.cli import main

    out = tmp_path / "bench.json"
    assert main(["bench", "studio", "--faces", "3000", "--sizes", "64", "--repeat", "1", "--json", str(out),
                 "-q"]) == 0
    assert "page ms/frame" in capsys.readouterr().out
    row = json.loads(out.read_text())["rows"][0]
    assert row["size"] == 64 and row["page_ms"] > 0 and row["cpu_ms"] > 0 and row["band_iou"] >= 0.97

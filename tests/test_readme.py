"""The README's promises: CI runs its test command verbatim; the pictures it shows exist."""

from __future__ import annotations

import re

from .conftest import ROOT


def _commands():
    return re.findall(r"```\n(python3 -m venv .*?)\n```", (ROOT / "README.md").read_text())


def test_readme_starts_with_the_two_commands_and_ci_runs_the_test_one():
    install_run, install_test = _commands()[:2]
    assert "kirikomi process -o" in install_run
    assert "pytest" in install_test
    assert install_test in (ROOT / ".ci" / "run").read_text()


def test_readme_images_exist():
    for path in re.findall(r"!\[[^\]]*\]\(([^)]+)\)", (ROOT / "README.md").read_text()):
        assert (ROOT / path).is_file(), path

"""docs/cli.md is the parser's own help (regenerate with ``python -m ibg.clidoc > docs/cli.md``)."""
from __future__ import annotations

from pathlib import Path

from ibg.cli import COMMANDS
from ibg.clidoc import render

DOC = Path(__file__).resolve().parents[2] / "docs" / "cli.md"


def test_cli_reference_matches_the_parser():
    assert DOC.read_text() == render(), "docs/cli.md is stale: run `python -m ibg.clidoc > docs/cli.md`"


def test_every_command_is_documented():
    text = DOC.read_text()
    for mod in COMMANDS:
        name = mod.__name__.rsplit(".", 1)[1]
        assert f"`ibg {name}`" in text or f"`ibg {name} " in text, name

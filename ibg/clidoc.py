"""The CLI reference (``docs/cli.md``), generated from the ``ibg`` parser itself.

    python -m ibg.clidoc > docs/cli.md

``tests/ibg/test_clidoc.py`` fails when ``docs/cli.md`` and the parser disagree.
"""
from __future__ import annotations

import argparse
import os


def _walk(parser: argparse.ArgumentParser, prog: str, out: list[str], depth: int) -> None:
    out.append(f"{'#' * depth} `{prog}`\n")
    if parser.description:
        out.append(parser.description.strip() + "\n")
    out.append("```\n" + parser.format_help().strip() + "\n```\n")
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                _walk(sub, f"{prog} {name}", out, min(depth + 1, 4))


def render() -> str:
    from .cli import build_parser

    os.environ["COLUMNS"] = "100"          # stable wrapping
    parser = build_parser()
    parser.prog = "ibg"
    out = ["# CLI reference\n", "Generated from the `ibg` parser by `python -m ibg.clidoc > docs/cli.md`; a test "
                                "checks that this file matches the parser.\n"]
    _walk(parser, "ibg", out, 2)
    return "\n".join(out)


if __name__ == "__main__":
    print(render(), end="")

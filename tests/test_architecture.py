"""Data flows one way: no package imports one downstream of it (so there is no import cycle)."""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: upstream first: the robot description, the data layer, models, inference, evaluation, simulation, studies, the CLI
ORDER = ("robot", "recordings", "pgm", "inference", "evaluation", "simulation", "sweep", "ibg")


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.add(node.module.split(".")[0])
    return out & set(ORDER)


def test_no_package_imports_downstream():
    bad = []
    for pkg in ORDER:
        for f in (ROOT / pkg).rglob("*.py"):
            for imported in _imports(f):
                if ORDER.index(imported) > ORDER.index(pkg):
                    bad.append(f"{f.relative_to(ROOT)} imports {imported}")
    assert not bad, "\n".join(bad)

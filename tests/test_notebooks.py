"""The committed notebooks carry no outputs (they are executed by nbmake in `make test`)."""
from __future__ import annotations

from pathlib import Path

import nbformat
import pytest

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))
EXPECTED = ["01_quickstart", "02_reproduce_the_paper", "03_define_a_variant", "04_posterior_predictive_checks",
            "05_simulated_yumi"]


def test_the_five_notebooks_are_there():
    assert [p.stem for p in NOTEBOOKS] == EXPECTED


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_outputs_are_stripped(path):
    nb = nbformat.read(path, as_version=4)
    for cell in nb.cells:
        if cell.cell_type == "code":
            assert cell.outputs == [] and cell.execution_count is None, f"{path.name}: strip the outputs"
    assert nb.cells[0].cell_type == "markdown"


def test_workdir_follows_the_variant_files(monkeypatch, tmp_path):
    """A notebook's folder changes with configs/*.toml, so that a run stored for an older variant is
    never resumed with a newer one (``ibg train --resume`` refuses that)."""
    from ibg import notebook as nb

    (tmp_path / "configs").mkdir()
    (tmp_path / "configs" / "paper.toml").write_text('name = "paper"\n')
    monkeypatch.setattr(nb, "ROOT", tmp_path)
    monkeypatch.setattr(nb, "CONFIGS", tmp_path / "configs")
    monkeypatch.setenv("IBG_NOTEBOOK_SMOKE", "1")
    a = nb.workdir("02_reproduce")
    assert a.is_dir() and a.parent == tmp_path / "runs" / "notebooks" / "02_reproduce" and a.name.startswith("smoke-")
    assert nb.workdir("02_reproduce") == a
    (tmp_path / "configs" / "paper.toml").write_text('name = "paper"\nseed = 1\n')
    assert nb.workdir("02_reproduce") != a

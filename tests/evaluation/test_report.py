"""The report's transfer table and figure: one row / line per dynamics source present."""
from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

from evaluation.report import SOURCE_LABELS, comparison_sources, figure_mspe, write_table  # noqa: E402
from inference.trained import DYNAMICS_KEYS  # noqa: E402


def _result(c):
    return {"paper": {"nrmsd_mean": {}}, "test_trials": {"count": 2, "source": "test.npz"},
            "protocols": {"anchors": {"horizon": 40}},
            "methods": {"hme": {"nrmsd_mean": 0.1, "paper_blocks": {"nrmsd_mean": 0.2}}}, "hhi_vs_hri": c}


def _mspe(v):
    return {"hri_test": {"mspe_mean": v, "mspe_per_step": [v] * 3, "per_gesture": {"hand_wave": v}},
            "hhi_test": {"mspe_mean": 2 * v, "mspe_per_step": [2 * v] * 3}}


def test_every_source_key_has_a_label_and_the_run_under_study_names_its_own():
    keys = [k for k, _ in comparison_sources({"source": "hhi_then_hri"})]
    assert keys == ["hhi_dynamics", *DYNAMICS_KEYS.values()] and set(DYNAMICS_KEYS) <= set(SOURCE_LABELS)
    assert SOURCE_LABELS["hhi_then_hri"] in dict(comparison_sources({"source": "hhi_then_hri"}))["hhi_dynamics"]


def test_the_table_and_figure_show_the_sources_present_and_only_those():
    c = {"source": "hhi_then_hri", "hhi_dynamics": _mspe(0.01), "hri_dynamics": _mspe(0.02),
         "hold_last_frame": _mspe(0.05)}
    text = write_table(_result(c))
    assert "Human prediction" in text
    rows = [line for line in text.splitlines() if line.startswith("| ") and "0.0" in line and "m^2" not in line]
    labels = [r.split(" | ")[0][2:] for r in rows if "hold the last frame" in r or "human" in r]
    assert any(SOURCE_LABELS["hri"] == lab for lab in labels)
    assert not any(SOURCE_LABELS["both"] == lab for lab in labels)         # not in the metrics: no row
    assert "| 0.01000 | 0.02000 |" in text and "| 0.02000 | 0.04000 |" in text
    fig = figure_mspe({"hhi_vs_hri": c}, 40.0)
    assert len(fig.axes[0].lines) == 4                    # two sources x (HRI, HHI test humans); no floor line
    # a single source: no transfer table
    assert "Human prediction" not in write_table(_result({"source": "hhi", "hhi_dynamics": _mspe(0.01)}))

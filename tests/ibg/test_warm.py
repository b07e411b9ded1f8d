"""``python -m ibg.warm``: the install-time compile of the training kernels."""
import pytest

from ibg import warm
from pgm.kernels import AVAILABLE


@pytest.mark.skipif(not AVAILABLE, reason="numba is not installed: there are no kernels to compile")
def test_warm_caches_the_kernels_of_a_fit_and_a_second_call_compiles_none(capsys):
    first = warm.warm()
    assert first["available"] and first["cached"] >= 10       # fused GRU, segment rollouts and starts, MLP/GRU steps
    cached = warm.cached_kernels()
    assert any("fused_gru" in p.name for p in cached) and any("segment_roll" in p.name for p in cached)
    second = warm.warm()
    assert second["compiled"] == 0 and second["cached"] == first["cached"]
    assert warm.cached_kernels() == cached                    # nothing rewritten: every kernel was loaded from disk
    assert warm.main([]) == 0
    assert "0 kernels compiled" in capsys.readouterr().out


def test_warm_names_a_missing_config(tmp_path):
    if not AVAILABLE:
        pytest.skip("numba is not installed: warm() returns before reading the config")
    with pytest.raises(FileNotFoundError, match="missing.toml"):
        warm.warm(tmp_path / "missing.toml")

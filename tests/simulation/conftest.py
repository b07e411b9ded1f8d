"""Fixtures of the closed-loop tests: the smoke run loaded, and two small synthetic human-robot trials."""
from __future__ import annotations

import pytest

from inference.trained import load_run
from recordings.synthetic import synth_human_robot


@pytest.fixture(scope="module")
def run(smoke_run):
    return load_run(smoke_run)


@pytest.fixture(scope="module")
def trials():
    return list(synth_human_robot(seed=31, scale=0.1))[:2]

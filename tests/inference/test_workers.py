"""Parallel worker processes: results in call order, progress as they finish, errors raised."""
from __future__ import annotations

import math
import os

import pytest

from inference.variant import VariantError
from inference.workers import THREAD_VARIABLES, auto_workers, cores, resolve_workers, run_in_workers


def test_results_come_back_in_call_order_with_their_timings_and_the_environment_is_restored():
    before = {k: os.environ.get(k) for k in THREAD_VARIABLES}
    seen = []
    out = run_in_workers(math.factorial, [(3,), (10,), (4,)], 2,
                         on_done=lambda i, r, s, peak: seen.append((i, r, s >= 0, peak is None or peak > 0)))
    assert out == [6, 3628800, 24]
    assert sorted(seen) == [(0, 6, True, True), (1, 3628800, True, True), (2, 24, True, True)]
    assert {k: os.environ.get(k) for k in THREAD_VARIABLES} == before


def test_each_result_is_reported_as_its_call_finishes():
    import time

    seen = []
    run_in_workers(time.sleep, [(3.0,), (0.0,)], 2, on_done=lambda i, r, s, peak: seen.append(i))
    assert seen == [1, 0]      # the short call is reported first, not after the long one


def test_every_call_runs_in_a_fresh_process():
    # one member's memory must not carry into the next one's fit (a worker's peak is the fit's own)
    pids = run_in_workers(os.getpid, [(), ()], 1)
    assert len(set(pids)) == 2 and os.getpid() not in pids


def test_a_failing_call_raises_its_own_error():
    with pytest.raises(ValueError, match="negative"):
        run_in_workers(math.factorial, [(3,), (-1,)], 2)


def test_worker_counts():
    assert 1 <= auto_workers(64) == min(64, cores()) and auto_workers(1) == 1
    assert resolve_workers("auto", 3) == auto_workers(3) and resolve_workers(5, 2) == 2
    with pytest.raises(VariantError, match="workers"):
        resolve_workers(-2, 4)


def test_members_progress_reads_each_members_last_log_record(tmp_path):
    import json

    from inference.run import members_progress

    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    a.mkdir()
    b.mkdir()
    (a / "log.jsonl").write_text("".join(json.dumps({"stage": 1, "step": k}) + "\n" for k in range(1, 2000)))
    (b / "log.jsonl").write_text(json.dumps({"stage": 2, "step": 7, "phase": "finetune_hri"}) + "\n" + '{"stage": 2, "st')
    line = members_progress([a, b, c])
    assert line == "members 1: stage 1 step 1999, 2: stage 2 (fine-tuning) step 7, 3: waiting"
    assert members_progress([a, b, c], finished={0}).startswith("members 1: done, 2: stage 2")

"""Independent fits in parallel worker processes (the members of an ensemble run).

The layers of a fit are small (an MLP of 128 units, a GRU of 64): a second torch thread
barely speeds one fit up, so on a machine of N cores N single-threaded fits at once are
about N times faster than the same fits one after another (`benchmarks/train.py --workers`).
:func:`run_in_workers` runs module-level functions in spawned processes (not forked: a forked
torch process can hang in its thread pool), each with ``cores / N`` torch, OpenMP and BLAS
threads, reports each result as it arrives, and stops the workers that have not started
when one fails. Every call gets a fresh process (``max_tasks_per_child = 1``): a worker that fitted
one member and then a second peaked ~100 MB higher with the second (944 -> 1051-1064 MB resident,
`configs/paper.toml` on the real data), over the 1 GB a fit may take; a fresh process costs
its imports (a few seconds) instead. A worker exits as soon as the process that started it is
gone (a killed ``ibg train``), instead of fitting on as an orphan.
"""
from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any, Callable, Sequence

#: environment variables the spawned workers inherit, set to their thread count
THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")


def cores() -> int:
    """CPU cores this process may run on."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def auto_workers(jobs: int) -> int:
    """Workers for ``jobs`` independent fits (``workers = "auto"``): one per core, at most one per job."""
    return max(1, min(int(jobs), cores()))


def resolve_workers(workers: int | str, jobs: int) -> int:
    """``workers`` (an int >= 1 or ``"auto"``) as a number of processes for ``jobs`` fits."""
    from .variant import VariantError

    if workers == "auto":
        return auto_workers(jobs)
    try:
        n = int(workers)
    except (TypeError, ValueError):
        raise VariantError(f"workers: expected a positive integer or 'auto', got {workers!r}") from None
    if n < 1:
        raise VariantError(f"workers: expected a positive integer or 'auto', got {workers!r}")
    return min(n, max(1, int(jobs)))


def worker_threads(n_workers: int) -> int:
    """Torch / BLAS threads of each of ``n_workers`` workers: this process's torch threads shared out."""
    import torch

    return max(1, torch.get_num_threads() // max(1, int(n_workers)))


def peak_rss_mb() -> float | None:
    """This process's peak resident set in MB (``/proc/self/status`` ``VmHWM``, which, unlike
    ``getrusage``'s ``ru_maxrss``, does not carry the parent's size over a spawn's fork)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return None


def _watch_parent(parent: int) -> None:
    """Worker initializer: exit as soon as the process that started the worker is gone."""
    import threading

    def watch():
        while True:
            if os.getppid() != parent:
                os._exit(1)
            time.sleep(1.0)

    threading.Thread(target=watch, name="ibg-parent-watch", daemon=True).start()


def _call(fn: Callable, args: tuple, threads: int) -> tuple[Any, float, float | None]:
    import torch

    torch.set_num_threads(max(1, int(threads)))
    t0 = time.perf_counter()
    out = fn(*args)
    return out, time.perf_counter() - t0, peak_rss_mb()


def run_in_workers(fn: Callable, calls: Sequence[tuple], n_workers: int, *,
                   on_done: Callable[[int, Any, float, float | None], None] | None = None) -> list:
    """``fn(*args)`` for every ``args`` of ``calls`` in ``n_workers`` spawned processes; the
    results in the order of ``calls``. ``on_done(i, result, seconds, peak_mb)`` is called as
    call ``i`` finishes. The first exception is raised once the running calls have finished
    (those not started are dropped). ``fn`` must be importable (a module-level function). Each
    call runs in a process of its own, started for it (see the module doc)."""
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    threads = worker_threads(n_workers)
    saved = {k: os.environ.get(k) for k in THREAD_VARIABLES}
    os.environ.update({k: str(threads) for k in THREAD_VARIABLES})   # inherited by the workers at their spawn
    results: dict[int, Any] = {}
    try:
        with ProcessPoolExecutor(max_workers=n_workers, mp_context=multiprocessing.get_context("spawn"),
                                 initializer=_watch_parent, initargs=(os.getpid(),), max_tasks_per_child=1) as pool:
            futures = {pool.submit(_call, fn, tuple(args), threads): i for i, args in enumerate(calls)}
            pending = set(futures)
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)     # reported as each one finishes
                for f in done:
                    if f.exception() is not None:
                        pool.shutdown(wait=True, cancel_futures=True)
                        raise f.exception()
                    i = futures[f]
                    results[i], seconds, peak = f.result()
                    if on_done is not None:
                        on_done(i, results[i], seconds, peak)
    finally:
        for k, old in saved.items():
            if old is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = old
    return [results[i] for i in range(len(calls))]

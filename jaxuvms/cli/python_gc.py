"""CPython's cyclic garbage collector while the commands trace: collected less often.

JAX traces each program of this package (a closed loop, its gradient) in Python, one jaxpr
equation at a time: the scalar-form dynamics (``dynamics.scalar``) make a closed loop of the
seed some 11 000 equations and its checkpointed gradient some 36 000, each a handful of
short-lived Python objects. CPython's collector runs a young-generation pass every
``threshold0`` (700) allocations net of deallocations and a full pass every 100 young ones, so
tracing spends a sizeable part of its time walking objects that reference counting frees
anyway. The persistent compilation cache (``compile_cache``) skips XLA but not tracing: a
cached run traces every program again, so this is paid on every run.

``relaxed()`` (what ``jaxuvms`` runs its command in) raises the young generation's threshold
to ``THRESHOLDS[0]`` and restores the previous thresholds after. What it saves and what it
costs in memory: ``python benchmarks/trace_time.py`` (benchmarks/README.md, "Tracing and the garbage
collector"). Garbage in reference cycles is still collected, in larger, rarer passes; the
process's peak memory is that of the traced programs, which a pass cannot free.

The library changes no interpreter setting on import. From Python, trace inside
``with relaxed():`` (or call ``gc.set_threshold`` with values of your own).
"""

from __future__ import annotations

import contextlib
import gc

THRESHOLDS = (100_000, 10, 10)  # young, middle, old (CPython's defaults: 700, 10, 10)


@contextlib.contextmanager
def relaxed(thresholds: tuple = THRESHOLDS):
    """The collector's ``thresholds`` (default ``THRESHOLDS``) inside the block, the previous
    ones after it."""
    before = gc.get_threshold()
    gc.set_threshold(*thresholds)
    try:
        yield
    finally:
        gc.set_threshold(*before)

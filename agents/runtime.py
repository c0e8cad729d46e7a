"""Process-wide settings of a swarm process once it has started (imports done, session open)."""

from __future__ import annotations

import gc

# Young objects a lock-step process allocates before a collection of the youngest generation
# (CPython's default is 700: a UAV collected about once per step, docs/perf.md).
GC_THRESHOLD = (20_000, 20, 20)


def settle_gc() -> None:
    """Move everything alive after start-up (modules, Zenoh, numpy, the config) out of the cyclic
    collector's reach (``gc.freeze``) and collect less often: a UAV process's steps create only
    short-lived, acyclic objects, and full collections that walked every start-up object took
    about 9% of its CPU (perf, docs/perf.md). Reference counting still frees everything at once;
    cycles are still collected."""
    gc.collect()
    gc.freeze()
    gc.set_threshold(*GC_THRESHOLD)

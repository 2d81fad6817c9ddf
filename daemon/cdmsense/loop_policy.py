"""What the interpreter does that holds the daemon's event loop, and what the daemon does about it.

**Full garbage collections.** A generation-2 collection walks every tracked object and holds the
GIL all the while, whichever thread set it off (a read in the store's read pool, the twin's
worker): the loop cannot run meanwhile. With the daemon's modules, app and services alive that
was 50-90 ms a collection in ``bench/loop_lag.py --part reads``, and it was most of the lag left
once the store's reads ran off the loop. What is alive once the daemon is built lives as long as
it does: :func:`freeze_startup_heap` moves it to the permanent generation, which no collection
walks again (full collections then took 4-5 ms, p50). A frozen object that is dropped later is
still freed by its reference count; only one caught in a reference cycle would stay (what is
alive at startup is the daemon's, for its whole life).

The GIL's switch interval (Python's 5 ms) is left as it is: 1 ms made no difference the bench
could tell from the machine's own noise (``docs/simulator.md``).
"""

from __future__ import annotations

import gc


def freeze_startup_heap() -> int:
    """Collect once, then freeze every object still alive (``gc.freeze``); how many were.

    Call it once, when the daemon is built and before it serves (``cdmsense serve`` does)."""
    gc.collect()
    gc.freeze()
    return gc.get_freeze_count()

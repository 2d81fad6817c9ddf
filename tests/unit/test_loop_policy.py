"""``cdmsense serve`` freezes its startup heap: full collections no longer walk it."""

from __future__ import annotations

import gc

from cdmsense.loop_policy import freeze_startup_heap


class Alive:
    """A tracked object alive when the heap is frozen."""


def test_what_is_alive_at_startup_leaves_the_collected_generations() -> None:
    alive = Alive()
    assert any(o is alive for o in gc.get_objects())
    try:
        frozen = freeze_startup_heap()
        assert frozen >= 1 and frozen == gc.get_freeze_count()
        assert not any(o is alive for g in range(3) for o in gc.get_objects(generation=g))
        later = Alive()  # what comes after is collected as before
        assert any(o is later for g in range(3) for o in gc.get_objects(generation=g))
    finally:
        gc.unfreeze()  # the test process's heap as it was
    assert any(o is alive for o in gc.get_objects())

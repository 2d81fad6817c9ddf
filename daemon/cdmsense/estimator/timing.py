"""Timing one estimate at a time, the way the daemon calls a model (for bench and sweep)."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from cdmsense.estimator.model import OnnxModel

if TYPE_CHECKING:
    from cdmsense.estimator.estimator import Estimator

FloatArray = npt.NDArray[np.float64]


def _timed_calls(call: Callable[[float, float, float, float], object], inputs: FloatArray,
                 repeats: int, warmup: int, clock: Callable[[], int],
                 gap_s: float = 0.0, spin: bool = False) -> dict[str, float]:
    rows = [tuple(float(v) for v in r) for r in np.asarray(inputs).reshape(-1, 4)]
    n = len(rows)
    for i in range(warmup):
        call(*rows[i % n])
    out = np.empty(repeats, dtype=np.float64)
    for i in range(repeats):
        a, b, c, d = rows[i % n]
        t0 = clock()
        call(a, b, c, d)
        out[i] = (clock() - t0) / 1000.0
        if gap_s and spin:
            end = time.perf_counter() + gap_s
            while time.perf_counter() < end:
                pass
        elif gap_s:
            time.sleep(gap_s)
    return {"p50_us": float(np.percentile(out, 50)), "p90_us": float(np.percentile(out, 90)),
            "p99_us": float(np.percentile(out, 99)), "mean_us": float(out.mean()),
            "calls": repeats}


def time_calls(call: Callable[[float, float, float, float], object], inputs: FloatArray,
               repeats: int, warmup: int = 200) -> dict[str, float]:
    """p50/p90/p99/mean (µs) of ``call(rl, rr, el, er)`` over ``repeats`` calls cycling inputs."""
    return _timed_calls(call, inputs, repeats, warmup, time.perf_counter_ns)


def time_paced_calls(call: Callable[[float, float, float, float], object], inputs: FloatArray,
                     repeats: int, gap_s: float, warmup: int = 5,
                     spin: bool = False) -> dict[str, float]:
    """As ``time_calls`` but ``gap_s`` seconds apart, as the daemon calls a model (one
    estimate per sample: 50 ms at 20 Hz), the gap slept (as the daemon's loop waits) or, with
    ``spin``, spent busy (the CPU never idles). Back to back, a call finds its weights and code
    in the core's caches; after a gap it finds what ran (or idled) meanwhile."""
    return _timed_calls(call, inputs, repeats, warmup, time.perf_counter_ns, gap_s, spin)


def stream_call(est: Estimator, section: int = 3) -> Callable[[float, float, float, float],
                                                              object]:
    """``est`` called as the shape stream calls it: each sample's seq noted (a history model
    keeps its state across consecutive ones), then the estimate at ``section``."""
    seq = 0

    def call(a: float, b: float, c: float, d: float) -> object:
        nonlocal seq
        seq += 1
        est.note_seq(seq)
        return est.predict(a, b, c, d, section)

    return call


def time_model(model: OnnxModel, inputs: FloatArray, repeats: int = 5000) -> dict[str, float]:
    return time_calls(model.predict_one, inputs, repeats)


def cpu_time_calls(call: Callable[[float, float, float, float], object], inputs: FloatArray,
                   repeats: int, warmup: int = 200) -> dict[str, float]:
    """As ``time_calls`` but the calling thread's CPU time (``time.thread_time_ns``): what
    the call costs without the time the scheduler gave another process meanwhile. On a shared
    machine the wall-clock p99 measures the load; this one measures the code."""
    return _timed_calls(call, inputs, repeats, warmup, time.thread_time_ns)

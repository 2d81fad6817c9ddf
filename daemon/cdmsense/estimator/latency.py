"""Per-call latency: an HDR-like log-bucket histogram (cumulative) plus a recent window.

Buckets grow by ``2**(1/16)`` (about 4.4 %) from 1 µs, so any quantile is known to within a
few percent at a fixed, small memory cost; recording is one ``log2`` and an increment. The
recent window (the last ``window`` calls) gives the p50/p99 the status and the budget check
use, so an old burst does not hide a present problem; the cumulative buckets feed Prometheus.
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
from prometheus_client.core import HistogramMetricFamily, Metric

SUB_BUCKETS_PER_OCTAVE = 16
OCTAVES = 24  # 1 µs .. 16 s
N_BUCKETS = SUB_BUCKETS_PER_OCTAVE * OCTAVES + 1
# The edges Prometheus sees (seconds): coarse on purpose, a scrape need not be HDR.
PROMETHEUS_BOUNDS_US: tuple[float, ...] = (5, 10, 20, 30, 50, 75, 100, 150, 200, 300, 500, 750,
                                           1000, 1500, 2000, 5000, 10000)


def _bucket(latency_us: float) -> int:
    if latency_us <= 1.0:
        return 0
    return min(N_BUCKETS - 1, 1 + int(math.log2(latency_us) * SUB_BUCKETS_PER_OCTAVE))


def _upper_us(bucket: int) -> float:
    return 1.0 if bucket == 0 else 2.0 ** (bucket / SUB_BUCKETS_PER_OCTAVE)


class LatencyHistogram:
    """Latencies in µs: cumulative log buckets and the last ``window`` values."""

    def __init__(self, window: int = 4096) -> None:
        # A list, not an ndarray: incrementing a Python int is ~10x cheaper than an ndarray
        # element, and record() runs on every estimate; the readers convert it.
        self._counts: list[int] = [0] * N_BUCKETS
        self._window = np.zeros(window, dtype=np.float64)
        self._filled = 0
        self._pos = 0
        self.count = 0
        self.sum_us = 0.0
        self.max_us = 0.0

    def record(self, latency_us: float) -> None:
        self._counts[_bucket(latency_us)] += 1
        self.count += 1
        self.sum_us += latency_us
        if latency_us > self.max_us:
            self.max_us = latency_us
        self._window[self._pos] = latency_us
        self._pos = (self._pos + 1) % len(self._window)
        if self._filled < len(self._window):
            self._filled += 1

    def recent_quantile_us(self, q: float) -> float | None:
        """Quantile of the recent window (exact), None before the first call."""
        if self._filled == 0:
            return None
        return float(np.quantile(self._window[: self._filled], q))

    def quantile_us(self, q: float) -> float | None:
        """Quantile over every call so far, from the buckets (upper edge, within ~4.4 %)."""
        if self.count == 0:
            return None
        target = q * self.count
        cum = np.cumsum(np.asarray(self._counts, dtype=np.int64))
        return _upper_us(int(np.searchsorted(cum, target, side="left")))

    @property
    def recent_count(self) -> int:
        return self._filled

    def prometheus(self, name: str, documentation: str,
                   labels: dict[str, str] | None = None) -> Iterator[Metric]:
        labels = labels or {}
        family = HistogramMetricFamily(name, documentation, labels=list(labels))
        edges = np.array([_upper_us(b) for b in range(N_BUCKETS)])
        cum = np.cumsum(np.asarray(self._counts, dtype=np.int64))
        buckets: list[tuple[str, float]] = []
        for bound in PROMETHEUS_BOUNDS_US:
            # Buckets whose upper edge is <= bound count below it.
            k = int(np.searchsorted(edges, bound, side="right")) - 1
            buckets.append((repr(bound / 1e6), float(cum[k]) if k >= 0 else 0.0))
        buckets.append(("+Inf", float(self.count)))
        family.add_metric(list(labels.values()), buckets, self.sum_us / 1e6)
        yield family

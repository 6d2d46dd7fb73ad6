"""Rate and latency statistics of a sample stream, for drivers' health reports.

A driver's I/O thread calls :meth:`StreamMeter.record` for each sample it accepts (host receive time and,
where the device gives a time stamp in the host's time domain, the one-way latency); ``health().detail``
then carries :meth:`StreamMeter.summary`: measured rate, inter-arrival period p50/p99 and latency p50/p99.
"""

from __future__ import annotations

import threading
from collections import deque

import numpy as np

__all__ = ["StreamMeter"]


class StreamMeter:
    """Thread-safe ring buffer of the last ``window`` arrival times and latencies (seconds)."""

    def __init__(self, window: int = 2000) -> None:
        self._lock = threading.Lock()
        self._arrivals: deque[float] = deque(maxlen=window)
        self._latencies: deque[float] = deque(maxlen=window)
        self.total = 0

    def record(self, t: float, latency: float | None = None) -> None:
        with self._lock:
            self._arrivals.append(float(t))
            if latency is not None and np.isfinite(latency):
                self._latencies.append(float(latency))
            self.total += 1

    def reset(self) -> None:
        with self._lock:
            self._arrivals.clear()
            self._latencies.clear()
            self.total = 0

    def summary(self) -> dict[str, float | int | None]:
        """rate_hz, period_p50_s, period_p99_s, latency_p50_s, latency_p99_s (None where unknown), samples."""
        with self._lock:
            arrivals = np.array(self._arrivals)
            latencies = np.array(self._latencies)
            total = self.total
        out: dict[str, float | int | None] = {"samples": total, "rate_hz": None, "period_p50_s": None,
                                              "period_p99_s": None, "latency_p50_s": None, "latency_p99_s": None}
        if arrivals.size >= 2:
            span = arrivals[-1] - arrivals[0]
            if span > 0:
                out["rate_hz"] = float((arrivals.size - 1) / span)
            periods = np.diff(arrivals)
            out["period_p50_s"] = float(np.percentile(periods, 50))
            out["period_p99_s"] = float(np.percentile(periods, 99))
        if latencies.size:
            out["latency_p50_s"] = float(np.percentile(latencies, 50))
            out["latency_p99_s"] = float(np.percentile(latencies, 99))
        return out

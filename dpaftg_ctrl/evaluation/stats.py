"""The statistics of the evaluation tables: Wilson score intervals on rates, means with their spread, and the
exact McNemar test of paired outcomes.

Why Wilson: with 7-20 trials per cell and rates near 0 or 1 (the paper's 100 % and 0 %), the normal
("Wald") interval collapses to a point or leaves [0, 1]; the Wilson score interval (Wilson 1927; method 3 of
Newcombe 1998, no continuity correction) stays inside [0, 1] and keeps close to its nominal coverage.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

__all__ = ["Z95", "mcnemar_exact", "rate", "spread", "wilson_interval"]

Z95 = 1.959963984540054  # the standard normal's 97.5 % quantile: a two-sided 95 % interval


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float] | None:
    """The Wilson score interval of ``successes`` out of ``n`` (fractions in [0, 1]); None for ``n == 0``."""
    if n < 0 or successes < 0 or successes > n:
        raise ValueError(f"wilson_interval needs 0 <= successes <= n, got {successes} of {n}")
    if n == 0:
        return None
    p = successes / n
    z2 = z * z
    denom = 1.0 + z2 / n
    centre = (p + z2 / (2 * n)) / denom
    half = z * math.sqrt(p * (1.0 - p) / n + z2 / (4 * n * n)) / denom
    # at k = 0 and k = n the bound is exactly 0 or 1; clamp the rounding there
    lo = 0.0 if successes == 0 else max(0.0, centre - half)
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return (lo, hi)


def rate(flags: Iterable[bool]) -> dict[str, Any]:
    """A rate with its count and Wilson 95 % interval: ``{"k", "n", "rate", "ci"}`` (rate and ci None if n=0)."""
    values = [bool(f) for f in flags]
    k, n = sum(values), len(values)
    ci = wilson_interval(k, n)
    return {"k": k, "n": n, "rate": (k / n if n else None), "ci": (list(ci) if ci is not None else None)}


def spread(values: Iterable[float | None]) -> dict[str, Any]:
    """Mean, sample standard deviation (ddof 1; None below two values) and count of the values given (None
    values are left out: a trial without the figure)."""
    vals = [float(v) for v in values if v is not None]
    n = len(vals)
    if n == 0:
        return {"mean": None, "std": None, "n": 0}
    mean = math.fsum(vals) / n
    std = math.sqrt(math.fsum((v - mean) ** 2 for v in vals) / (n - 1)) if n > 1 else None
    return {"mean": mean, "std": std, "n": n}


def mcnemar_exact(only_a: int, only_b: int) -> float:
    """Two-sided exact McNemar p-value from the discordant pairs (A succeeded where B failed, and the reverse):
    the binomial test of ``only_a`` out of ``only_a + only_b`` at 1/2. 1.0 without discordant pairs."""
    if only_a < 0 or only_b < 0:
        raise ValueError("discordant counts must be >= 0")
    m = only_a + only_b
    if m == 0:
        return 1.0
    k = min(only_a, only_b)
    tail = math.fsum(math.comb(m, i) for i in range(k + 1)) / 2.0 ** m
    return min(1.0, 2.0 * tail)

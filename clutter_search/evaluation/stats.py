"""Small statistics of a sweep: Wilson intervals for success rates, medians with quartiles."""

from __future__ import annotations

import math
from collections.abc import Sequence

#: Standard normal quantile of a two-sided 95 % interval.
Z_95 = 1.959963984540054


def wilson_interval(successes: int, n: int, z: float = Z_95) -> tuple[float, float]:
    """Wilson score interval (lo, hi) of a success rate, both in [0, 1].

    Unlike the normal approximation it stays inside [0, 1] and is not empty at
    0 % or 100 %, which matters for the small per-object-count groups of a
    sweep. n == 0 gives the uninformative (0, 1).
    """
    if n < 0 or not 0 <= successes <= n:
        raise ValueError(f"need 0 <= successes <= n, got {successes} of {n}")
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    z2 = z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / (1 + z2 / n)
    # at 0 % and 100 % one end is p itself; rounding must not put it on the wrong side of p
    return max(0.0, min(p, centre - half)), min(1.0, max(p, centre + half))


def median_quartiles(values: Sequence[float]) -> tuple[float, float, float] | None:
    """(median, q1, q3) with linear interpolation between order statistics; None when empty."""
    import numpy as np

    if len(values) == 0:
        return None
    q1, median, q3 = np.percentile(np.asarray(values, dtype=float), [25, 50, 75])
    return float(median), float(q1), float(q3)

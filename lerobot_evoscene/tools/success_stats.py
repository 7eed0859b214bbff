"""Success rates with their uncertainty: a suite result is reported as k/n with a 95% Wilson interval, and two
runs on the same episodes are compared by an exact sign test over the episodes where they differ; a table of
several such comparisons also gives Holm-corrected p-values."""

from __future__ import annotations

import math

Z_95 = 1.959963984540054  # two-sided 95% normal quantile


def wilson_interval(successes: int, n: int, z: float = Z_95) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion (stays inside [0, 1], sane at 0 and n successes)."""
    if n <= 0:
        raise ValueError(f"n must be positive, got {n}")
    if not 0 <= successes <= n:
        raise ValueError(f"successes must lie in 0..n={n}, got {successes}")
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def wilson_percent(successes: int, n: int) -> list[float]:
    """The Wilson interval in percent, kept to two decimals: tables print it as whole percents, and a bound
    stored at one decimal (71.486 -> 71.5) would round twice and land one point off (72, not 71)."""
    return [round(100 * b, 2) for b in wilson_interval(successes, n)]


def describe(successes: int, n: int) -> str:
    lo, hi = wilson_interval(successes, n)
    return f"{100 * successes / n:.0f}% ({successes}/{n}, 95% CI {100 * lo:.0f}-{100 * hi:.0f}%)"


def sign_test_p(wins: int, losses: int) -> float:
    """Two-sided exact sign test over the paired episodes where the two runs differ."""
    n = wins + losses
    if n == 0:
        return 1.0
    k = min(wins, losses)
    return min(1.0, 2 * sign_test_p_worse(k, n - k))  # twice the smaller tail


def sign_test_p_worse(wins: int, losses: int) -> float:
    """One-sided exact sign test that the first run is worse: the chance of `wins` or fewer wins among the
    differing episodes if each were a fair coin."""
    n = wins + losses
    return min(1.0, sum(math.comb(n, i) for i in range(wins + 1)) / 2**n) if n else 1.0


def holm_adjust(p_values: list[float]) -> list[float]:
    """Holm's step-down correction of a family of p-values, in their order: the i-th smallest is multiplied by
    (m - i), made monotone and capped at 1. It controls the family-wise error rate without assuming independence."""
    m = len(p_values)
    order = sorted(range(m), key=lambda i: p_values[i])
    adjusted, running = [0.0] * m, 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * p_values[i]))
        adjusted[i] = running
    return adjusted

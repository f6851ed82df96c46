"""Fibonacci search for the minimum of a unimodal function on an interval (Kiefer 1953).

With F_1 = F_2 = 1, F_{k+1} = F_k + F_{k-1}, ``n`` evaluations shrink the bracket [lo, hi]
from length L to L / F_{n+1} (plus the small separation ``eps`` of the last pair of points,
which would otherwise coincide). Every evaluation after the first two reuses one interior
point, so each round costs one evaluation. The rounds are recorded for plots like the paper's
Figs. 9-11.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

from tools.model import IdentError

__all__ = ["FibRound", "FibResult", "fibonacci_numbers", "evaluations_for", "fibonacci_search"]


@dataclass(frozen=True, slots=True)
class FibRound:
    index: int          # 1-based evaluation number
    x: float            # the point evaluated in this round
    value: float        # f(x)
    lo: float           # the bracket after this round
    hi: float


@dataclass(frozen=True)
class FibResult:
    x_best: float       # the best point evaluated
    f_best: float
    lo: float           # final bracket (contains the minimiser of a unimodal f)
    hi: float
    evaluations: int
    promised_width: float   # L / F_{n+1} + eps
    rounds: tuple[FibRound, ...]


def fibonacci_numbers(n: int) -> list[int]:
    """[F_0, F_1, ..., F_n] with F_0 = 0, F_1 = F_2 = 1."""
    fib = [0, 1]
    while len(fib) <= n:
        fib.append(fib[-1] + fib[-2])
    return fib[: n + 1]


def evaluations_for(width: float, tol: float) -> int:
    """Smallest n >= 2 whose promised bracket width / F_{n+1} is <= tol."""
    if not (tol > 0 and width > 0):
        raise IdentError("the interval width and the tolerance must be > 0")
    n = 2
    while width / fibonacci_numbers(n + 1)[-1] > tol:
        n += 1
    return n


def fibonacci_search(f: Callable[[float], float], lo: float, hi: float, n: int,
                     eps: float | None = None) -> FibResult:
    """Minimise ``f`` on [lo, hi] with exactly ``n`` >= 2 evaluations.

    Non-finite values count as +inf (an unstable controller is the worst possible cost).
    """
    if not (math.isfinite(lo) and math.isfinite(hi) and hi > lo):
        raise IdentError(f"search interval must satisfy lo < hi, got [{lo}, {hi}]")
    if n < 2:
        raise IdentError(f"Fibonacci search needs at least 2 evaluations, got {n}")
    fib = fibonacci_numbers(n + 1)
    width0 = hi - lo
    if eps is None:
        eps = 1e-3 * width0 / fib[n + 1]
    rounds: list[FibRound] = []

    def ev(x: float) -> float:
        y = float(f(x))
        return y if math.isfinite(y) else math.inf

    a, b = lo, hi
    # interior points at the Fibonacci ratios F_{n-1}/F_{n+1} and F_n/F_{n+1}
    if n == 2:
        x1, x2 = a + 0.5 * width0 - 0.5 * eps, a + 0.5 * width0 + 0.5 * eps
    else:
        x1 = a + fib[n - 1] / fib[n + 1] * width0
        x2 = a + fib[n] / fib[n + 1] * width0
    f1 = ev(x1)
    rounds.append(FibRound(1, x1, f1, a, b))
    f2 = ev(x2)
    rounds.append(FibRound(2, x2, f2, a, b))
    for k in range(3, n + 1):
        last = k == n      # the symmetric point would coincide with the survivor: offset it
        if f1 <= f2:       # the minimum is not right of x2
            b = x2
            x2, f2 = x1, f1
            x1 = x2 - eps if last else a + b - x2
            f1 = ev(x1)
            rounds.append(FibRound(k, x1, f1, a, b))
        else:              # the minimum is not left of x1
            a = x1
            x1, f1 = x2, f2
            x2 = x1 + eps if last else a + b - x1
            f2 = ev(x2)
            rounds.append(FibRound(k, x2, f2, a, b))
    if f1 <= f2:
        b = x2
    else:
        a = x1
    best = min(rounds, key=lambda r: r.value)
    return FibResult(x_best=best.x, f_best=best.value, lo=a, hi=b, evaluations=len(rounds),
                     promised_width=width0 / fib[n + 1] + eps, rounds=tuple(rounds))

"""Fibonacci search brackets the minimum to L / F_{n+1} (+ eps) with exactly n evaluations."""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tools.model import IdentError
from tools.model.fibonacci import evaluations_for, fibonacci_numbers, fibonacci_search

UNIMODAL = [
    ("parabola", lambda c: (lambda x: (x - c) ** 2)),
    ("abs", lambda c: (lambda x: abs(x - c))),
    ("quartic", lambda c: (lambda x: (x - c) ** 4 + 0.1 * abs(x - c))),
    ("exp_shifted", lambda c: (lambda x: math.exp(abs(x - c)) - 1.0)),
]


def test_fibonacci_numbers_start_0_1_1_2_3_5():
    assert fibonacci_numbers(7) == [0, 1, 1, 2, 3, 5, 8, 13]


@settings(max_examples=60, deadline=None)
@given(st.sampled_from(UNIMODAL), st.floats(0.01, 0.99), st.integers(2, 20),
       st.floats(-50, 50), st.floats(0.5, 100))
def test_search_brackets_minimum_to_promised_width(kind, frac, n, lo, width):
    hi = lo + width
    c = lo + frac * width
    f = kind[1](c)
    calls = []

    def counted(x):
        calls.append(x)
        return f(x)

    r = fibonacci_search(counted, lo, hi, n)
    fib = fibonacci_numbers(n + 1)
    assert len(calls) == n == r.evaluations
    assert r.lo - 1e-9 * width <= c <= r.hi + 1e-9 * width
    eps = 1e-3 * width / fib[n + 1]
    assert r.hi - r.lo <= width / fib[n + 1] + eps + 1e-9 * width
    assert lo <= r.lo < r.hi <= hi


def test_search_minimum_at_the_edge_is_bracketed():
    r = fibonacci_search(lambda x: x, 0.0, 10.0, 10)
    assert r.lo == 0.0 and r.hi <= 10.0 / 89 + 1e-3


def test_search_treats_non_finite_as_worst():
    r = fibonacci_search(lambda x: math.nan if x > 5 else (x - 2) ** 2, 0.0, 10.0, 12)
    assert r.lo <= 2.0 <= r.hi


def test_evaluations_for_tolerance_uses_smallest_n():
    # 29 / F_8 = 29 / 21 = 1.38 <= 1.5 while 29 / F_7 = 29 / 13 = 2.2 > 1.5
    assert evaluations_for(29.0, 1.5) == 7


def test_search_one_evaluation_raises():
    with pytest.raises(IdentError, match="at least 2"):
        fibonacci_search(lambda x: x, 0.0, 1.0, 1)

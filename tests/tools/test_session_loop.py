"""Pieces of the tuning session's loop (tools.session.loop) checked against hand-worked values."""

import pytest

from tools.session.loop import GUARD_MARGIN_MM_S, VIOLENT_MARGIN_MM_S, VIOLENT_RATIO, guard_limit


def test_guard_limit_with_settled_inertia_is_ratio_times_best_plus_margin():
    assert GUARD_MARGIN_MM_S == 0.5
    assert guard_limit(2.0, True, 1.25) == pytest.approx(3.0)      # 1.25 x 2 + 0.5


def test_guard_limit_while_the_inertia_moves_fires_only_on_a_violent_window():
    assert (VIOLENT_RATIO, VIOLENT_MARGIN_MM_S) == (3.0, 20.0)
    assert guard_limit(2.0, False, 1.25) == pytest.approx(22.0)    # 2 + 20 > 3 x 2
    assert guard_limit(20.0, False, 1.25) == pytest.approx(60.0)   # 3 x 20 > 20 + 20

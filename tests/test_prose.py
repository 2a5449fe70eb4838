"""growlib.prose: how the pages write a number, on known answers."""

from __future__ import annotations

import math

from growlib import prose


def test_numbers_as_the_pages_write_them():
    assert prose.number(1023.152, 1, sign=True, thousands=True) == "+1,023.2"
    assert prose.number(-234.275, 1, sign=True, thousands=True) == "\u2212234.3"
    assert prose.number(-1.966, 3) == "\u22121.966" and prose.number(0.9, 3) == "0.900"
    assert prose.number(-0.0004, 3, sign=True) == "0.000"  # rounds to zero: no sign
    assert prose.number(math.inf, 1, sign=True) == "+\u221e" and prose.number(-math.inf, 2) == "\u2212\u221e"
    assert prose.number(math.nan, 2) == prose.MISSING and prose.number(None, 2) == prose.MISSING


def test_p_values_keep_three_decimals_below_a_tenth_and_one_digit_below_a_thousandth():
    assert [prose.p_value(p) for p in (2 / 252, 4 / 252, 0.0952, 0.309524, 1.0, 2.6e-15, 2.4e-7, 0.0)] == [
        "0.008", "0.016", "0.095", "0.31", "1.00", "3e-15", "2e-7", "0.000"]


def test_durations_in_seconds_minutes_or_hours():
    assert [prose.duration(s) for s in (45, 89.4, 90, 5399, 5400, 8900)] == ["45 s", "89 s", "2 min", "90 min",
                                                                            "1.5 h", "2.5 h"]

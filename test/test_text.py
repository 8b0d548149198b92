"""dea_twin.model.text: every message quotes through it, bounded. The oracle is the
length and form of the text, computed here from the input."""

import numpy as np

from dea_twin.model.text import (MAX_SHOWN, decimal_digits, kind_of, one_line, printable,
                                 shown, shown_text, values_text)


def test_shown_is_bounded_and_says_how_long():
    assert shown('abc') == "'abc'" and shown(3.5) == '3.5'
    long = 'x' * 1000
    assert shown(long) == f"'{'x' * MAX_SHOWN}'... (1000 characters)"
    assert shown(long, 10) == f"'{'x' * 10}'... (1000 characters)"
    assert shown(10 ** 5000) == 'an integer of 5001 digits'
    assert shown(list(range(20))) == '[0, 1, 2, 3, 4, 5, 6, 7, ...] (20 entries)'
    nested = [[[[[1]]]]]
    assert len(shown(nested)) < 40


def test_cut_texts():
    assert shown_text('abc', 5) == 'abc'
    assert shown_text('abcdefgh', 5) == 'abcde... (8 characters)'
    assert one_line('a\n  b\tc') == 'a b c'
    assert one_line(ValueError('x ' * 200), 10) == 'x x x x x ... (399 characters)'
    assert printable('a\x1b[2Jb\u202e') == 'a\\x1b[2Jb\\u202e'
    assert printable('ab' * 5, 4) == 'abab... (10 characters)'


def test_kinds_digits_and_commands():
    assert [kind_of(v) for v in (None, True, 1, 1.0, [], {}, 'x')] == [
        'null', 'a boolean', 'an integer', 'a number', 'a list', 'a mapping', 'a str']
    for v in (0, 9, 10, 99, 100, -12345, 10 ** 400, 10 ** 400 - 1):
        assert decimal_digits(v) == len(str(abs(v)))
    assert values_text(np.array([0.0, 1 / 3])) == '[0.0, 0.333333]'
    assert values_text(np.arange(9.0)) == 'in [0, 8] over 9 taxels'

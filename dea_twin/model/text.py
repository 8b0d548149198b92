"""Bounded text for messages: every error and log line of dea_twin quotes a value, a
name or another error through these, so a hostile input (a 10**5000 integer, a 1 MB
string, a terminal escape) never makes a message long, slow or able to drive a terminal.

One home for the whole package (the model needs it, and the model imports nothing of
ros/cli): :func:`shown` quotes a value (its repr), :func:`shown_text` cuts a text,
:func:`one_line` folds an error's text onto one line and cuts it, :func:`printable`
escapes control characters, :func:`kind_of` names what a value is, :func:`values_text`
sums up a command array. A cut text always says how long it was.
"""

from __future__ import annotations

import math
import reprlib
from typing import Any

import numpy as np

MAX_SHOWN = 200     # characters of a value quoted in an error message, at most

_INT_SHOWN_BITS = 3 * MAX_SHOWN    # an int of more than ~180 digits is shown by its size
_REPR = reprlib.Repr()
_REPR.maxstring = _REPR.maxother = MAX_SHOWN
_REPR.maxlist = _REPR.maxtuple = _REPR.maxdict = 8
_REPR.maxlevel = 3


def decimal_digits(value: int) -> int:
    """The decimal digits of |value| without converting it to text (bounded time)."""
    v = abs(value)
    low = int((v.bit_length() - 1) * math.log10(2)) + 1 if v else 1   # digits - 1 or digits
    return low + 1 if v >= 10 ** low else low


def shown(value: Any, limit: int = MAX_SHOWN) -> str:
    """``repr(value)`` for a message: a long list shows its first entries, and the text
    is cut at ``limit`` characters, saying how long it was."""
    if isinstance(value, int) and not isinstance(value, bool) and (
            value.bit_length() > _INT_SHOWN_BITS):
        # repr() of an int beyond the int-string limit raises ValueError
        return f'an integer of {decimal_digits(value)} digits'
    if isinstance(value, (list, tuple)) and len(value) > 8:
        head = ', '.join(shown(v, 40) for v in value[:8])
        text = f'[{head}, ...] ({len(value)} entries)'
    elif isinstance(value, str) and len(value) > limit:
        return f'{value[:limit]!r}... ({len(value)} characters)'
    else:
        text = _REPR.repr(value)
    if len(text) > limit:
        text = f'{text[:limit]}... ({len(text)} characters)'
    return text


def shown_text(text: str, limit: int = MAX_SHOWN) -> str:
    """``text`` cut at ``limit`` characters, saying how long it was."""
    return text if len(text) <= limit else f'{text[:limit]}... ({len(text)} characters)'


def one_line(text: Any, limit: int = 300) -> str:
    """``str(text)`` (an exception, a tool's message) on one line (runs of white space,
    newlines included, as one space), cut at ``limit`` characters as :func:`shown_text`."""
    return shown_text(' '.join(str(text).split()), limit)


def printable(text: str, limit: int = MAX_SHOWN) -> str:
    """``text`` with every control or format character escaped (``\\x1b``, ``\\u202e``), so a
    name read from a file cannot drive the terminal; cut at ``limit`` characters."""
    out = ''.join(c if c.isprintable() else c.encode('unicode_escape').decode('ascii')
                  for c in text[:limit])
    return out if len(text) <= limit else f'{out}... ({len(text)} characters)'


def kind_of(value: Any) -> str:
    """'an integer', 'null', ... : what a (YAML, JSON) value is, for a message."""
    if value is None:
        return 'null'
    if isinstance(value, bool):
        return 'a boolean'
    if isinstance(value, int):
        return 'an integer'
    if isinstance(value, float):
        return 'a number'
    if isinstance(value, (list, tuple)):
        return 'a list'
    if isinstance(value, dict):
        return 'a mapping'
    return f'a {type(value).__name__}'


def values_text(values: np.ndarray, limit: int = 8) -> str:
    """A command (N,) for a message: the list (6 decimals) for up to ``limit`` taxels,
    else its range and length."""
    if len(values) <= limit:
        return str(np.round(values, 6).tolist())
    return f'in [{values.min():.6g}, {values.max():.6g}] over {len(values)} taxels'

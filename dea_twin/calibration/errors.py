"""The errors of a fit: one line each, naming the column, row, key or value at fault."""

from ..model.errors import DeaTwinError


class CalibrationError(DeaTwinError):
    """A fit that cannot be set up or run (a free key, a sigma, a model that does not solve)."""


class DataError(CalibrationError):
    """Measurement data that cannot be used (a missing column, a NaN, a row too many)."""

"""Errors of the recording tools."""

from ..model.errors import DeaTwinError


class RecordingError(DeaTwinError, ValueError):
    """A recording or a recording request is invalid (bad file, unknown type, no .msg)."""

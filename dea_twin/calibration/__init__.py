"""Calibration: the scene parameters that make the twin reproduce one device's measurements.

``fit(scene, data, free, sigma)`` (:mod:`.fit`) on a :class:`~.data.FitData` read from a
CSV (:func:`~.data.read_csv`); the result carries estimates, standard errors,
correlations and an identifiability verdict. numpy, scipy and dea_twin.model only.
"""

from .data import FitData, read_csv
from .errors import CalibrationError, DataError
from .fit import FitResult, fit
from .parameters import FreeParameter, parse_free

__all__ = ['CalibrationError', 'DataError', 'FitData', 'FitResult', 'FreeParameter', 'fit',
           'parse_free', 'read_csv']

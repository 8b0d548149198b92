"""Calibration: the scene parameters that make the twin reproduce one device's measurements.

``fit(scene, data, free, sigma)`` (:mod:`.fit`) on a :class:`~.data.FitData` read from a
CSV (:func:`~.data.read_csv`) or a recording of the twin's topics
(:func:`~.bag.read_recording`); the result carries estimates, standard errors,
correlations and an identifiability verdict. numpy, scipy, dea_twin.model, and for
recordings dea_twin.recording and rosbags' type store.
"""

from .bag import is_recording, read_recording
from .data import FitData, read_csv
from .errors import CalibrationError, DataError
from .fit import FitResult, fit
from .parameters import FreeParameter, parse_free

__all__ = ['CalibrationError', 'DataError', 'FitData', 'FitResult', 'FreeParameter', 'fit',
           'is_recording', 'parse_free', 'read_csv', 'read_recording']

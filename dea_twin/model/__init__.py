"""The pure physics core of dea_twin: numpy and scipy only, never rclpy (nor YAML: a scene
file is read by :func:`dea_twin.load_scene`, dea_twin/scenefile.py)."""

from . import jitcache  # noqa: F401  (first: the compiled kernels' cache directory)
from .errors import CommandError, DeaTwinError, EquilibriumError, PullInError, SceneError
from .modes import Modes
from .scene import KEYS, Scene
from .simulate import Trajectory
from .trust_region import SolveResult, minimize
from .static import SolveOptions
from .status import Status
from .twin import State, Twin

__all__ = ['CommandError', 'DeaTwinError', 'EquilibriumError', 'KEYS', 'Modes', 'PullInError',
           'Scene', 'SceneError', 'SolveOptions', 'SolveResult', 'State', 'Status', 'Trajectory',
           'Twin', 'minimize']

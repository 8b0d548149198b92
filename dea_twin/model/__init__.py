"""The pure physics core of dea_twin: numpy and scipy only, never rclpy."""

from . import jitcache  # noqa: F401  (first: the compiled kernels' cache directory)
from .errors import CommandError, DeaTwinError, EquilibriumError, PullInError, SceneError
from .scene import KEYS, Scene, load_scene
from .response import Modes, Trajectory
from .trust_region import SolveResult, minimize
from .static import SolveOptions
from .status import Status
from .twin import State, Twin

__all__ = ['CommandError', 'DeaTwinError', 'EquilibriumError', 'KEYS', 'Modes', 'PullInError',
           'Scene', 'SceneError', 'SolveOptions', 'SolveResult', 'State', 'Status', 'Trajectory',
           'Twin', 'load_scene', 'minimize']

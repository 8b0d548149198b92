"""The pure physics core of dea_twin: numpy and scipy only, never rclpy."""

from .errors import CommandError, DeaTwinError, EquilibriumError, PullInError, SceneError
from .scene import KEYS, Scene, load_scene
from .solver import SolveResult, minimize
from .twin import State, Twin

__all__ = ['CommandError', 'DeaTwinError', 'EquilibriumError', 'KEYS', 'PullInError', 'Scene',
           'SceneError', 'SolveResult', 'State', 'Twin', 'load_scene', 'minimize']

"""dea_twin: a digital twin of an array of dielectric-elastomer actuator taxels.

    import dea_twin
    scene = dea_twin.load_scene('config/three_taxel.yaml', bias_stiffness=1e4)
    twin = dea_twin.Twin(scene)              # solves the reference state (c)
    s = twin.update(activation=[0, 1, 0])    # or voltage=[...]; warm-started
"""

from .model import (CommandError, DeaTwinError, EquilibriumError, PullInError, Scene, SceneError,
                    SolveResult, State, Twin, load_scene, minimize)

__version__ = '0.1.0'
__all__ = ['CommandError', 'DeaTwinError', 'EquilibriumError', 'PullInError', 'Scene',
           'SceneError', 'SolveResult', 'State', 'Twin', 'load_scene', 'minimize']

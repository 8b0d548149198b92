"""dea_twin: a digital twin of an array of dielectric-elastomer actuator taxels.

    import dea_twin
    scene = dea_twin.load_scene('config/three_taxel.yaml', bias_stiffness=1e4)
    twin = dea_twin.Twin(scene)              # solves the reference state (c)
    s = twin.update(activation=[0, 1, 0])    # or voltage=[...]; warm-started
    traj = twin.simulate(np.linspace(0, 0.05, 501), voltage=[0, 3000, 0])  # in time
"""

from .model import (CommandError, DeaTwinError, EquilibriumError, Modes, PullInError, Scene,
                    SceneError, SolveOptions, SolveResult, State, Status, Trajectory, Twin,
                    minimize)
from .scenefile import load_scene

__version__ = '0.1.0'
__all__ = ['CommandError', 'DeaTwinError', 'EquilibriumError', 'Modes', 'PullInError', 'Scene',
           'SceneError', 'SolveOptions', 'SolveResult', 'State', 'Status', 'Trajectory', 'Twin',
           'fit', 'load_scene', 'minimize']


def __getattr__(name: str):
    """``dea_twin.fit`` (dea_twin/calibration), imported on first use: it brings in
    scipy.optimize, which a solve or a node does not need."""
    if name == 'fit':
        from .calibration import fit
        return fit
    raise AttributeError(f'module {__name__!r} has no attribute {name!r}')

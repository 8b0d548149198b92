"""Design studies: Monte Carlo, Latin hypercube and grid studies of a scene, on Dask.

    from dea_twin.study import load_study, run_study, summarize
    study = load_study('config/studies/fabrication_tolerance.yaml')
    report = run_study(study, 'out/tolerance', workers=2)     # Parquet parts, resumable
    print(summarize('out/tolerance', ['stroke_2>=5e-6']).text())

Modules: ``spec`` (the study file), ``sampling`` (draws, grids, solve order),
``runner`` (chunks on dask.distributed), ``output`` (Parquet), ``summary`` (yield
against a spec, histograms and scatter plots).
"""

from .errors import StudyError
from .runner import RunReport, plan, run_study, solve_chunk
from .spec import CommandPattern, Distribution, Study, Variable, load_study, parse_study
from .summary import Spec, Summary, parse_spec, summarize

__all__ = ['CommandPattern', 'Distribution', 'RunReport', 'Spec', 'Study', 'StudyError',
           'Summary', 'Variable', 'load_study', 'parse_spec', 'parse_study', 'plan', 'run_study',
           'solve_chunk', 'summarize']

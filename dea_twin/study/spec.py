"""The study file: parse and validate it up front into typed records.

A study file names a base scene, the variables, the commands and the outputs::

    scene: ../three_taxel.yaml        # relative to the study file
    set: {gravity: 0.0}               # optional: fixed overrides of the base scene
    samples: 1000                     # Monte Carlo / Latin hypercube draws
    seed: 1
    method: monte_carlo               # or latin_hypercube
    variables:
      de_stiffness: {distribution: normal, mean: 19600.0, std: 980.0, per_taxel: true}
      bias_stiffness: {distribution: loguniform, low: 1.0e4, high: 1.0e7}
      frame_stiffness: {grid: [0.0, 100.0, 10000.0]}   # grids multiply the draws
    commands:
      - activation: [0, 1, 0]
      - voltage: [0, 0, 4000]
    outputs: [stroke, G, theta, capacitance, ok]
    chunk_size: 200                   # optional: scenes per task
    warm_start: false                 # optional: true = follow each scene from its neighbour

Distributions (SI units of the key): ``normal`` (mean, std), ``uniform`` (low, high),
``loguniform`` (low, high > low > 0), ``lognormal`` (median, sigma: the standard
deviation of ln x). A grid is ``grid: [values]``, ``linspace: [start, stop, num]`` or
``geomspace: [start, stop, num]``. ``per_taxel: true`` draws one value per taxel (per
junction for ``frame_stiffness``); otherwise one value is drawn and broadcast.

Everything is checked before any solve: an unknown key, a bad distribution, an empty
variable list, a variable that is not a scene key or a value outside its key's rule
raises :class:`StudyError` with one line naming the file and the key. A study has at
most MAX_SCENES scenes and MAX_VALUES values (scenes times values per scene), and its
grid points are checked at once (:func:`breaks_rule`), so the checks take bounded time
and memory.
"""

from __future__ import annotations

import difflib
import hashlib
import json
import math
import os
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, Mapping

import numpy as np

from ..model.command import Command
from ..model.errors import CommandError, SceneError
from ..model.scene import KEYS, Scene, rule_text
from ..model.text import MAX_SHOWN, shown, shown_text
from ..scenefile import load_scene
from ..yamlio import read_yaml_document
from .errors import StudyError

KEY_BY_NAME = {k.name: k for k in KEYS}

TOP_KEYS = ('scene', 'set', 'samples', 'seed', 'method', 'variables', 'commands', 'outputs',
            'chunk_size', 'warm_start')
METHODS = ('monte_carlo', 'latin_hypercube')
# distribution -> its parameters, in order
DISTRIBUTIONS: Mapping[str, tuple[str, ...]] = MappingProxyType({
    'normal': ('mean', 'std'),
    'uniform': ('low', 'high'),
    'loguniform': ('low', 'high'),
    'lognormal': ('median', 'sigma'),
})
GRIDS = ('grid', 'linspace', 'geomspace')
OUTPUTS = ('stroke', 'G', 'theta', 'capacitance', 'ok', 'physical', 'iterations', 'residual')
DEFAULT_OUTPUTS = OUTPUTS
# Keys a study may not vary: the taxel count fixes the commands and the columns.
FIXED_KEYS = ('taxels',)
# Scenes per study, and scenes x values per scene, at most. The plan holds ~50 bytes
# per scene and value ((scenes, d) probabilities, values and unit coordinates;
# measured: a 1e6-scene N = 3 study of 6 drawn values plans in 4 s and 0.31 GB above
# the interpreter), so 2.4e7 values stay within ~1.3 GB; 4e6 scenes are ~40 min of one
# worker at N = 3. Split a bigger study into several of other seeds.
MAX_SCENES = 4_000_000
MAX_VALUES = 24_000_000


@dataclass(frozen=True)
class Distribution:
    """A one-dimensional distribution of a key's value, in the key's SI unit."""

    name: str                       # one of DISTRIBUTIONS
    params: dict[str, float]        # its parameters, in the order of DISTRIBUTIONS

    def frozen(self):
        """The scipy.stats frozen distribution (what :meth:`ppf` equals, bit for bit)."""
        from scipy import stats
        p = self.params
        if self.name == 'normal':
            return stats.norm(loc=p['mean'], scale=p['std'])
        if self.name == 'uniform':
            return stats.uniform(loc=p['low'], scale=p['high'] - p['low'])
        if self.name == 'loguniform':
            return stats.loguniform(p['low'], p['high'])
        return stats.lognorm(s=p['sigma'], scale=p['median'])

    def ppf(self, u: np.ndarray) -> np.ndarray:
        """Values at the probabilities u (any shape, in (0, 1)) [SI unit of the key].

        The inverse CDFs written as scipy.stats computes them for u in (0, 1)
        (``_ppf(u) * scale + loc``, the same operations in the same order, so the same
        bits: test/test_hostile_study.py checks them against :meth:`frozen`), with
        scipy.special only: importing scipy.stats costs ~0.8 s of a study's start-up
        (measured, 2-core machine under load). Overflow (a lognormal of huge sigma)
        gives inf without a warning line; the key's rule then refuses it."""
        from scipy.special import ndtri
        p = self.params
        with np.errstate(all='ignore'):
            if self.name == 'normal':
                return ndtri(u) * p['std'] + p['mean']
            if self.name == 'uniform':
                return u * (p['high'] - p['low']) + p['low']
            if self.name == 'loguniform':
                lo, hi = np.log(p['low']), np.log(p['high'])
                return np.exp(lo + u * (hi - lo))
            return np.exp(p['sigma'] * ndtri(u)) * p['median']

    def __str__(self) -> str:
        return f"{self.name}({', '.join(f'{k}={v:g}' for k, v in self.params.items())})"


@dataclass(frozen=True)
class Variable:
    """One study variable: a scene key drawn from a distribution or stepped over a grid.

    size: values per scene (1 for a scalar; N per taxel, N - 1 per junction).
    grid: the grid points, each a float / word (size 1) or a tuple of ``size`` floats.
    """

    key: str
    distribution: Distribution | None
    grid: tuple | None
    per_taxel: bool
    size: int

    @property
    def columns(self) -> tuple[str, ...]:
        """Its Parquet columns: the key, or key_1 .. key_size per taxel (junction)."""
        if not self.per_taxel:
            return (self.key,)
        return tuple(f'{self.key}_{i}' for i in range(1, self.size + 1))


@dataclass(frozen=True)
class CommandPattern:
    """One command pattern, applied to every scene: (N,) activations or voltages [V].
    Checked against the base scene when the study is read, and on each scene (whose
    max_voltage may differ) by :class:`dea_twin.model.command.Command` when it is
    solved there (a refusal is that scene's row)."""

    kind: str                       # 'activation' or 'voltage'
    values: tuple[float, ...]

    def kwargs(self) -> dict[str, list[float]]:
        """Keyword arguments of ``Twin.update``."""
        return {self.kind: list(self.values)}

    def __str__(self) -> str:
        return f"{self.kind} [{', '.join(f'{v:g}' for v in self.values)}]"


@dataclass(frozen=True)
class Study:
    """A validated study. ``scene`` is the base scene (with ``set`` applied)."""

    path: str                       # the study file
    text: str                       # the study file as written
    scene_path: str                 # the base scene file, resolved
    scene: Scene
    samples: int                    # draws per grid point (1 when nothing is drawn)
    seed: int
    method: str
    variables: tuple[Variable, ...]
    commands: tuple[CommandPattern, ...]
    outputs: tuple[str, ...]
    chunk_size: int | None
    warm_start: bool = False        # follow each scene from its neighbour (reconfigure)

    @property
    def n(self) -> int:
        return self.scene.n

    @property
    def drawn(self) -> tuple[Variable, ...]:
        return tuple(v for v in self.variables if v.distribution is not None)

    @property
    def gridded(self) -> tuple[Variable, ...]:
        return tuple(v for v in self.variables if v.grid is not None)

    @property
    def grid_shape(self) -> tuple[int, ...]:
        return tuple(len(v.grid) for v in self.gridded)

    @property
    def scenes(self) -> int:
        """Number of scenes: the draws times every grid's length."""
        return self.samples * math.prod(self.grid_shape)

    @property
    def scene_params(self) -> dict[str, Any]:
        """The base scene's parameters as plain data (what a worker rebuilds it from)."""
        return _plain(dict(self.scene.params))

    @property
    def digest(self) -> str:
        """sha256 of the study file and the base scene's values: a changed study (or a
        changed scene file under it) gets another digest."""
        h = hashlib.sha256(self.text.encode())
        h.update(json.dumps(self.scene_params, sort_keys=True).encode())
        return h.hexdigest()


def _plain(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple, np.ndarray)):
        return [_plain(v) for v in x]
    if isinstance(x, np.generic):
        return x.item()
    return x


def _unknown(what: str, name: str, known) -> str:
    close = difflib.get_close_matches(str(name)[:MAX_SHOWN], known, n=1)
    hint = f"; did you mean '{close[0]}'?" if close else ''
    label = f"'{shown_text(name)}'" if isinstance(name, str) else shown(name)
    return f"unknown {what} {label}{hint} (known: {', '.join(known)})"


class _Checker:
    """Raises StudyError with the study file's name in front of every message."""

    def __init__(self, path: str):
        self.path = path

    def fail(self, message: str):
        raise StudyError(f"study file '{self.path}': {message}")

    def number(self, value: Any, where: str) -> float:
        """``value`` as a finite float; an int beyond the floats (400 digits) is refused
        as not finite (float() of it raised OverflowError, a traceback)."""
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.fail(f'{where}: value {shown(value)} is not a number')
        try:
            x = float(value)
        except OverflowError:
            x = math.inf
        if not math.isfinite(x):
            self.fail(f'{where}: value {shown(value)} must be finite')
        return x

    def integer(self, value: Any, where: str, low: int) -> int:
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            self.fail(f'{where}: value {shown(value)} must be a whole number >= {low}')
        return int(value)


def load_study(path: str | os.PathLike) -> Study:
    """Read and validate a study file. Raises :class:`StudyError` on any invalid input."""
    path = os.fspath(path)
    try:
        # The scene files' reading: size, encoding, nesting, duplicate keys and aliases
        # bounded and refused the same way (dea_twin.yamlio.read_yaml).
        text, doc = read_yaml_document(path, 'study file')
    except SceneError as e:
        raise StudyError(str(e)) from None
    return parse_study(doc, path=path, text=text)


def parse_study(doc: Any, path: str, text: str = '') -> Study:
    """Validate a study document (the YAML mapping); ``path`` resolves ``scene``."""
    c = _Checker(path)
    text = text or json.dumps(doc, sort_keys=True, default=str)   # what the digest covers
    if not isinstance(doc, dict):
        c.fail(f'expected a mapping with keys {", ".join(TOP_KEYS)}, got {type(doc).__name__}')
    for k in doc:
        if k not in TOP_KEYS:
            c.fail(_unknown('key', k, TOP_KEYS))
    for k in ('scene', 'variables', 'commands'):
        if k not in doc:
            c.fail(f"missing key '{k}'")

    # -- the base scene ------------------------------------------------------------------
    scene_rel = doc['scene']
    if not isinstance(scene_rel, str) or not scene_rel:
        c.fail(f"key 'scene': value {shown(scene_rel)} must be a scene file path")
    scene_path = os.path.normpath(os.path.join(os.path.dirname(os.path.abspath(path)), scene_rel))
    fixed = doc.get('set') or {}
    if not isinstance(fixed, dict):
        c.fail(f"key 'set': value {shown(fixed)} must be a mapping of scene keys")
    try:
        scene = load_scene(scene_path, **fixed)
    except SceneError as e:
        c.fail(f"key 'scene' ({scene_rel}): {e}")

    # -- sampling ------------------------------------------------------------------------
    method = doc.get('method', 'monte_carlo')
    if method not in METHODS:
        c.fail("key 'method': " + _unknown('method', method, METHODS))
    seed = c.integer(doc.get('seed', 0), "key 'seed'", 0)
    chunk_size = doc.get('chunk_size')
    if chunk_size is not None:
        chunk_size = c.integer(chunk_size, "key 'chunk_size'", 1)
    warm_start = doc.get('warm_start', False)
    if not isinstance(warm_start, bool):
        c.fail(f"key 'warm_start': value {shown(warm_start)} must be true or false")

    # -- variables -----------------------------------------------------------------------
    raw_vars = doc['variables']
    if not isinstance(raw_vars, dict):
        c.fail(f"key 'variables': expected a mapping of scene keys, got {shown(raw_vars)}")
    if not raw_vars:
        c.fail("key 'variables': the variable list is empty (name at least one scene key)")
    variables = tuple(_variable(c, scene, key, spec) for key, spec in raw_vars.items())
    drawn = any(v.distribution is not None for v in variables)
    if drawn:
        if 'samples' not in doc:
            c.fail("key 'samples': missing (the number of draws of the distributions)")
        samples = c.integer(doc['samples'], "key 'samples'", 1)
        if samples > MAX_SCENES:
            c.fail(f"key 'samples': {samples} draws are more than a study's {MAX_SCENES} scenes "
                   '(split the study into several of other seeds)')
    else:
        if 'samples' in doc and doc['samples'] != 1:
            c.fail("key 'samples': no variable has a distribution, so there is nothing to draw "
                   "(leave 'samples' out of a pure grid study)")
        samples = 1

    # -- commands and outputs ----------------------------------------------------------
    raw_cmds = doc['commands']
    if not isinstance(raw_cmds, list) or not raw_cmds:
        c.fail("key 'commands': expected a non-empty list of {activation: [...]} or "
               "{voltage: [...]}")
    scenes = samples * math.prod(len(v.grid) for v in variables if v.grid is not None)
    values = sum(v.size for v in variables)
    if scenes > MAX_SCENES or scenes * values > MAX_VALUES:
        sizes = ' x '.join([str(samples)] * (samples > 1) +
                           [str(len(v.grid)) for v in variables if v.grid is not None])
        c.fail(f'the study has {sizes} = {scenes} scenes of {values} values each, more than '
               f'{MAX_SCENES} scenes or {MAX_VALUES} values (split it into several studies '
               'of other seeds)')
    commands = tuple(_command(c, scene, i, item) for i, item in enumerate(raw_cmds))
    outputs = doc.get('outputs', list(DEFAULT_OUTPUTS))
    if not isinstance(outputs, list) or not outputs:
        c.fail(f"key 'outputs': expected a non-empty list of {', '.join(OUTPUTS)}")
    for o in outputs:
        if o not in OUTPUTS:
            c.fail("key 'outputs': " + _unknown('output', o, OUTPUTS))
    if 'ok' not in outputs:
        outputs = [*outputs, 'ok']        # every row says whether it is a verified state
    outputs = tuple(o for o in OUTPUTS if o in outputs)   # fixed column order
    return Study(path=path, text=text, scene_path=scene_path, scene=scene, samples=samples,
                 seed=seed, method=method, variables=variables, commands=commands,
                 outputs=outputs, chunk_size=chunk_size, warm_start=warm_start)


def _variable(c: _Checker, scene: Scene, key: Any, spec: Any) -> Variable:
    if key not in KEY_BY_NAME:
        c.fail(f"variable '{key}': not a scene key: " + _unknown('scene key', key, KEY_BY_NAME))
    where = f"variable '{key}'"
    if key in FIXED_KEYS:
        c.fail(f'{where}: cannot be varied in a study (the commands and the per-taxel columns '
               f'depend on it): run one study per value')
    k = KEY_BY_NAME[key]
    if not isinstance(spec, dict):
        c.fail(f'{where}: expected a mapping {{distribution: ...}} or {{grid: [...]}}, '
               f'got {shown(spec)}')
    per_taxel = spec.get('per_taxel', False)
    if not isinstance(per_taxel, bool):
        c.fail(f"{where}: 'per_taxel' must be true or false, got {shown(per_taxel)}")
    if per_taxel and k.shape == 'global':
        c.fail(f"{where}: 'per_taxel' is for keys with one value per taxel or junction; "
               f"'{key}' has one value for the scene")
    size = (scene.n if k.shape == 'taxel' else scene.n - 1) if per_taxel else 1
    if per_taxel and size < 1:
        c.fail(f"{where}: 'per_taxel' on a junction key needs at least 2 taxels")
    kinds = [s for s in ('distribution', *GRIDS) if s in spec]
    if len(kinds) != 1:
        c.fail(f"{where}: give exactly one of 'distribution', {', '.join(repr(g) for g in GRIDS)}"
               + (f" (got {', '.join(kinds)})" if kinds else ''))
    kind = kinds[0]
    if kind == 'distribution':
        dist = _distribution(c, where, k, spec)
        return Variable(key=key, distribution=dist, grid=None, per_taxel=per_taxel, size=size)
    for s in spec:
        if s not in (kind, 'per_taxel'):
            c.fail(f'{where}: ' + _unknown('setting', s, (kind, 'per_taxel')))
    grid = _grid(c, where, kind, spec[kind], size, per_taxel)
    _check_grid(c, where, scene, k, grid)
    return Variable(key=key, distribution=None, grid=grid, per_taxel=per_taxel, size=size)


def breaks_rule(key, x: np.ndarray) -> tuple[np.ndarray, str]:
    """(bad, text): where the values x (any shape) [SI unit of the key] break the key's
    rule and bounds (MODEL.md section 9, the ``Key`` of dea_twin/model/scene.py), and
    the rule in words. Vectorised, so a million draws or grid points cost milliseconds
    (Scene.replace checks one value in ~30 us). A key that is not a number ('choice',
    'flag') has every value bad: its values go through Scene.replace instead."""
    low, high = key.bounds or (-np.inf, np.inf)
    with np.errstate(invalid='ignore'):
        inside = (x >= low) & (x <= high)
        if key.rule == 'positive':
            good, text = (x > 0) & inside, '> 0'
        elif key.rule == 'nonnegative':
            good, text = (x == 0) | ((x >= 0) & inside), '>= 0'
        elif key.rule == 'fraction':
            good, text = (x > 0) & (x <= 1) & inside, 'in (0, 1]'
        elif key.rule == 'count':
            good, text = inside & (x == np.floor(x)), 'a whole number'
        elif key.rule == 'finite':
            good, text = inside, 'finite'
        else:
            good, text = np.zeros(np.shape(x), bool), rule_text(key)
    if np.isfinite(low) or np.isfinite(high):
        text += f' and within [{low:g}, {high:g}]'
    return ~(good & np.isfinite(x)), text


def _check_grid(c: _Checker, where: str, scene: Scene, k, grid: tuple) -> None:
    """Every grid point obeys the key's rule, in bounded time, or StudyError naming the
    first point that does not, with the scene's own message (Scene.replace).

    Numbers (and per-taxel tuples of numbers) are checked at once by
    :func:`breaks_rule`; any other value (a word of a 'choice' key, a flag) by
    Scene.replace, once per distinct value. A 1e7-point linspace took > 90 s point by
    point; the check now costs ~1 s per 1e7 points."""
    def refuse(point: Any) -> None:
        try:
            scene.replace(**{k.name: list(point) if isinstance(point, tuple) else point})
        except SceneError as e:
            c.fail(f'{where}: grid value {shown(point)}: {e}')

    numbers = all(isinstance(p, (float, tuple)) for p in grid)
    if numbers and k.rule not in ('choice', 'flag'):
        bad, text = breaks_rule(k, np.asarray(grid, dtype=float).reshape(len(grid), -1))
        rows = np.flatnonzero(bad.any(axis=1))
        if rows.size:
            point = grid[int(rows[0])]
            refuse(point)             # the scene's own message
            c.fail(f'{where}: grid value {shown(point)} breaks the rule of the scene key '
                   f'(value must be {text})')
        refuse(grid[0])               # a rule breaks_rule does not know
        return
    seen: set = set()
    for point in grid:
        tag = (type(point).__name__, repr(point)[:MAX_SHOWN])
        if tag not in seen:
            seen.add(tag)
            refuse(point)


def _distribution(c: _Checker, where: str, k, spec: dict) -> Distribution:
    name = spec['distribution']
    if not isinstance(name, str) or name not in DISTRIBUTIONS:
        c.fail(f'{where}: ' + _unknown('distribution', name, DISTRIBUTIONS))
    if k.rule not in ('positive', 'nonnegative', 'finite', 'fraction'):
        c.fail(f"{where}: a distribution needs a real-valued key; '{k.name}' is a "
               f"{k.rule} key (use a grid)")
    names = DISTRIBUTIONS[name]
    for s in spec:
        if s not in ('distribution', 'per_taxel', *names):
            c.fail(f'{where}: ' + _unknown(f'parameter of {name}', s, names))
    for s in names:
        if s not in spec:
            c.fail(f"{where}: distribution {name} needs '{s}' (parameters: {', '.join(names)})")
    p = {s: c.number(spec[s], f'{where}: {s}') for s in names}
    if name == 'normal' and not p['std'] > 0:
        c.fail(f"{where}: std {p['std']:g} must be > 0")
    if name in ('uniform', 'loguniform') and not p['high'] > p['low']:
        c.fail(f"{where}: high {p['high']:g} must be > low {p['low']:g}")
    if name == 'loguniform' and not p['low'] > 0:
        c.fail(f"{where}: loguniform low {p['low']:g} must be > 0")
    if name == 'lognormal' and not (p['median'] > 0 and p['sigma'] > 0):
        c.fail(f"{where}: lognormal median and sigma must be > 0")
    return Distribution(name, p)


def _grid(c: _Checker, where: str, kind: str, raw: Any, size: int, per_taxel: bool) -> tuple:
    """The grid points: floats or words (a tuple of ``size`` floats each per taxel)."""
    if kind == 'grid':
        if not isinstance(raw, list) or not raw:
            c.fail(f"{where}: 'grid' must be a non-empty list of values, got {shown(raw)}")
        if per_taxel:
            for v in raw:
                if not isinstance(v, list) or len(v) != size:
                    c.fail(f"{where}: with per_taxel each grid value is a list of {size}, "
                           f"got {shown(v)}")
            return tuple(tuple(c.number(x, where) for x in v) for v in raw)
        for v in raw:
            if isinstance(v, (list, dict)):
                c.fail(f'{where}: grid value {shown(v)} must be a single value (one value per '
                       "taxel or junction: 'per_taxel: true' and a list per grid value)")
        return tuple(c.number(v, where) if isinstance(v, int) and not isinstance(v, bool) else v
                     for v in raw)
    if not isinstance(raw, list) or len(raw) != 3:
        c.fail(f"{where}: '{kind}' must be [start, stop, num], got {shown(raw)}")
    if per_taxel:
        c.fail(f"{where}: '{kind}' gives scalars; with per_taxel write the lists under 'grid'")
    start, stop = c.number(raw[0], f"{where}: {kind} start"), c.number(raw[1], f'{where}: {kind} stop')
    num = c.integer(raw[2], f'{where}: {kind} num', 1)
    if num > MAX_SCENES:
        c.fail(f"{where}: {kind} num {num} is more than a study's {MAX_SCENES} scenes")
    if kind == 'geomspace' and not (start > 0 and stop > 0):
        c.fail(f"{where}: geomspace needs start and stop > 0")
    values = (np.linspace if kind == 'linspace' else np.geomspace)(start, stop, num)
    return tuple(float(v) for v in values)


def _command(c: _Checker, scene: Scene, i: int, item: Any) -> CommandPattern:
    where = f'command {i}'
    if not isinstance(item, dict) or len(item) != 1:
        c.fail(f'{where}: expected {{activation: [...]}} or {{voltage: [...]}}, got {shown(item)}')
    (kind, values), = item.items()
    if kind not in ('activation', 'voltage'):
        c.fail(f'{where}: ' + _unknown('command kind', kind, ('activation', 'voltage')))
    if not isinstance(values, list):
        c.fail(f'{where}: {kind} {shown(values)} must be a list of {scene.n} values '
               '(one per taxel)')
    vals = tuple(c.number(v, f'{where}: {kind}') for v in values)
    try:
        Command.of(scene, **{kind: vals})      # length and range on the base scene
    except CommandError as e:
        c.fail(f'{where}: {e}')
    return CommandPattern(kind, vals)

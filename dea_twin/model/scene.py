"""Scenes: the geometry and material of a DEA array, read from a ROS 2 parameters file.

A scene file is the YAML of MODEL.md section 9::

    dea_twin:
      ros__parameters:
        taxels: 3
        de_length: 0.01        # a scalar applies to every taxel
        spacer_radius: [0.002, 0.0025, 0.003]   # a list gives one value each

Keys left out take the paper's nominal values (MODEL.md section 6). A scalar is
broadcast to every taxel (or every junction, for ``frame_stiffness``); a list must
have exactly N (or N - 1) entries. Every number has physical bounds, stated in the
:data:`KEYS` table (which also drives the ROS parameter descriptors, the "did you
mean" hint and docs/SCENES.md). Invalid input raises :class:`SceneError` with one
line that names the key, the value (at most MAX_SHOWN characters of it) and the rule.

The scene takes already-parsed mappings (:meth:`Scene.from_params`): reading the file
(the hardened YAML of :mod:`dea_twin.yamlio`, its node block of
:mod:`dea_twin.scenefile`) is done outside the model, and ``dea_twin.load_scene``
composes the two. The model imports no YAML.

The :class:`Scene` keeps the parameters as written (``scene.params``), so an
override of ``taxels`` re-broadcasts scalar values to the new size.
"""

from __future__ import annotations

import difflib
import math
import numbers
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Mapping

import numpy as np

from .errors import SceneError
from .faults import KINDS, Fault, parse_faults
# shown, shown_text and MAX_SHOWN are also read from here by modules written before
# dea_twin.model.text was their home (a re-export, not a second definition).
from .text import MAX_SHOWN, kind_of, shown, shown_text  # noqa: F401

NODE_NAME = 'dea_twin'

# Shapes of a key's value: one number for the scene, one per taxel, one per junction.
GLOBAL, TAXEL, JUNCTION = 'global', 'taxel', 'junction'


@dataclass(frozen=True)
class Key:
    """One scene key: its default, shape, rule, unit and meaning."""

    name: str
    default: Any
    shape: str
    rule: str          # 'count', 'positive', 'nonnegative', 'finite', 'fraction', 'choice', 'flag',
                       # 'faults' (a list of fault texts, dea_twin/model/faults.py)
    unit: str
    description: str
    live: bool = False  # may change while the node runs (re-solves, no re-meshing)
    choices: tuple[str, ...] = ()   # the allowed words of a 'choice' key
    # [low, high] of a number (SI units, closed). 'positive' and 'finite' keys lie in it,
    # 'nonnegative' keys are 0 or in it, 'fraction' keys in (0, 1] and above low.
    bounds: tuple[float, float] | None = None
    note: str = ''      # why the bounds are where they are, when that is not obvious


# Physical bounds shared by keys of one kind (closed intervals, SI units). The lower
# ends are physical floors, far above the denormal range (a 5e-324 m spacer is a
# bug, not a scene); the upper ends are beyond any DEA array the model describes.
LENGTH = (1e-9, 10.0)              # m: a nanometre to ten metres per segment
STIFFNESS = (1e-9, 1e12)           # N/m
MASS = (1e-15, 1e3)                # kg (a key may also be 0: massless)
DAMPING = (1e-15, 1e9)             # N s/m
TIME = (1e-9, 1e9)                 # s
# Peak memory of a solve grows linearly with N (the banded Hessian and its factor).
# Measured on this project's host with the cold start of bench/core.py's scene: peak
# RSS 166 MB at N = 3 (the interpreter, numpy, numba) and 301 MB at N = 10 000, so
# about 13.5 kB per taxel (docs/BENCHMARKS.md has the benchmark's own figure).
MAX_TAXELS = 100_000
_TAXEL_BYTES = 13_500              # peak RSS per taxel above the interpreter's own [B]
_TAXELS_NOTE = (f'the solver needs about {_TAXEL_BYTES / 1e3:.1f} kB per taxel, '
                f'about {MAX_TAXELS * _TAXEL_BYTES / 1e9:.1f} GB at N = {MAX_TAXELS}')

# The contract of MODEL.md section 9, with the paper's nominal values (section 6),
# followed by the runtime options of the solver and the node.
KEYS: tuple[Key, ...] = (
    Key('taxels', 3, GLOBAL, 'count', '', 'number of taxels N', bounds=(1, MAX_TAXELS),
        note=_TAXELS_NOTE),
    Key('prestretch', 0.01, GLOBAL, 'finite', 'm', 'horizontal pre-stretch d of the right clamp',
        bounds=(-1e4, 1e4), note='longer than an array of the largest N'),
    Key('bias_anchor_depth', 0.01, GLOBAL, 'positive', 'm',
        'depth w of the bias-spring anchors below the membrane plane', bounds=LENGTH),
    Key('spacer_radius', 0.0025, TAXEL, 'positive', 'm', 'spacer half-width r_i', bounds=LENGTH),
    Key('de_length', 0.01, TAXEL, 'positive', 'm', 'DE segment rest length l_DE0,i',
        bounds=LENGTH),
    Key('silicone_length', 0.01, TAXEL, 'positive', 'm', 'silicone segment rest length l_S0,i',
        bounds=LENGTH),
    Key('de_stiffness', 19600.0, TAXEL, 'positive', 'N/m', 'DE segment stiffness k_DE,i',
        bounds=STIFFNESS),
    Key('silicone_stiffness', 19600.0, TAXEL, 'positive', 'N/m',
        'silicone segment stiffness k_S,i', bounds=STIFFNESS),
    Key('bias_stiffness', 1.0e7, TAXEL, 'positive', 'N/m', 'bias spring stiffness k_B,i',
        live=True, bounds=STIFFNESS),
    Key('bias_free_length', 0.02, TAXEL, 'positive', 'm', 'bias spring free length d_i0',
        live=True, bounds=LENGTH),
    Key('frame_stiffness', 0.0, JUNCTION, 'nonnegative', 'N/m',
        'frame spring stiffness k_F,i at the N - 1 junctions', live=True, bounds=STIFFNESS),
    Key('de_mass', 1.18e-5, TAXEL, 'nonnegative', 'kg', 'mass m_DE,i of one DE segment',
        live=True, bounds=MASS),
    Key('silicone_mass', 2.8e-5, TAXEL, 'nonnegative', 'kg',
        'mass m_S,i of one silicone segment', live=True, bounds=MASS),
    Key('spacer_mass', 0.01, TAXEL, 'nonnegative', 'kg', 'spacer mass m_RF,i', live=True,
        bounds=MASS),
    Key('gravity', 9.81, GLOBAL, 'nonnegative', 'm/s^2', 'gravity g; 0 drops every gravity term',
        live=True, bounds=(1e-9, 1e3)),
    Key('activation_drop', 0.2, GLOBAL, 'fraction', '',
        'stiffness drop s of a fully activated DE (0 < s <= 1)', live=True, bounds=(1e-9, 1.0)),
    Key('full_activation_voltage', 4000.0, GLOBAL, 'positive', 'V',
        'voltage V_full that gives the full stiffness drop s', live=True, bounds=(1e-3, 1e6)),
    Key('max_voltage', 5000.0, GLOBAL, 'positive', 'V', 'commands above this are refused',
        live=True, bounds=(1e-3, 1e6)),
    Key('relative_permittivity', 2.8, GLOBAL, 'positive', '', 'relative permittivity eps_r',
        live=True, bounds=(1.0, 1e5), note='no dielectric is below vacuum'),
    Key('de_thickness', 5.0e-5, TAXEL, 'positive', 'm', 'DE rest thickness z0', live=True,
        bounds=(1e-9, 0.1)),
    # Constitutive laws beyond the paper (docs/HARD_CASES.md).
    Key('membrane_model', 'linear', GLOBAL, 'choice', '',
        "membrane segments: 'linear' springs (the paper) or 'tension_only' (a slack "
        "membrane wrinkles instead of carrying compression), or pure-shear strips of the same "
        "small-strain stiffness: 'neo_hookean', 'gent' (locking at de_locking / "
        "silicone_locking; MODEL.md 11, docs/PHYSICS.md)",
        choices=('linear', 'tension_only', 'neo_hookean', 'gent')),
    Key('de_locking', 30.0, GLOBAL, 'positive', '',
        "Gent locking parameter J_m of the DE segments (membrane_model 'gent')",
        bounds=(1e-3, 1e9), note='above ~1e9 Gent is neo-Hookean to rounding'),
    Key('silicone_locking', 30.0, GLOBAL, 'positive', '',
        "Gent locking parameter J_m of the silicone segments (membrane_model 'gent')",
        bounds=(1e-3, 1e9), note='above ~1e9 Gent is neo-Hookean to rounding'),
    Key('electromechanics', 'stiffness_drop', GLOBAL, 'choice', '',
        "how a voltage acts on the DE: 'stiffness_drop' (the paper's equivalent-stiffness "
        "rule, MODEL.md 4) or 'maxwell' (the electrical enthalpy -1/2 C v^2, v = "
        'full_activation_voltage sqrt(a); MODEL.md 11, docs/PHYSICS.md)', live=True,
        choices=('stiffness_drop', 'maxwell')),
    Key('breakdown_field', 0.0, GLOBAL, 'nonnegative', 'V/m',
        "breakdown field E_b of the DE: a state with v / z >= E_b breaks the rule "
        "'breakdown' (0 = not checked; MODEL.md 11)", live=True, bounds=(1.0, 1e12),
        note='no film holds 1e12 V/m'),
    Key('bias_model', 'linear', GLOBAL, 'choice', '',
        "bias element: 'linear' spring (the paper) or 'bistable' (double well, stable "
        'lengths d_i0 -/+ bistable_gap, stiffness k_B in the wells, -k_B/2 between)',
        choices=('linear', 'bistable')),
    Key('bistable_gap', 0.002, TAXEL, 'positive', 'm',
        'half the distance between the two stable lengths of a bistable bias element',
        bounds=LENGTH),
    # Physical validity (State.physical, dea_twin/model/validity.py).
    Key('max_stretch', 5.5, GLOBAL, 'positive', '',
        'largest stretch l / l_0 of a membrane segment before the state is flagged as '
        'torn (silicone DE films break at about 450 % elongation; docs/PHYSICS.md)', live=True,
        bounds=(1.0, 1e3), note='a stretch limit below 1 would flag the rest state'),
    # Time response (MODEL.md section 10): every term defaults to off.
    Key('dynamics', 'static', GLOBAL, 'choice', '',
        "time response: 'static' (equilibrium at once), 'quasi_static' (creep and "
        "charging, no inertia), 'inertial' (the full equations) or 'auto'",
        live=True, choices=('static', 'quasi_static', 'inertial', 'auto')),
    Key('de_damping', 0.0, TAXEL, 'nonnegative', 'N s/m', 'dashpot c of each DE segment',
        live=True, bounds=DAMPING),
    Key('silicone_damping', 0.0, TAXEL, 'nonnegative', 'N s/m',
        'dashpot c of each silicone segment', live=True, bounds=DAMPING),
    Key('bias_damping', 0.0, TAXEL, 'nonnegative', 'N s/m', 'dashpot c of each bias spring',
        live=True, bounds=DAMPING),
    Key('mass_damping', 0.0, GLOBAL, 'nonnegative', '1/s',
        'drag alpha m v on every lumped mass (Rayleigh mass term)', live=True, bounds=(1e-15, 1e9)),
    Key('de_relaxation_strength', 0.0, TAXEL, 'nonnegative', '',
        'stiffness g k_DE of the Maxwell branch of each DE segment (0 = none)', live=True,
        bounds=(1e-15, 1e6)),
    Key('de_relaxation_time', 1.0, TAXEL, 'positive', 's', 'relaxation time tau of the DE branch',
        live=True, bounds=TIME),
    Key('silicone_relaxation_strength', 0.0, TAXEL, 'nonnegative', '',
        'stiffness g k_S of the Maxwell branch of each silicone segment (0 = none)', live=True,
        bounds=(1e-15, 1e6)),
    Key('silicone_relaxation_time', 1.0, TAXEL, 'positive', 's',
        'relaxation time tau of the silicone branch', live=True, bounds=TIME),
    Key('electrode_resistance', 0.0, TAXEL, 'nonnegative', 'Ohm',
        'series resistance R_i of each taxel\'s electrodes (0 = ideal voltage source)', live=True,
        bounds=(1e-9, 1e15)),
    Key('spacer_inertia', None, TAXEL, 'positive', 'kg m^2',
        'rotational inertia J_i of each spacer (left out: m_RF r^2 / 3 + m_DE r^2)', live=True,
        bounds=(1e-30, 1e3)),
    # The hardware around the array (MODEL.md section 12): every term defaults to off.
    Key('amplifier_delay', 0.0, GLOBAL, 'nonnegative', 's',
        'pure delay of the amplifier: a command reaches it this much later (0 = none)',
        live=True, bounds=(1e-9, 1e3)),
    Key('amplifier_slew_rate', 0.0, GLOBAL, 'nonnegative', 'V/s',
        'largest |du_amp/dt| of the amplifier output (0 = unlimited)', live=True,
        bounds=(1e-3, 1e15)),
    Key('amplifier_bits', 0, GLOBAL, 'count', '',
        'the amplifier output is quantised to max_voltage / 2^bits steps (0 = exact)',
        live=True, bounds=(0, 32), note='no high-voltage amplifier resolves more than 32 bits'),
    Key('amplifier_current_limit', 0.0, GLOBAL, 'nonnegative', 'A',
        'largest electrode current |(u_amp - v) / R| (0 = unlimited; needs '
        'electrode_resistance > 0)', live=True, bounds=(1e-15, 1e3)),
    Key('capacitance_noise', 0.0, GLOBAL, 'nonnegative', 'F',
        'standard deviation of the white noise on each measured capacitance sample',
        live=True, bounds=(1e-21, 1.0)),
    Key('capacitance_bias', 0.0, GLOBAL, 'finite', 'F', 'constant offset of the measured '
        'capacitance', live=True, bounds=(-1.0, 1.0)),
    Key('capacitance_drift', 0.0, GLOBAL, 'nonnegative', 'F',
        'standard deviation of the Gauss-Markov drift of the measured capacitance (0 = none)',
        live=True, bounds=(1e-21, 1.0)),
    Key('capacitance_drift_time', 1.0, GLOBAL, 'positive', 's',
        'time constant of the capacitance drift', live=True, bounds=TIME),
    Key('stroke_noise', 0.0, GLOBAL, 'nonnegative', 'm',
        'standard deviation of the white noise on each measured stroke sample', live=True,
        bounds=(1e-15, 10.0)),
    Key('sensor_rate', 0.0, GLOBAL, 'nonnegative', 'Hz',
        "rate of the node's measured topics (0 = with every state)", live=True,
        bounds=(0.01, 1e6)),
    Key('noise_seed', 0, GLOBAL, 'count', '',
        'seed of the one random stream of the sensors: the same seed and inputs give the '
        'same numbers', live=True, bounds=(0, 2**53 - 1), note='integers a float holds exactly'),
    Key('faults', (), GLOBAL, 'faults', '',
        'faults of the hardware, a list of "KIND:TAXEL" (from the start) or '
        '"KIND:TAXEL@TIME" (from simulated time TIME [s]); KIND one of open, short, stuck, '
        'sensor_dropout; e.g. ["open:2", "short:1@0.5"] (MODEL.md 12)', live=True),
    # Runtime options (not physics).
    Key('fidelity', 'full', GLOBAL, 'choice', '',
        "model fidelity of a solve: 'full', 'linear' (one tangent step, not verified), "
        "'reduced' (gravity dropped, a mirror-fixed rotation held at 0; certified against "
        "the full model) or 'auto' "
        '(reduced where provably within tol); see dea_twin/model/fidelity.py',
        live=True, choices=('full', 'linear', 'reduced', 'auto')),
    Key('solver_tolerance', 1.0e-10, GLOBAL, 'positive', '',
        'equilibrium tolerance: largest Newton correction, relative to the mean l_DE0', live=True,
        bounds=(1e-15, 0.1), note='below 1e-15 is under the rounding of the lengths'),
    Key('max_iterations', 100, GLOBAL, 'count', '', 'Newton iteration limit per solve', live=True,
        bounds=(1, 1_000_000)),
    Key('publish_rate', 10.0, GLOBAL, 'positive', 'Hz', 'heartbeat rate of the twin node',
        live=True, bounds=(0.01, 1000.0),
        note='a heartbeat at most every 100 s and at least every millisecond'),
    Key('dynamics_rtol', 1.0e-4, GLOBAL, 'positive', '',
        'relative error target of the time integration on the strokes', live=True,
        bounds=(1e-9, 1.0),
        note="below 1e-9 the target is under the stepper's rounding: measured in "
             'docs/DYNAMICS.md'),
    Key('time_step', 0.001, GLOBAL, 'positive', 's',
        'the node advances the twin by this much simulated time per step (dynamics not static)',
        live=True, bounds=(1e-9, 1e3)),
    Key('real_time_factor', 1.0, GLOBAL, 'nonnegative', '',
        'simulated seconds per wall-clock second of the node (0 = as fast as possible)',
        live=True, bounds=(1e-9, 1e6)),
    Key('publish_clock', False, GLOBAL, 'flag', '',
        'the node publishes /clock from its simulated time (a clock source, as Gazebo is)'),
    Key('lockstep', False, GLOBAL, 'flag', '',
        'a twin in time advances exactly one time_step per command message and then '
        'publishes that step (the controller drives simulated time; no step timer)'),
    Key('view_rate', 30.0, GLOBAL, 'positive', 'Hz',
        'rate of the view outputs (~/spacer_poses, ~/markers, the Foxglove scene)',
        bounds=(0.01, 1000.0), note='at most every 100 s and at least every millisecond'),
    Key('command_interface', 'voltage', GLOBAL, 'choice', '',
        "the field of a JointState command on ~/taxel_commands that carries the command: "
        "'voltage' reads effort [V], 'activation' reads position [0, 1]; the other fields "
        'are ignored (as ros2_control\'s topic bridge fills them all)',
        live=True, choices=('voltage', 'activation')),
)
KEY_BY_NAME: Mapping[str, Key] = MappingProxyType({k.name: k for k in KEYS})
# Key rules whose values are not on a line: never interpolated between two scenes.
DISCRETE_RULES = frozenset({'count', 'flag', 'choice', 'faults'})


def _g(x: float) -> str:
    return f'{x:g}'


def rule_text(key: Key) -> str:
    """The rule of one key in words, with its bounds and unit: 'in [1e-09, 10] m'."""
    unit = f' {key.unit}' if key.unit else ''
    if key.rule == 'flag':
        return 'true or false'
    if key.rule == 'choice':
        return 'one of ' + ', '.join(repr(c) for c in key.choices)
    if key.rule == 'faults':
        return 'a list of "KIND:TAXEL" or "KIND:TAXEL@TIME" texts, KIND one of ' + ', '.join(KINDS)
    lo, hi = key.bounds
    if key.rule == 'count':
        text = f'a whole number in [{lo}, {hi}]'
    elif key.rule == 'positive':
        text = f'in [{_g(lo)}, {_g(hi)}]{unit}'
    elif key.rule == 'nonnegative':
        text = f'0 or in [{_g(lo)}, {_g(hi)}]{unit}'
    elif key.rule == 'fraction':
        text = f'in (0, 1], at least {_g(lo)}'
    else:
        text = f'finite, in [{_g(lo)}, {_g(hi)}]{unit}'
    return f'{text} ({key.note})' if key.note else text


def _check_number(key: Key, value: Any, where: str = '') -> Any:
    """Return ``value`` as a float (an int for a 'count' key, the word of a 'choice' key,
    the bool of a 'flag'), or raise SceneError naming key, value and rule."""
    label = f"scene key '{key.name}'{where}"
    if key.rule == 'flag':
        if not isinstance(value, (bool, np.bool_)):
            raise SceneError(f'{label}: value {shown(value)} must be true or false')
        return bool(value)
    if key.rule == 'choice':
        if not isinstance(value, str) or value not in key.choices:
            raise SceneError(f'{label}: value {shown(value)} must be {rule_text(key)}')
        return value
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise SceneError(f'{label}: value {shown(value)} is not a number')
    try:
        x = float(value)
    except OverflowError:           # an integer beyond the floats
        x = math.inf if value > 0 else -math.inf
    if not math.isfinite(x):
        raise SceneError(f'{label}: value {shown(value)} must be finite')
    lo, hi = key.bounds
    if key.rule == 'count':
        ok = x == int(x) and lo <= x <= hi
    elif key.rule == 'positive':
        ok = lo <= x <= hi
    elif key.rule == 'nonnegative':
        ok = x == 0 or lo <= x <= hi
    elif key.rule == 'fraction':
        ok = lo <= x <= 1
    else:
        ok = lo <= x <= hi
    if not ok:
        sign = {'positive': '> 0, ', 'nonnegative': '>= 0: '}.get(key.rule, '') if x <= 0 else ''
        raise SceneError(f'{label}: value {shown(value)} must be {sign}{rule_text(key)}')
    return int(x) if key.rule == 'count' else x


def _broadcast(key: Key, value: Any, n: int) -> np.ndarray | float:
    """Check one value against its key and broadcast it to its shape for N = n."""
    if value is None and key.default is None:     # left out: derived from other keys
        return None
    if key.rule == 'faults':
        return parse_faults(value.tolist() if isinstance(value, np.ndarray) else value, n)
    if key.shape == GLOBAL:
        if isinstance(value, (list, tuple, np.ndarray)):
            one = {'choice': 'word', 'flag': 'true or false'}.get(key.rule, 'number')
            raise SceneError(f"scene key '{key.name}': value {shown(value)} must be a single "
                             f'{one}, not a list')
        return _check_number(key, value)
    size = n if key.shape == TAXEL else n - 1
    what = 'taxels' if key.shape == TAXEL else 'junctions (N - 1)'
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, (list, tuple)):
        if len(value) != size:
            raise SceneError(f"scene key '{key.name}': list {shown(value)} has {len(value)} "
                             f'entries, but the scene has {size} {what}')
        return np.array([_check_number(key, v, f'[{i}]') for i, v in enumerate(value)])
    return np.full(size, _check_number(key, value))


def check_key_name(name: Any) -> Key:
    """The Key named ``name``; SceneError naming it (and the closest key) otherwise."""
    if not isinstance(name, str):
        raise SceneError(f'scene key {shown(name)} ({kind_of(name)}) is not a name; '
                         'scene keys are words such as taxels')
    if name not in KEY_BY_NAME:
        close = difflib.get_close_matches(name[:MAX_SHOWN], KEY_BY_NAME, n=1)
        hint = f"; did you mean '{close[0]}'?" if close else ''
        raise SceneError(f'unknown scene key {shown(name)}{hint} '
                         f'(the {len(KEYS)} scene keys are listed in docs/SCENES.md)')
    return KEY_BY_NAME[name]


@dataclass(frozen=True, eq=False)
class Scene:
    """A validated DEA-array scene. Arrays are per taxel, shape (N,), or per junction, (N-1,).

    SI units throughout (m, N/m, kg, V). Build one with :func:`load_scene` or
    :meth:`Scene.from_params`; derive variants with :meth:`Scene.replace`.
    """

    n: int
    prestretch: float
    bias_anchor_depth: float
    spacer_radius: np.ndarray
    de_length: np.ndarray
    silicone_length: np.ndarray
    de_stiffness: np.ndarray
    silicone_stiffness: np.ndarray
    bias_stiffness: np.ndarray
    bias_free_length: np.ndarray
    frame_stiffness: np.ndarray
    de_mass: np.ndarray
    silicone_mass: np.ndarray
    spacer_mass: np.ndarray
    gravity: float
    activation_drop: float
    full_activation_voltage: float
    max_voltage: float
    relative_permittivity: float
    de_thickness: np.ndarray
    membrane_model: str
    de_locking: float
    silicone_locking: float
    electromechanics: str
    breakdown_field: float
    bias_model: str
    bistable_gap: np.ndarray
    max_stretch: float
    dynamics: str
    de_damping: np.ndarray
    silicone_damping: np.ndarray
    bias_damping: np.ndarray
    mass_damping: float
    de_relaxation_strength: np.ndarray
    de_relaxation_time: np.ndarray
    silicone_relaxation_strength: np.ndarray
    silicone_relaxation_time: np.ndarray
    electrode_resistance: np.ndarray
    spacer_inertia: np.ndarray | None
    amplifier_delay: float
    amplifier_slew_rate: float
    amplifier_bits: int
    amplifier_current_limit: float
    capacitance_noise: float
    capacitance_bias: float
    capacitance_drift: float
    capacitance_drift_time: float
    stroke_noise: float
    sensor_rate: float
    noise_seed: int
    faults: tuple[Fault, ...]
    fidelity: str
    solver_tolerance: float
    max_iterations: int
    publish_rate: float
    dynamics_rtol: float
    time_step: float
    real_time_factor: float
    publish_clock: bool
    lockstep: bool
    view_rate: float
    command_interface: str
    params: Mapping[str, Any] = field(repr=False, compare=False)
    source: str | None = field(default=None, compare=False)

    @classmethod
    def from_params(cls, params: Mapping[str, Any] | None = None, source: str | None = None,
                    **overrides: Any) -> 'Scene':
        """Validate ``params`` (a ``ros__parameters`` mapping) plus ``overrides``."""
        raw = dict(params or {})
        raw.update(overrides)
        for name in raw:
            check_key_name(name)
        full = {k.name: raw.get(k.name, k.default) for k in KEYS}
        n = _check_number(KEY_BY_NAME['taxels'], full['taxels'])
        values = {k.name: _broadcast(k, full[k.name], n) for k in KEYS if k.name != 'taxels'}
        for v in values.values():
            if isinstance(v, np.ndarray):
                v.setflags(write=False)
        return cls(n=n, params=MappingProxyType(full), source=source, **values)

    def __eq__(self, other: object) -> bool:
        """Equal when every validated value is (the file and the spelling do not count)."""
        if not isinstance(other, Scene):
            return NotImplemented
        return all(np.array_equal(getattr(self, k.name if k.name != 'taxels' else 'n'),
                                  getattr(other, k.name if k.name != 'taxels' else 'n'))
                   for k in KEYS)

    __hash__ = None

    def replace(self, **overrides: Any) -> 'Scene':
        """A new scene with some keys changed, re-validated (``taxels`` re-broadcasts).

        With the same taxel count only the changed keys are validated again (every
        rule is per key); the others keep their validated values."""
        if 'taxels' in overrides:
            return Scene.from_params(self.params, source=self.source, **overrides)
        values = {k.name: getattr(self, k.name) for k in KEYS if k.name != 'taxels'}
        for name, value in overrides.items():
            key = check_key_name(name)
            v = _broadcast(key, value, self.n)
            if isinstance(v, np.ndarray):
                v.setflags(write=False)
            values[name] = v
        params = dict(self.params)
        params.update(overrides)
        return Scene(n=self.n, params=MappingProxyType(params), source=self.source, **values)

    @property
    def total_length(self) -> float:
        """L = sum_i (2 l_S0,i + 2 l_DE0,i + 2 r_i) [m], the undeformed length (MODEL.md 1)."""
        return float(np.sum(2 * self.silicone_length + 2 * self.de_length + 2 * self.spacer_radius))

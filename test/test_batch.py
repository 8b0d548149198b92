"""The batched cold starts of a study's chunk (dea_twin/model/batch.py) against the
per-scene path they stand in for (a Twin per scene, then its updates): the rows to the
bit, on scenes that differ from the defaults in every batch key, with some scenes that
leave the fast path (so the fallback is exercised in the same chunk), and what the batch
declines."""

from __future__ import annotations

import dataclasses
import os

import numpy as np
import pytest

import dea_twin
from dea_twin.model import batch
from dea_twin.model.command import Command
from dea_twin.study import load_study
from dea_twin.study.runner import plan, solve_chunk
from dea_twin.study.sampling import overrides_of

from helpers import assert_verified_minimum

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCENE = os.path.join(ROOT, 'config', 'three_taxel.yaml')

# N = 4, heavier spacers, every batch key drawn but the permittivity (set: a scalar
# one); max_stretch near the stretches reached (1.07-1.19 at rest here), so some
# references are torn (the cold start then tries its other load path: left to the
# twin) and some commanded states are (batched rows with `physical` False); soft bias
# springs at the low end, where the fast path can give way.
STUDY = """\
scene: {scene}
set: {{taxels: 4, prestretch: 0.012, spacer_mass: 0.012, relative_permittivity: 3.1}}
samples: {samples}
seed: 11
variables:
  de_stiffness: {{distribution: normal, mean: 19600.0, std: 1960.0, per_taxel: true}}
  silicone_stiffness: {{distribution: normal, mean: 21000.0, std: 1000.0, per_taxel: true}}
  de_length: {{distribution: normal, mean: 0.01, std: 0.0003, per_taxel: true}}
  silicone_length: {{distribution: uniform, low: 0.009, high: 0.011}}
  spacer_radius: {{distribution: uniform, low: 0.002, high: 0.003, per_taxel: true}}
  bias_stiffness: {{distribution: loguniform, low: 3.0e2, high: 1.0e7}}
  bias_free_length: {{distribution: uniform, low: 0.018, high: 0.022, per_taxel: true}}
  bias_anchor_depth: {{distribution: uniform, low: 0.0, high: 0.003}}
  prestretch: {{distribution: uniform, low: 0.0, high: 0.02}}
  de_thickness: {{distribution: uniform, low: 4.0e-5, high: 6.0e-5, per_taxel: true}}
  max_stretch: {{distribution: uniform, low: 1.15, high: 1.4}}
commands:
  - activation: [0, 1, 0, 0.5]
  - voltage: [0, 0, 3000, 0]
outputs: [stroke, G, theta, capacitance, ok, physical, iterations, residual]
"""


@pytest.fixture(scope='module')
def task(tmp_path_factory):
    d = tmp_path_factory.mktemp('batch')
    path = d / 'study.yaml'
    path.write_text(STUDY.format(scene=SCENE, samples=80))
    study = load_study(str(path))
    return study, plan(study, chunk_size=study.scenes).task(0)


def _one_by_one(task):
    """The chunk with the batch declined: every scene a Twin of its own."""
    original = batch.unsupported
    batch.unsupported = lambda *_: 'declined by the test'
    try:
        return solve_chunk(task)
    finally:
        batch.unsupported = original


def _found(study, task):
    values = {k: np.asarray(v, dtype=float) for k, v in task.values.items()}
    commands = [Command.of(study.scene, **c.kwargs(), static=True) for c in task.layout.commands]
    return batch.cold_starts(study.scene, values, commands)


def test_batched_rows_are_the_per_scene_rows_to_the_bit(task):
    study, t = task
    found = _found(study, t)
    # both paths are exercised in the chunk: most scenes batched, some left to the twin
    assert 0.5 * len(found.solved) < found.solved.sum() < len(found.solved)
    batched, alone = solve_chunk(t), _one_by_one(t)
    assert batched.num_rows == alone.num_rows == 2 * len(t.scenes)
    assert batched.equals(alone)
    # what the rows hold varies: the variables reach them, some states are torn
    c = {n: batched.column(n).to_numpy(zero_copy_only=False) for n in batched.column_names}
    assert c['ok'].sum() >= found.solved.sum() * 2
    physical = np.array([x for x in c['physical'] if x is not None])
    assert physical.any() and not physical.all()
    assert np.ptp(c['capacitance_3'][c['ok']]) > 0.05 * np.nanmean(c['capacitance_3'])


def test_a_batched_state_is_a_verified_minimum_of_its_own_scene(task):
    """Against the independent certificate (a gradient re-evaluated in numpy, dense
    eigenvalues): the batch's strokes are those of a verified minimum of the scene the
    row's values make, solved here from scratch."""
    study, t = task
    found = _found(study, t)
    for j in np.flatnonzero(found.solved)[:4]:
        row = {k: v[j] for k, v in t.values.items()}
        twin = dea_twin.Twin(study.scene.replace(**overrides_of(t.layout.variables, row)))
        state = twin.update(activation=[0, 1, 0, 0.5])
        assert_verified_minimum(twin, state)
        np.testing.assert_array_equal(found.outputs[0].stroke[j], state.stroke)
        np.testing.assert_array_equal(found.outputs[0].G[j], state.G)


@pytest.mark.parametrize('change, keys, why', [
    ({}, ['frame_stiffness'], 'frame_stiffness (not in BATCH_KEYS)'),
    ({'electromechanics': 'maxwell'}, [], 'electromechanics maxwell'),
    ({'membrane_model': 'tension_only'}, [], 'membrane_model tension_only'),
    ({'bias_model': 'bistable'}, [], 'bias_model bistable'),
    ({'fidelity': 'reduced'}, [], 'fidelity reduced'),
    ({'breakdown_field': 1e8}, [], 'breakdown'),
    ({'capacitance_noise': 1e-13}, [], 'hardware'),
])
def test_what_the_batch_declines_is_named(change, keys, why):
    base = dea_twin.load_scene(SCENE, **change)
    assert why in batch.unsupported(base, keys)
    with pytest.raises(ValueError, match='cold_starts'):
        batch.cold_starts(base, {k: np.ones((2, 2)) for k in keys}, [])


def test_the_compiled_laws_take_the_batch(task):
    """'gent' and 'neo_hookean' are in the compiled kernel: batched, and still the
    per-scene rows to the bit."""
    study, t = task
    scene = study.scene.replace(membrane_model='gent', de_locking=40.0, silicone_locking=60.0)
    assert batch.unsupported(scene, list(t.values)) == ''
    params = dict(t.scene_params, membrane_model='gent', de_locking=40.0, silicone_locking=60.0)
    short = dataclasses.replace(t, scene_params=params, scenes=t.scenes[:12],
                                values={k: v[:12] for k, v in t.values.items()})
    assert solve_chunk(short).equals(_one_by_one(short))


def test_a_thousand_scenes_to_the_bit(tmp_path):
    """Rounding differences that 1 scene in 500 meets (E_ref = k L^2 with numpy's x * x
    instead of a float's pow changed 2 rows of these in their last bit): a
    fabrication-tolerance chunk of 1000 N = 3 scenes, batched and one by one."""
    path = tmp_path / 'big.yaml'
    path.write_text(f"""\
scene: {SCENE}
samples: 1000
seed: 1
variables:
  de_stiffness: {{distribution: normal, mean: 19600.0, std: 980.0, per_taxel: true}}
  de_length: {{distribution: normal, mean: 0.01, std: 0.0002, per_taxel: true}}
commands:
  - activation: [0, 1, 0]
outputs: [stroke, G, theta, capacitance, ok, physical, iterations, residual]
""")
    study = load_study(str(path))
    t = plan(study, chunk_size=1000).task(0)
    assert _found(study, t).solved.all()
    assert solve_chunk(t).equals(_one_by_one(t))

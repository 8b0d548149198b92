"""The time response's command line: dea-twin simulate, modes, bode (files, JSON, errors)."""

from __future__ import annotations

import csv
import json
import os

import numpy as np
import pytest

import dea_twin
from dea_twin.cli import main

from helpers import assert_allclose

SCENE = 'config/three_taxel_dynamic.yaml'


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_simulate_writes_csv_and_png_matching_the_api(capsys, tmp_path):
    code, out, _ = run(capsys, 'simulate', SCENE, '--voltage', '0,3000,1000', '--duration',
                       '0.01', '--samples', '11', '--set', 'mass_damping=55.0', '--json',
                       '-o', str(tmp_path))
    assert code == 0
    record = json.loads(out)
    assert record['ok'] and record['level'] == 'inertial'
    assert os.path.getsize(tmp_path / 'simulate.png') > 0
    with open(tmp_path / 'simulate.csv') as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 11 and float(rows[-1]['t']) == pytest.approx(0.01)
    twin = dea_twin.Twin(dea_twin.load_scene(SCENE, mass_damping=55.0))
    traj = twin.simulate(np.linspace(0, 0.01, 11), voltage=[0, 3000, 1000])
    assert_allclose([float(rows[-1][f'stroke{i}']) for i in (1, 2, 3)], traj.stroke[-1],
                    rtol=1e-9, atol=1e-15)
    assert_allclose(record['final_stroke'], traj.stroke[-1], rtol=1e-12, atol=1e-18)
    # issue 18: the energy balance's residual is a column too
    assert_allclose([float(r['energy_residual']) for r in rows], traj.energy_residual,
                    rtol=1e-9, atol=1e-12 * float(np.max(np.abs(traj.work))))


def test_simulate_errors_are_one_line_exit_2(capsys, tmp_path):
    code, _, err = run(capsys, 'simulate', SCENE, '--voltage', '0,3000', '--duration', '0.01',
                       '-o', str(tmp_path))
    assert code == 2 and err.startswith('dea-twin simulate: error:') and err.count('\n') == 1
    code, _, err = run(capsys, 'simulate', SCENE, '--voltage', '0,1,0', '--duration', '-1',
                       '-o', str(tmp_path))
    assert code == 2 and 'duration' in err
    code, _, err = run(capsys, 'simulate', SCENE, '--voltage', '0,1,0', '--duration', '0.01',
                       '--set', 'de_damping=-1', '-o', str(tmp_path))
    assert code == 2 and 'de_damping' in err


def test_modes_table_json_and_figure(capsys, tmp_path):
    code, out, _ = run(capsys, 'modes', 'config/three_taxel.yaml', '--json', '--count', '6',
                       '-o', str(tmp_path))
    assert code == 0
    record = json.loads(out)
    assert_allclose(record['frequencies'], [104.23, 178.33, 212.62, 377.21, 396.11, 400.29],
                    atol=0.006)
    assert os.path.getsize(tmp_path / 'modes.png') > 0
    code, out, _ = run(capsys, 'modes', 'config/three_taxel.yaml', '--count', '3')
    assert code == 0 and '104.233' in out


def test_bode_matches_simulated_sines(capsys, tmp_path):
    code, out, _ = run(capsys, 'bode', SCENE, '--taxel', '1', '--check', '30', '--fmax', '1000',
                       '--json', '-o', str(tmp_path))
    assert code == 0
    record = json.loads(out)
    (check,) = record['checks']
    assert check['magnitude_error'] < 0.02 and abs(check['phase_error_deg']) < 2.0
    assert os.path.getsize(tmp_path / 'bode.png') > 0
    code, _, err = run(capsys, 'bode', SCENE, '--taxel', '7', '-o', str(tmp_path))
    assert code == 2 and 'taxel' in err

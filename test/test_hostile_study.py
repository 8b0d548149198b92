"""Hostile input on studies (issue 18): one line and exit 2, bounded, nothing miscounted.

Each case found a defect before it was fixed (said per test), or stands for a family
that was already right. The API cases run in this process (``--workers 0`` paths,
no cluster); the command-line cases run ``dea-twin`` as a subprocess under a timeout
(a FIFO would block a reader forever; the timeout turns a hang into a failure).
Corrupt and swapped parts are checked against the undisturbed run of the same study,
bit for bit, and against scipy.stats for the draws.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
import warnings

import numpy as np
import pytest

pq = pytest.importorskip('pyarrow.parquet', reason='pyarrow is not installed')

from dea_twin.study import StudyError, load_study, run_study, summarize  # noqa: E402
from dea_twin.study.output import (MANIFEST, decode, part_path, parts,  # noqa: E402
                                   read_results, write_part)
from dea_twin.study.sampling import draw  # noqa: E402
from dea_twin.study.spec import MAX_SCENES, Distribution  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCENE = os.path.join(ROOT, 'config', 'three_taxel.yaml')
CLI = [sys.executable, '-m', 'dea_twin.cli']
TIMEOUT = 120          # s per command line (a numba cache compiled afresh takes ~1-2 min)

# Non-default values: per-taxel k_DE, a scalar k_B, a frame grid, two commands; 8 scenes
# in chunks of 3 (3 parts, the last one short).
STUDY = """\
scene: {scene}
samples: 4
seed: 11
variables:
  de_stiffness: {{distribution: normal, mean: 19600.0, std: 1500.0, per_taxel: true}}
  bias_stiffness: {{distribution: loguniform, low: 2.0e4, high: 3.0e6}}
  frame_stiffness: {{grid: [0.0, 450.0]}}
commands:
  - activation: [0, 0.8, 0]
  - voltage: [3000, 0, 0]
chunk_size: 3
"""


def write(directory, text: str = STUDY, name: str = 'study.yaml') -> str:
    os.makedirs(directory, exist_ok=True)
    path = os.path.join(str(directory), name)
    with open(path, 'w') as f:
        f.write(text.format(scene=SCENE))
    return path


def cli(*args: str, timeout: float = TIMEOUT) -> tuple[int, str, str]:
    """``dea-twin ARGS`` in a subprocess: (exit status, stdout, stderr)."""
    env = {**os.environ, 'PYTHONWARNINGS': 'default'}
    p = subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=timeout,
                       cwd=ROOT, env=env)
    return p.returncode, p.stdout, p.stderr


def one_line(err: str, *named: str) -> None:
    """stderr is one 'dea-twin study: error: ...' line naming every ``named``."""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith('dea-twin study: error: '), err
    for n in named:
        assert n in lines[0], (n, err)


def refused(text: str, tmp_path, *named: str) -> str:
    """load_study of ``text``, or its draws, raise StudyError, one line naming ``named``;
    the message."""
    with pytest.raises(StudyError) as e:
        draw(load_study(write(tmp_path, text, 'bad.yaml')))
    msg = str(e.value)
    assert '\n' not in msg, msg
    for n in named:
        assert n in msg, (n, msg)
    return msg


@pytest.fixture(scope='module')
def reference(tmp_path_factory):
    """The undisturbed in-process run: (study path, results dir, table)."""
    d = tmp_path_factory.mktemp('hostile_study')
    path = write(d)
    out = str(d / 'ref')
    report = run_study(load_study(path), out, workers=0, progress=False)
    assert report.status == 0 and report.chunks == 3 and report.rows_ok == 16
    return path, out, read_results(out)[0]


def copy_of(reference, tmp_path) -> str:
    out = str(tmp_path / 'out')
    shutil.copytree(reference[1], out)
    return out


def resume(path: str, out: str):
    return run_study(load_study(path), out, workers=0, progress=False)


# -- parts verified by content --------------------------------------------------------------
# Before: resume read only each part's footer (schema), so a part with changed data
# was trusted (exit 0, unreadable or wrong results, never recomputed) and a copy of
# another part was accepted (its scenes counted twice, the chunk's own missing).

def test_a_part_with_changed_values_and_an_intact_footer_is_recomputed(reference, tmp_path):
    path, _, ref = reference
    out = copy_of(reference, tmp_path)
    p = part_path(out, 1)
    table = pq.read_table(p)
    stroke = table.column('stroke_2').to_numpy().copy()
    stroke[0] += 1e-3                               # a plausible, wrong value
    forged = table.set_column(table.column_names.index('stroke_2'), 'stroke_2', [stroke])
    pq.write_table(forged.replace_schema_metadata(table.schema.metadata), p)  # same footer
    with pytest.raises(StudyError, match='part-00001.parquet.*does not match its digest'):
        summarize(out, plots=False)
    report = resume(path, out)
    assert report.computed == (1,) and report.skipped == (0, 2)
    assert 'digest' in report.recomputed[1]
    assert read_results(out)[0].equals(ref)


def test_a_part_with_flipped_bytes_is_recomputed(reference, tmp_path):
    path, _, ref = reference
    out = copy_of(reference, tmp_path)
    p = part_path(out, 2)
    data = bytearray(open(p, 'rb').read())
    footer = int.from_bytes(data[-8:-4], 'little') + 8       # the footer stays intact
    for i in range(4, len(data) - footer, 97):
        data[i] ^= 0xA5
    with open(p, 'wb') as f:
        f.write(data)
    pq.read_schema(p)                               # what the old resume looked at: fine
    with pytest.raises(StudyError, match='part-00002.parquet'):
        read_results(out)
    report = resume(path, out)
    assert report.computed == (2,) and set(report.recomputed) == {2}
    assert read_results(out)[0].equals(ref)


def test_a_copy_of_another_part_is_recomputed_and_never_counted_twice(reference, tmp_path):
    path, _, ref = reference
    out = copy_of(reference, tmp_path)
    shutil.copyfile(part_path(out, 0), part_path(out, 1))
    with pytest.raises(StudyError, match='holds chunk .0. of .3., not 1'):
        summarize(out, plots=False)
    report = resume(path, out)
    assert report.computed == (1,) and 'copy' in report.recomputed[1]
    assert read_results(out)[0].equals(ref)
    # A copy relabelled as chunk 1 with a digest of its own (a careful forger): the plan
    # says chunk 1 holds other scenes, and the summary sees scenes twice.
    table = pq.read_table(part_path(out, 0))
    meta = decode(table.schema.metadata)
    write_part(out, 1, table.replace_schema_metadata(None),
               {k: v for k, v in meta.items() if k not in ('chunk', 'data_sha256')})
    with pytest.raises(StudyError, match='in more than one part'):
        summarize(out, plots=False)
    report = resume(path, out)
    assert report.computed == (1,) and 'other scenes' in report.recomputed[1]
    assert read_results(out)[0].equals(ref)


def test_cli_resume_says_what_it_computed_again(reference, tmp_path):
    path, _, ref = reference
    out = copy_of(reference, tmp_path)
    shutil.copyfile(part_path(out, 2), part_path(out, 0))
    code, stdout, err = cli('study', path, '-o', out, '--workers', '0', '--no-progress')
    assert code == 0, err
    assert '1 computed, 2 already written' in stdout
    assert 'computed again 1 part(s) that failed their check: chunk 0' in err
    assert read_results(out)[0].equals(ref)


def test_parts_do_not_carry_the_study_text(tmp_path):
    """Before: every part carried the whole study file (a 1 MB study with chunk_size 1:
    226 MB of parts for 100 rows). Now study.json keeps it once."""
    padding = '# ' + 'x' * 400 + '\n'
    text = STUDY.replace('chunk_size: 3', 'chunk_size: 1') + padding * 500   # ~200 kB
    path = write(tmp_path, text)
    out = str(tmp_path / 'out')
    run_study(load_study(path), out, workers=0, progress=False)
    sizes = [os.path.getsize(p) for p in parts(out).values()]
    assert len(sizes) == 8 and max(sizes) < 40_000, sizes
    with open(os.path.join(out, MANIFEST)) as f:
        assert json.load(f)['study'] == text.format(scene=SCENE)


# -- the study file ---------------------------------------------------------------------------

@pytest.mark.parametrize('name', ['[normal]', '{{mean: 1}}', '3', 'null'])
def test_a_distribution_that_is_not_a_word(tmp_path, name):
    """Before: [normal] and {...} raised TypeError (unhashable)."""
    refused(STUDY.replace('distribution: normal', f'distribution: {name}'), tmp_path,
            "'de_stiffness'", 'unknown distribution')


def test_draws_equal_scipy_stats_bit_for_bit():
    """The inverse CDFs without scipy.stats (0.8 s of import) give scipy.stats' bits."""
    u = np.random.default_rng(5).random((20000, 3))
    u[0] = [np.finfo(float).tiny, np.nextafter(1.0, 0.0), 0.5]
    for d in (Distribution('normal', {'mean': -2.5e-3, 'std': 3.1e-4}),
              Distribution('uniform', {'low': -7.0, 'high': 11.5}),
              Distribution('loguniform', {'low': 3e-9, 'high': 0.7}),
              Distribution('lognormal', {'median': 2.2e5, 'sigma': 1.7})):
        np.testing.assert_array_equal(d.ppf(u), d.frozen().ppf(u), err_msg=str(d))


def test_a_huge_grid_is_refused_or_checked_in_bounded_time(tmp_path):
    """Before: linspace [.., .., 1e7] was checked point by point (> 90 s)."""
    base = STUDY.replace('samples: 4', 'samples: 1').replace(
        'frame_stiffness: {{grid: [0.0, 450.0]}}', 'frame_stiffness: {{linspace: [{}]}}')
    t0 = time.perf_counter()
    refused(base.replace('{}', '0.0, 450.0, 10000000'), tmp_path, "'frame_stiffness'",
            str(MAX_SCENES))
    study = load_study(write(tmp_path, base.replace('{}', '0.0, 450.0, 300000'), 'ok.yaml'))
    assert study.scenes == 300000
    msg = refused(base.replace('{}', '450.0, -1.0e-3, 300000'), tmp_path, 'grid value -0.001')
    assert 'must be >= 0' in msg                      # the scene's own rule text
    assert time.perf_counter() - t0 < 30
    # a whole-number key: a grid point between two whole numbers is refused
    count = STUDY.replace('frame_stiffness: {{grid: [0.0, 450.0]}}',
                          'max_iterations: {{linspace: [{}]}}')
    assert load_study(write(tmp_path, count.replace('{}', '40, 60, 3'), 'c.yaml')).scenes == 12
    refused(count.replace('{}', '40, 60, 4'), tmp_path, "'max_iterations'", '46.6')


@pytest.mark.parametrize('what,change,named', [
    ('samples beyond the cap', ('samples: 4', 'samples: 1000000000000'), "'samples'"),
    ('grids that multiply beyond the cap',
     ('frame_stiffness: {{grid: [0.0, 450.0]}}',
      'frame_stiffness: {{linspace: [0, 450, 3000]}}\n  gravity: {{linspace: [0, 9, 3000]}}'),
     '3000 x 3000'),
    ('empty grid', ('[0.0, 450.0]', '[]'), "'frame_stiffness'"),
    ('NaN bound', ('low: 2.0e4', 'low: .nan'), 'low'),
    ('inf bound', ('high: 3.0e6', 'high: .inf'), 'high'),
    ('NaN grid point', ('[0.0, 450.0]', '[0.0, .nan]'), "'frame_stiffness'"),
    ('NaN linspace', ('{{grid: [0.0, 450.0]}}', '{{linspace: [.nan, 1.0, 3]}}'), 'start'),
    ('linspace num 0', ('{{grid: [0.0, 450.0]}}', '{{linspace: [0.0, 1.0, 0]}}'), 'num'),
    ('a word on a number key', ('[0.0, 450.0]', '[0.0, soft]'), "'frame_stiffness'"),
    ('a list as a scalar grid point', ('[0.0, 450.0]', '[[0.0, 1.0]]'), "'frame_stiffness'"),
    ('overflowing lognormal', ('distribution: loguniform, low: 2.0e4, high: 3.0e6',
                               'distribution: lognormal, median: 1.0e5, sigma: 400.0'),
     "'bias_stiffness'"),
    ('chunk size 0', ('chunk_size: 3', 'chunk_size: 0'), "'chunk_size'"),
    ('a seed of 5000 digits', ('seed: 11', 'seed: ' + '7' * 5000), '5000 digits'),
    # before: float() of an int of 400 digits raised OverflowError (three tracebacks)
    ('an int beyond the floats as a parameter', ('mean: 19600.0', 'mean: ' + '1' * 400),
     '400 digits must be finite'),
    ('an int beyond the floats as a grid point', ('[0.0, 450.0]', '[0.0, ' + '1' * 400 + ']'),
     '400 digits must be finite'),
    ('an int beyond the floats in a command', ('[3000, 0, 0]', '[' + '3' * 400 + ', 0, 0]'),
     'command 1'),
])
def test_malformed_study_files(tmp_path, what, change, named):
    with warnings.catch_warnings():
        warnings.simplefilter('error')              # no RuntimeWarning line before the error
        refused(STUDY.replace(*change), tmp_path, named)


def test_odd_but_valid_seeds_and_chunk_sizes(tmp_path):
    big = load_study(write(tmp_path, STUDY.replace('seed: 11', f'seed: {2 ** 200}'), 'b.yaml'))
    again = load_study(write(tmp_path, STUDY.replace('seed: 11', f'seed: {2 ** 200}'), 'c.yaml'))
    np.testing.assert_array_equal(draw(big).values['de_stiffness'],
                                  draw(again).values['de_stiffness'])
    # a chunk bigger than the study: one part
    path = write(tmp_path, STUDY.replace('chunk_size: 3', f'chunk_size: {10 ** 30}'), 'k.yaml')
    report = run_study(load_study(path), str(tmp_path / 'k'), workers=0, progress=False)
    assert report.chunks == 1 and report.rows_ok == 16
    with pytest.raises(StudyError, match='more than 100000 part files'):
        run_study(load_study(write(tmp_path, STUDY.replace('samples: 4', 'samples: 60000')
                                   .replace('chunk_size: 3', 'chunk_size: 1'), 'm.yaml')),
                  str(tmp_path / 'm'), workers=0, progress=False)
    assert not os.path.exists(tmp_path / 'm')      # refused before anything is written


# -- the summary ------------------------------------------------------------------------------

def test_summary_spec_on_a_text_or_boolean_column(reference, tmp_path):
    """Before: a spec on 'message' (text) raised ValueError, on 'physical' (nulls) TypeError."""
    _, out, ref = reference
    with pytest.raises(StudyError, match="column 'message' holds string values, not numbers"):
        summarize(out, ['message>=1'], plots=False)
    # a refused command (3000 V above a max_voltage of 2000 V): 'physical' null there
    path = write(tmp_path, 'scene: {scene}\nvariables:\n  max_voltage: {{grid: [2000.0, 5000.0]}}\n'
                 'commands:\n  - voltage: [3000, 0, 0]\n', 'v.yaml')
    out = str(tmp_path / 'v')
    run_study(load_study(path), out, workers=0, progress=False)
    physical = read_results(out)[0].column('physical').to_pylist()
    assert physical == [None, True]
    s = summarize(out, ['physical>=1', 'ok>0.5'], plots=False)
    assert (s.yields[0].scenes, s.yields[0].ok, s.yields[0].passed) == (2, 1, 1)


def test_summary_of_a_part_whose_metadata_is_not_json(reference, tmp_path):
    """Before: a part whose 'commands' metadata was not JSON raised JSONDecodeError. The
    labels now come from study.json; a part's tampered metadata fails its digest."""
    _, ref_out, _ = reference
    out = copy_of(reference, tmp_path)
    p = part_path(out, 0)
    table = pq.read_table(p)
    meta = dict(table.schema.metadata)
    meta[b'dea_twin.commands'] = b'{not json'
    meta[b'dea_twin.versions'] = b'[[['
    pq.write_table(table.replace_schema_metadata(meta), p)
    with pytest.raises(StudyError, match='part-00000.parquet.*digest'):
        summarize(out, plots=False)
    with open(os.path.join(out, MANIFEST), 'w') as f:
        f.write('{"commands": [1, 2')
    with pytest.raises(StudyError, match='study.json.*not a study manifest'):
        summarize(out, plots=False)
    labels = summarize(ref_out, plots=False).yields[0].label
    assert labels == '0: activation [0, 0.8, 0]'


# -- FIFOs and other non-regular files (subprocesses: a hang is a timeout) ----------------------

@pytest.mark.skipif(not hasattr(os, 'mkfifo'), reason='no FIFOs here')
def test_a_fifo_in_place_of_the_manifest_or_a_part_never_blocks(reference, tmp_path):
    path, ref_out, _ = reference
    out = str(tmp_path / 'fifo')
    os.makedirs(out)
    os.mkfifo(os.path.join(out, MANIFEST))
    code, _, err = cli('study', path, '-o', out, '--workers', '0', '--no-progress', timeout=60)
    assert code == 2
    one_line(err, 'study.json', 'FIFO')
    out2 = copy_of(reference, tmp_path)
    os.remove(part_path(out2, 1))
    os.mkfifo(part_path(out2, 1))
    code, _, err = cli('study', '--summary', out2, '--no-plots', timeout=60)
    assert code == 2
    one_line(err, 'part-00001.parquet', 'FIFO')
    code, _, err = cli('study', path, '-o', out2, '--workers', '0', '--no-progress', timeout=60)
    assert code == 2
    one_line(err, 'part-00001.parquet', 'FIFO')
    assert os.path.exists(part_path(out2, 1))        # not ours: never replaced


def test_other_things_in_a_results_directory(reference, tmp_path):
    path, _, ref = reference
    out = copy_of(reference, tmp_path)
    os.remove(part_path(out, 2))
    os.mkdir(part_path(out, 2))                      # a directory named like a part
    with pytest.raises(StudyError, match='is a directory, not a regular file'):
        resume(path, out)
    os.rmdir(part_path(out, 2))
    # a name PART never writes: not chunk 2's part, which is computed
    shutil.copyfile(part_path(out, 0), os.path.join(out, 'part-000002.parquet'))
    report = resume(path, out)
    assert report.computed == (2,)
    assert read_results(out)[0].equals(ref)
    with open(os.path.join(out, MANIFEST), 'w') as f:
        f.write('[1, 2, 3]')
    with pytest.raises(StudyError, match='not a JSON object'):
        resume(path, out)
    with open(os.path.join(out, MANIFEST), 'wb') as f:
        f.truncate(17 << 20)                         # bigger than any manifest
    with pytest.raises(StudyError, match='not a study manifest: .* bytes'):
        resume(path, out)


def test_cli_distribution_list_and_text_spec_are_one_line(reference, tmp_path):
    path = write(tmp_path, STUDY.replace('distribution: normal', 'distribution: [normal]'))
    code, _, err = cli('study', path, '-o', str(tmp_path / 'o'), '--workers', '0')
    assert code == 2
    one_line(err, "'de_stiffness'")
    code, _, err = cli('study', '--summary', reference[1], '--spec', 'message<1', '--no-plots')
    assert code == 2
    one_line(err, "'message'")


@pytest.mark.skipif(os.geteuid() == 0, reason='root writes into a read-only directory')
def test_a_read_only_output_directory(reference, tmp_path):
    out = tmp_path / 'ro'
    out.mkdir()
    out.chmod(0o500)
    try:
        with pytest.raises(StudyError, match='cannot write'):
            run_study(load_study(reference[0]), str(out), workers=0, progress=False)
    finally:
        out.chmod(0o700)

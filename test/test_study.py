"""dea-twin study: sampling, a small study on a 2-worker LocalCluster against serial solves,
resume, a killed worker, malformed study files, the Parquet metadata and the summary.

One LocalCluster (2 processes, 1 thread each, on 127.0.0.1) serves the module; the
killed-worker test comes last, since it costs the cluster a worker restart.
"""

from __future__ import annotations

import json
import os
import shutil
import signal

import numpy as np
import pytest

pytest.importorskip('distributed', reason='dask[distributed] is not installed')
pq = pytest.importorskip('pyarrow.parquet', reason='pyarrow is not installed')

import dea_twin  # noqa: E402
from dea_twin.cli import main as cli_main  # noqa: E402
from dea_twin.study import StudyError, load_study, plan, run_study, summarize  # noqa: E402
from dea_twin.study.output import part_path, parts, read_results  # noqa: E402
from dea_twin.study.runner import local_cluster  # noqa: E402
from dea_twin.study.sampling import draw  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCENE = os.path.join(ROOT, 'config', 'three_taxel.yaml')

# Non-default values everywhere: per-taxel k_DE, a scalar k_B over three decades, a
# frame-stiffness grid, an activation and a voltage command.
STUDY = """\
scene: {scene}
samples: 5
seed: 7
variables:
  de_stiffness: {{distribution: normal, mean: 19600.0, std: 1960.0, per_taxel: true}}
  bias_stiffness: {{distribution: loguniform, low: 1.0e4, high: 1.0e6}}
  frame_stiffness: {{grid: [0.0, 300.0]}}
commands:
  - activation: [0, 1, 0]
  - voltage: [0, 0, 4000]
outputs: [stroke, G, theta, capacitance, ok, physical, iterations, residual]
chunk_size: 3
"""


def write_study(directory, text: str = STUDY, name: str = 'study.yaml') -> str:
    os.makedirs(directory, exist_ok=True)
    path = os.path.join(directory, name)
    with open(path, 'w') as f:
        f.write(text.format(scene=os.path.relpath(SCENE, directory)))
    return path


def columns(table) -> dict[str, np.ndarray]:
    return {n: table.column(n).to_numpy(zero_copy_only=False) for n in table.column_names}


@pytest.fixture(scope='module')
def client():
    from distributed import Client
    cluster = local_cluster(2)
    c = Client(cluster)
    yield c
    c.close()
    cluster.close()


@pytest.fixture(scope='module')
def reference(tmp_path_factory, client):
    """The undisturbed run of STUDY on the cluster: (study path, results dir, table)."""
    d = tmp_path_factory.mktemp('study')
    path = write_study(str(d))
    out = str(d / 'out')
    report = run_study(load_study(path), out, client=client, progress=False)
    assert report.status == 0 and report.computed == tuple(range(report.chunks))
    table, _ = read_results(out)
    return path, out, table


# -- the cluster ------------------------------------------------------------------------

def test_cluster_listens_on_loopback_only(client):
    """Scheduler (this process), nannies and workers: every listening socket on 127.0.0.1."""
    psutil = pytest.importorskip('psutil')
    pids = {os.getpid(), *client.run(os.getpid).values()}
    pids |= {psutil.Process(p).ppid() for p in pids if p != os.getpid()}   # the nannies
    listening = [(p, c.laddr) for p in pids for c in psutil.Process(p).net_connections('inet')
                 if c.status == psutil.CONN_LISTEN]
    assert len(listening) >= 4, listening          # scheduler + HTTP, 2 nannies, 2 workers
    assert all(addr.ip == '127.0.0.1' for _, addr in listening), listening
    assert len(client.scheduler_info()['workers']) == 2
    assert all(w['nthreads'] == 1 for w in client.scheduler_info()['workers'].values())


# -- sampling -------------------------------------------------------------------------------

def test_sampling_is_seeded_and_grids_multiply_the_draws(tmp_path):
    from scipy import stats
    study = load_study(write_study(str(tmp_path)))
    s = draw(study)
    assert study.scenes == s.scenes == 10
    k_de, k_b, k_f = s.values['de_stiffness'], s.values['bias_stiffness'], s.values['frame_stiffness']
    assert k_de.shape == (10, 3) and k_b.shape == (10,)
    # grids multiply: each grid value once per draw, the same draws at each grid point
    np.testing.assert_array_equal(k_f, [0.0] * 5 + [300.0] * 5)
    np.testing.assert_array_equal(k_de[:5], k_de[5:])
    assert np.all((k_b >= 1e4) & (k_b <= 1e6))
    assert len(np.unique(k_de)) == 15              # per taxel: every value drawn on its own
    np.testing.assert_array_equal(draw(load_study(write_study(str(tmp_path)))).values['de_stiffness'],
                                  k_de)
    other = write_study(str(tmp_path), STUDY.replace('seed: 7', 'seed: 8'), 'other.yaml')
    assert not np.array_equal(draw(load_study(other)).values['de_stiffness'], k_de)
    # many draws follow the distribution (KS test against scipy's own CDF); a Latin
    # hypercube puts exactly one draw in each of the `samples` equal-probability strata.
    big = STUDY.replace('samples: 5', 'samples: 4000')
    mc = draw(load_study(write_study(str(tmp_path), big, 'mc.yaml')))
    assert stats.kstest(mc.values['de_stiffness'][:4000, 1], stats.norm(19600, 1960).cdf).pvalue > 1e-3
    assert stats.kstest(mc.values['bias_stiffness'][:4000],
                        stats.loguniform(1e4, 1e6).cdf).pvalue > 1e-3
    lhs_text = STUDY.replace('samples: 5', 'samples: 50').replace('seed: 7', 'method: latin_hypercube\nseed: 7')
    lhs = draw(load_study(write_study(str(tmp_path), lhs_text, 'lhs.yaml')))
    u = stats.norm(19600, 1960).cdf(lhs.values['de_stiffness'][:50])
    for i in range(3):
        assert sorted(np.floor(u[:, i] * 50).astype(int)) == list(range(50))
    # chunks: every scene exactly once, each chunk at most chunk_size
    p = plan(study)
    assert sorted(np.concatenate(p.chunks).tolist()) == list(range(10))
    assert max(len(c) for c in p.chunks) == 3 == p.chunk_size


# -- the study against serial solves ------------------------------------------------------

def test_distributed_study_equals_serial_solves(reference):
    """Every row of the 2-worker run against an independent serial loop: a cold-started
    Twin per scene, the commands in order, the scene built from the row's own columns."""
    path, out, table = reference
    c = columns(table)
    assert table.num_rows == 10 * 2
    np.testing.assert_array_equal(c['scene'], np.repeat(np.arange(10), 2))
    np.testing.assert_array_equal(c['command'], np.tile([0, 1], 10))
    assert c['ok'].all()
    worst = 0.0
    for r in range(0, table.num_rows, 2):
        overrides = {'de_stiffness': [float(c[f'de_stiffness_{i}'][r]) for i in (1, 2, 3)],
                     'bias_stiffness': float(c['bias_stiffness'][r]),
                     'frame_stiffness': float(c['frame_stiffness'][r])}
        twin = dea_twin.Twin(dea_twin.load_scene(SCENE, **overrides))
        for k, cmd in enumerate(({'activation': [0, 1, 0]}, {'voltage': [0, 0, 4000]})):
            s = twin.update(**cmd)
            assert s.ok
            row = r + k
            for i in range(3):
                worst = max(worst, abs(c[f'stroke_{i + 1}'][row] - s.stroke[i]),
                            abs(c[f'G_x_{i + 1}'][row] - s.G[i, 0]),
                            abs(c[f'G_y_{i + 1}'][row] - s.G[i, 1]))
                assert abs(c[f'theta_{i + 1}'][row] - s.theta[i]) <= 1e-9
                assert abs(c[f'capacitance_{i + 1}'][row] - s.capacitance[i]) <= 1e-9 * s.capacitance[i]
    assert worst <= 1e-12, f'largest difference {worst:.3g} m'
    # the variables matter: the strokes differ between scenes by far more than that
    assert np.ptp(c['stroke_1'][c['command'] == 0]) > 1e-7
    assert c['iterations'].min() >= 1 and np.all(c['residual'] >= 0)


def test_in_process_run_is_identical_to_the_cluster_run(reference, tmp_path):
    """The chunks do not depend on where they run: --workers 0 gives the same bytes."""
    path, _, ref = reference
    out = str(tmp_path / 'serial')
    run_study(load_study(path), out, workers=0, progress=False)
    assert read_results(out)[0].equals(ref)


def test_the_command_line_default_starts_its_own_local_cluster(reference, tmp_path):
    """`dea-twin study` without --scheduler starts (and stops) a LocalCluster of its own."""
    path, _, ref = reference
    out = str(tmp_path / 'own')
    from dea_twin.cli import main
    assert main(['study', path, '-o', out, '--workers', '1']) == 0
    assert read_results(out)[0].equals(ref)


def test_a_small_study_runs_in_this_process_by_default(reference, tmp_path):
    """Default workers: a study estimated below IN_PROCESS_SECONDS starts no cluster (a
    LocalCluster costs ~3 s to start and stop, more than the study); the same bytes."""
    from dea_twin.study.runner import IN_PROCESS_SECONDS, serial_seconds
    path, _, ref = reference
    study = load_study(path)
    assert serial_seconds(study.scenes, study.n) <= IN_PROCESS_SECONDS
    assert serial_seconds(100_000, 3) > IN_PROCESS_SECONDS
    report = run_study(study, str(tmp_path / 'default'), progress=False)
    assert report.workers is None and report.computed == (0, 1, 2, 3)
    assert read_results(str(tmp_path / 'default'))[0].equals(ref)


def test_cold_starts_give_the_same_states(reference, tmp_path):
    """warm_start: true (each scene followed from its neighbour, in this process) against
    the cold starts of the default run."""
    path, _, ref = reference
    with open(path) as f:
        text = f.read()
    cold = os.path.join(os.path.dirname(path), 'warm.yaml')
    with open(cold, 'w') as f:
        f.write(text + 'warm_start: true\n')
    out = str(tmp_path / 'cold')
    run_study(load_study(cold), out, workers=0, progress=False)
    a, b = columns(read_results(out)[0]), columns(ref)
    assert a['ok'].all()
    for name in a:
        if name.startswith(('stroke_', 'G_')):
            np.testing.assert_allclose(a[name], b[name], rtol=0, atol=1e-12, err_msg=name)


def test_a_refused_command_is_a_flagged_row(tmp_path):
    """A voltage above one grid point's max_voltage: that row is ok False with its reason,
    the study goes on; a word-valued grid (membrane_model) and a junction key per taxel."""
    text = (STUDY.split('variables:')[0].replace('samples: 5', 'samples: 2')
            + 'variables:\n'
            '  frame_stiffness: {{distribution: uniform, low: 10.0, high: 20.0, per_taxel: true}}\n'
            '  max_voltage: {{grid: [3000.0, 5000.0]}}\n'
            '  membrane_model: {{grid: [linear, tension_only]}}\n'
            'commands:\n  - voltage: [0, 4000, 0]\n  - activation: [0, 1, 0]\n')
    out = str(tmp_path / 'out')
    report = run_study(load_study(write_study(str(tmp_path), text)), out, workers=0, progress=False)
    c = columns(read_results(out)[0])
    assert report.rows == 16 and {'frame_stiffness_1', 'frame_stiffness_2'} <= set(c)
    assert sorted(set(c['membrane_model'])) == ['linear', 'tension_only']
    refused = (c['max_voltage'] == 3000.0) & (c['command'] == 0)
    assert not c['ok'][refused].any() and c['ok'][~refused].all()
    assert all(m.startswith('command refused') and 'max_voltage' in m for m in c['message'][refused])
    assert all(m is None for m in c['message'][~refused])
    assert np.isnan(c['stroke_2'][refused]).all()


def test_parquet_metadata(reference):
    path, out, _ = reference
    files = parts(out)
    assert len(files) == 4                         # 10 scenes in chunks of 3
    for index, f in files.items():
        meta = {k.decode(): v.decode() for k, v in pq.read_schema(f).metadata.items()
                if k.startswith(b'dea_twin.')}
        assert 'dea_twin.study' not in meta and 'dea_twin.scene' not in meta   # once, below
        assert meta['dea_twin.seed'] == '7'
        assert meta['dea_twin.chunk'] == str(index)
        assert meta['dea_twin.study_sha256'] == load_study(path).digest
        assert len(meta['dea_twin.data_sha256']) == 64
        versions = json.loads(meta['dea_twin.versions'])
        for pkg in ('dea_twin', 'numpy', 'scipy', 'dask', 'distributed', 'pyarrow', 'python'):
            assert versions[pkg] and versions[pkg] != 'not installed', pkg
    with open(os.path.join(out, 'study.json')) as fh:
        manifest = json.load(fh)
    with open(path) as fh:
        assert manifest['study'] == fh.read()
    assert manifest['scene']['taxels'] == 3
    assert manifest['commands'] == ['activation [0, 1, 0]', 'voltage [0, 0, 4000]']
    assert not [n for n in os.listdir(out) if n.endswith('.tmp')]


# -- resume -------------------------------------------------------------------------------

def test_resume_after_interrupt_and_after_a_lost_part(reference, client, tmp_path):
    path, _, ref = reference
    study = load_study(path)
    out = str(tmp_path / 'out')
    first = run_study(study, out, client=client, progress=False, max_chunks=2)
    assert first.status == 1 and len(first.computed) == 2 and first.skipped == ()
    second = run_study(study, out, client=client, progress=False)
    assert second.status == 0 and second.skipped == first.computed
    assert sorted(second.computed + second.skipped) == [0, 1, 2, 3]
    # lose one part: only that chunk is computed again, the others are not touched
    mtimes = {i: os.stat(p).st_mtime_ns for i, p in parts(out).items()}
    os.remove(part_path(out, 2))
    third = run_study(study, out, client=client, progress=False)
    assert third.computed == (2,) and third.skipped == (0, 1, 3)
    for i, p in parts(out).items():
        if i != 2:
            assert os.stat(p).st_mtime_ns == mtimes[i]
    assert read_results(out)[0].equals(ref)


def test_cli_rerun_of_a_finished_study_computes_nothing(reference, capsys):
    path, out, ref = reference
    assert cli_main(['study', path, '-o', out, '--no-progress']) == 0   # no cluster needed
    assert '0 computed, 4 already written; 20 of 20 rows ok' in capsys.readouterr().out
    assert read_results(out)[0].equals(ref)
    assert cli_main(['study', path, '-o', out, '--workers', '-1']) == 2
    assert cli_main(['study', '--summary', out, '-o', out]) == 2


def test_changed_study_is_refused(reference, tmp_path):
    path, out, _ = reference
    changed = write_study(os.path.dirname(path), STUDY.replace('seed: 7', 'seed: 9'), 'changed.yaml')
    with pytest.raises(StudyError, match='another study'):
        run_study(load_study(changed), out, workers=0, progress=False)
    with pytest.raises(StudyError, match='chunks of 3'):
        run_study(load_study(path), out, workers=0, progress=False, chunk_size=4)


# -- malformed study files ------------------------------------------------------------------

MALFORMED = [
    ('unknown key', STUDY.replace('seed: 7', 'sed: 7'), "'sed'"),
    ('bad distribution', STUDY.replace('distribution: normal', 'distribution: gauss'),
     "'de_stiffness'"),
    ('bad distribution parameter', STUDY.replace('std: 1960.0', 'sd: 1960.0'), "'de_stiffness'"),
    ('empty variable list', STUDY.split('variables:')[0] + 'variables: {{}}\ncommands:\n'
     '  - activation: [0, 1, 0]\n', "'variables'"),
    ('not a scene key', STUDY.replace('bias_stiffness: {', 'bias_stiffnes: {'), "'bias_stiffnes'"),
    ('value outside the rule', STUDY.replace('[0.0, 300.0]', '[0.0, -300.0]'), "'frame_stiffness'"),
    ('draws outside the rule', STUDY.replace('std: 1960.0', 'std: 19600.0'), "'de_stiffness'"),
    ('per_taxel on a scene-wide key', STUDY.replace('high: 1.0e6}', 'high: 1.0e6, per_taxel: true}')
     .replace('bias_stiffness', 'gravity').replace('low: 1.0e4, high: 1.0e6', 'low: 1.0, high: 9.0'),
     "'gravity'"),
    ('command of the wrong length', STUDY.replace('[0, 1, 0]', '[0, 1]'), 'command 0'),
]


@pytest.mark.parametrize('what,text,named', MALFORMED, ids=[m[0] for m in MALFORMED])
def test_malformed_study_file(tmp_path, capsys, what, text, named):
    path = write_study(str(tmp_path), text)
    out = str(tmp_path / 'out')
    assert cli_main(['study', path, '-o', out, '--workers', '0', '--no-progress']) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert err.startswith('dea-twin study: error: ') and named in err, err
    assert not os.path.exists(out)                 # nothing written


# -- summary -----------------------------------------------------------------------------

def test_summary_yield_and_figures(reference, capsys):
    _, out, table = reference
    c = columns(table)
    threshold = float(np.median(c['stroke_1'][c['command'] == 0]))
    s = summarize(out, [f'stroke_1>={threshold!r}'])
    first = s.yields[0]
    sel = c['command'] == 0
    assert first.scenes == 10 and first.passed == int(np.sum(c['stroke_1'][sel] >= threshold))
    assert first.ci[0] <= first.fraction <= first.ci[1]
    for f in s.figures:
        with open(f, 'rb') as fh:
            assert fh.read(8) == b'\x89PNG\r\n\x1a\n'
    assert len(s.figures) == 3
    assert cli_main(['study', '--summary', out, '--spec', 'stroke_*>=-1', '--no-plots']) == 0
    assert '100.00%' in capsys.readouterr().out
    assert cli_main(['study', '--summary', out, '--spec', 'strok_1>=0']) == 2
    assert "'strok_1'" in capsys.readouterr().err


# -- a killed worker (last: the cluster restarts a worker) ---------------------------------

def _kill_when_busy(marker: str, dask_worker=None):
    """Run on one worker: a thread that kills this worker process (SIGKILL) as soon as it
    is executing a task, after leaving a marker file."""
    import threading
    import time

    def watch():
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if dask_worker.state.executing_count:
                with open(marker, 'w') as f:
                    f.write(str(os.getpid()))
                os.kill(os.getpid(), signal.SIGKILL)
            time.sleep(0.0005)

    threading.Thread(target=watch, daemon=True).start()
    return os.getpid()


def test_killed_worker_costs_only_its_chunk(reference, client, tmp_path):
    path, _, ref = reference
    marker = str(tmp_path / 'killed')
    victim = sorted(client.scheduler_info()['workers'])[0]
    pid = client.run(_kill_when_busy, marker, workers=[victim])[victim]
    out = str(tmp_path / 'out')
    report = run_study(load_study(path), out, client=client, progress=False)
    assert os.path.exists(marker), 'the worker was never killed'
    with open(marker) as f:
        assert int(f.read()) == pid
    assert report.status == 0 and len(report.computed) == report.chunks
    table, _ = read_results(out)
    assert table.equals(ref)                       # identical to the undisturbed run
    shutil.rmtree(out)

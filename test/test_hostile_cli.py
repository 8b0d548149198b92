"""Hostile input on the landed commands: one line on stderr, exit 2, no traceback, bounded.

Issue 10's rule, tried as a careful user and an attacker would: every bad file, value,
option, path and environment gives ``dea-twin CMD: error: ...`` on one line and exit
status 2, within a time bound, and changes nothing (an earlier output is never
clobbered, a partial output never looks complete). Most cases run in this process
through :func:`dea_twin.cli.main` under a SIGALRM guard; the ones that need a process of
their own (a memory limit, stdout on a full device, the locale) run as subprocesses.
Each case here found a crash, a hang or a clobbered output before it was fixed, or
stands for a family that was already right.
"""

from __future__ import annotations

import contextlib
import os
import resource
import shutil
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import dea_twin
from dea_twin.cli import main
from dea_twin.model.activation import effective_de_stiffness
from dea_twin.model.errors import CommandError, PullInError, SceneError
from dea_twin.recording import BagWriter, RecordingWriter, message_definition

ROOT = Path(__file__).resolve().parents[1]
SCENE = str(ROOT / 'config' / 'three_taxel.yaml')
LIMIT_S = 10.0          # every refusal, in seconds of wall clock
STRING = 'std_msgs/msg/String'
CDR = b'\x00\x01\x00\x00\x05\x00\x00\x00abcd\x00'     # a std_msgs/String 'abcd'


class _Slow(Exception):
    pass


def _alarm(signum, frame):
    raise _Slow()


def cli(capsys, argv: list[str]) -> tuple[int, str, float]:
    """(exit status, stderr, seconds) of ``dea-twin ARGV`` in this process, at most LIMIT_S."""
    capsys.readouterr()
    old = signal.signal(signal.SIGALRM, _alarm)
    signal.setitimer(signal.ITIMER_REAL, LIMIT_S)
    t0 = time.monotonic()
    try:
        code = main(list(argv))
    except SystemExit as e:           # argparse
        code = e.code
    except _Slow:
        pytest.fail(f'dea-twin {argv[0]} took more than {LIMIT_S} s')
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
    return code, capsys.readouterr().err, time.monotonic() - t0


def assert_one_line(code, err, seconds, words=(), status=2):
    assert code == status, err
    assert 'Traceback' not in err
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith('dea-twin') and ': error: ' in lines[0], lines[0]
    assert len(lines[0]) < 1500, len(lines[0])
    for w in words:
        assert w in lines[0], lines[0]
    assert seconds < LIMIT_S


# ------------------------------------------------------------------------ fixtures
def _write_bag(writer, n=60):
    c = writer.add_channel('/dea_twin/note', STRING, message_definition(STRING), [])
    for i in range(n):
        writer.write(c, CDR, 1_700_000_000_000_000_000 + i * 1_000_000)


@pytest.fixture(scope='module')
def fx(tmp_path_factory) -> Path:
    """Good and hostile recordings, study results and files, built once."""
    d = tmp_path_factory.mktemp('hostile')
    with BagWriter(d / 'good', chunk_bytes=500) as w:
        _write_bag(w)
    with RecordingWriter(d / 'good.mcap', chunk_bytes=500) as w:
        _write_bag(w)
    raw = (d / 'good.mcap').read_bytes()
    (d / 'empty.mcap').write_bytes(b'')
    (d / 'random.mcap').write_bytes(np.random.default_rng(1).bytes(20000))
    (d / 'huge_header.mcap').write_bytes(raw[:8] + b'\x01' + struct.pack('<Q', 2**63 - 1))
    os.mkfifo(d / 'fifo.mcap')
    os.symlink('loop_b', d / 'loop_a')
    os.symlink('loop_a', d / 'loop_b')
    meta = (d / 'good' / 'metadata.yaml').read_text()
    bags = {
        'meta_deep': '[' * 50000 + ']' * 50000,
        'meta_path_int': meta.replace('- good_0.mcap', '- 12'),
        'meta_path_null': meta.replace('- good_0.mcap', '- null'),
        'meta_path_escape': meta.replace('- good_0.mcap', '- ../good.mcap'),
        'meta_path_abs': meta.replace('- good_0.mcap', '- /etc/passwd'),
        'meta_qos_str': meta.replace('offered_qos_profiles: []', "offered_qos_profiles: '{{{{'"),
        'meta_bomb': 'a: &a [x, x, x, x, x, x, x, x, x]\nb: &b [*a, *a, *a, *a, *a, *a, *a]\n'
                     'rosbag2_bagfile_information: *b\n',
    }
    for name, text in bags.items():
        shutil.copytree(d / 'good', d / name)
        (d / name / 'metadata.yaml').write_text(text)
    (d / 'nometa_dir').mkdir()
    (d / 'nometa_dir' / 'x.mcap').mkdir()
    (d / 'nometa_fifo').mkdir()
    os.mkfifo(d / 'nometa_fifo' / 'x.mcap')
    (d / 'afile').write_text('not a folder')
    (d / 'isdir.png').mkdir()
    (d / 'sched').mkdir()
    # a study and its results, then broken copies of them
    study = d / 'small.yaml'
    study.write_text(f'scene: {SCENE}\nsamples: 3\nseed: 2\nmethod: monte_carlo\nvariables:\n'
                     '  de_stiffness: {distribution: normal, mean: 19600.0, std: 500.0}\n'
                     'commands:\n  - activation: [0, 1, 0]\noutputs: [stroke, ok, physical]\n')
    from dea_twin.study import load_study, run_study
    run_study(load_study(str(study)), str(d / 'res'), workers=0, progress=False)
    part = 'part-00000.parquet'
    for name in ('res_corrupt', 'res_trunc', 'res_dirpart', 'res_manifest'):
        shutil.copytree(d / 'res', d / name)
    (d / 'res_corrupt' / part).write_bytes(b'PAR1garbagePAR1')
    p = d / 'res_trunc' / part
    p.write_bytes(p.read_bytes()[:400])
    (d / 'res_dirpart' / part).unlink()
    (d / 'res_dirpart' / part).mkdir()
    (d / 'res_manifest' / 'study.json').write_text('[1, 2]')
    return d


# ------------------------------------------------------------------------ the CLI, in process
BAD = [
    # id, argv (with {fx} for the fixture folder), words in the line
    ('no command', [], ['no command given']),
    ('--version', ['--version'], ["unknown option '--version'"]),
    ('newline argument', ['solve', SCENE, 'a\nb'], ['a\\nb']),
    ('set value not utf-8', ['solve', SCENE, '--set', 'gravity=\udcff'], ['not UTF-8']),
    ('set key not utf-8', ['solve', SCENE, '--set', 'grav\udcffity=1'], ['unknown scene key']),
    ('solve symlink loop', ['solve', '{fx}/loop_a'], ['symbolic links']),
    ('solve fifo', ['solve', '{fx}/fifo.mcap'], ['not a regular file']),
    ('solve voltage nan', ['solve', SCENE, '--voltage', 'nan,0,0'], ['not finite']),
    ('solve voltage 1e999', ['solve', SCENE, '--voltage', '1e999,0,0'], ['not finite']),
    ('solve taxels 1e9', ['solve', SCENE, '--set', 'taxels=1e9'], ["'taxels'"]),
    ('solve set alias', ['solve', SCENE, '--set', 'gravity=&a [*a]'], ['anchors']),
    ('sweep -o is a file', ['sweep', 'bias_stiffness', SCENE, '-o', '{fx}/afile'],
     ['cannot create the folder']),
    ('sweep -o under a file', ['sweep', 'bias_stiffness', SCENE, '-o', '{fx}/afile/x'],
     ['Not a directory']),
    ('trace -o is a file', ['trace', SCENE, 'voltage:2', '0', '1', '-o', '{fx}/afile'],
     ['cannot create the folder']),
    ('trace step 0', ['trace', SCENE, 'voltage:2', '0', '1', '-o', '{fx}/t', '--step', '0'],
     ['--step']),
    ('trace step -1', ['trace', SCENE, 'voltage:2', '0', '1', '-o', '{fx}/t', '--step=-1'],
     ['--step']),
    ('trace step nan', ['trace', SCENE, 'voltage:2', '0', '1', '-o', '{fx}/t', '--step', 'nan'],
     ['--step']),
    ('trace step denormal', ['trace', SCENE, 'voltage:2', '0', '1', '-o', '{fx}/t',
                             '--step', '5e-324'], ['--step']),
    ('trace max-points 0', ['trace', SCENE, 'voltage:2', '0', '1', '-o', '{fx}/t',
                            '--max-points', '0'], ['--max-points']),
    ('trace max-points 1e9', ['trace', SCENE, 'voltage:2', '0', '1', '-o', '{fx}/t',
                              '--max-points', '1000000000'], ['--max-points']),
    ('trace voltage 1e308', ['trace', SCENE, 'voltage:2', '0', '1e308', '-o', '{fx}/t'],
     ['TO 1e+308']),
    ('trace activation nan', ['trace', SCENE, 'voltage:2', '0', '1', '-o', '{fx}/t',
                              '--activation', 'nan,0,0'], ['not finite']),
    ('trace long parameter', ['trace', SCENE, 'x' * 100000, '0', '1', '-o', '{fx}/t'],
     ['characters']),
    ('study workers 1e6', ['study', '{fx}/small.yaml', '-o', '{fx}/s1', '--workers', '1000000'],
     ['--workers']),
    ('study scheduler scheme', ['study', '{fx}/small.yaml', '-o', '{fx}/sched',
                                '--scheduler', 'garbage://'], ['cannot connect']),
    ('study -o under a file', ['study', '{fx}/small.yaml', '-o', '{fx}/afile/x',
                               '--workers', '0'], ['cannot create the output directory']),
    ('study resume bad manifest', ['study', '{fx}/small.yaml', '-o', '{fx}/res_manifest',
                                   '--workers', '0'], ['not a study manifest']),
    ('summary corrupt part', ['study', '--summary', '{fx}/res_corrupt', '--no-plots'],
     ['not a readable part file']),
    ('summary truncated part', ['study', '--summary', '{fx}/res_trunc', '--no-plots'],
     ['not a readable part file']),
    ('summary part is a folder', ['study', '--summary', '{fx}/res_dirpart', '--no-plots'],
     ['part-00000.parquet']),
    ('summary missing', ['study', '--summary', '{fx}/nope'], ['not found']),
    ('record bad topic', ['record', '-o', '{fx}/r', '/bad name'], ['not a ROS topic name']),
    ('record relative topic', ['record', '-o', '{fx}/r', 'foo'], ['absolute']),
    ('record bad node', ['record', '-o', '{fx}/r', '--node', 'a b'], ['--node']),
    ('record chunk-seconds nan', ['record', '-o', '{fx}/r', '--chunk-seconds', 'nan'],
     ['--chunk-seconds']),
    ('record chunk-bytes 0', ['record', '-o', '{fx}/r', '--chunk-bytes', '0'], ['--chunk-bytes']),
    ('record duration 0', ['record', '-o', '{fx}/r', '--duration', '0'], ['--duration']),
    ('record ros-args -p', ['record', '-o', '{fx}/r', '--ros-args', '-p'], ['refused by rcl']),
    ('record -o exists', ['record', '-o', '{fx}/good'], ['exists']),
    ('inspect fifo', ['inspect', '{fx}/fifo.mcap'], ['not a regular file']),
    ('plot fifo', ['plot', '{fx}/fifo.mcap', '-o', '{fx}/p.png'], ['not a regular file']),
    ('recover fifo', ['recover', '{fx}/fifo.mcap', '-o', '{fx}/o_fifo'], ['not a regular file']),
    ('inspect folder of a fifo', ['inspect', '{fx}/nometa_fifo'], ['not a regular file']),
    ('recover folder of a folder', ['recover', '{fx}/nometa_dir', '-o', '{fx}/o_dir'],
     ['Is a directory']),
    ('inspect symlink loop', ['inspect', '{fx}/loop_a'], ['symbolic links']),
    ('inspect empty', ['inspect', '{fx}/empty.mcap'], ['bad magic']),
    ('inspect random', ['inspect', '{fx}/random.mcap'], ['bad magic']),
    ('inspect deep metadata', ['inspect', '{fx}/meta_deep'], ['metadata.yaml']),
    ('plot deep metadata', ['plot', '{fx}/meta_deep', '-o', '{fx}/p.png'], ['metadata.yaml']),
    ('inspect alias metadata', ['inspect', '{fx}/meta_bomb'], ['anchors']),
    ('inspect path int', ['inspect', '{fx}/meta_path_int'], ['relative_file_paths']),
    ('recover path null', ['recover', '{fx}/meta_path_null', '-o', '{fx}/o_null'],
     ['relative_file_paths']),
    ('inspect path escape', ['inspect', '{fx}/meta_path_escape'], ['not a file inside']),
    ('inspect path absolute', ['inspect', '{fx}/meta_path_abs'], ['not a file inside']),
    ('inspect qos string', ['inspect', '{fx}/meta_qos_str'], ['offered_qos_profiles']),
    ('plot -o a folder', ['plot', '{fx}/good', '-o', '{fx}/isdir.png'], ['folder']),
    ('plot -o no parent', ['plot', '{fx}/good', '-o', '{fx}/nope/x.png'], ['does not exist']),
    ('recover to a non-UTF-8 folder', ['recover', '{fx}/good', '-o', '{fx}/\udcffbag'],
     ['not UTF-8']),
    ('recover onto itself', ['recover', '{fx}/good', '-o', '{fx}/good', '--overwrite'],
     ['is the input']),
]


@pytest.mark.parametrize('argv, words', [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_refused_in_one_line(capsys, monkeypatch, fx, argv, words):
    argv = [a.replace('{fx}', str(fx)) for a in argv]
    if argv[:1] == ['record']:      # the DDS guard passes; rcl's checks come after it
        pytest.importorskip('rclpy', reason='rclpy (ros-jazzy-rclpy) is not installed')
        from dea_twin.ros.env import loopback_env
        for k, v in loopback_env(77).items():   # nothing starts: no rclpy.init, no traffic
            monkeypatch.setenv(k, v)
    outputs = [Path(a) for a in argv[argv.index('-o') + 1:][:1]] if '-o' in argv else []
    before = {p: p.exists() for p in outputs}
    code, err, seconds = cli(capsys, argv)
    assert_one_line(code, err, seconds, words)
    for p, existed in before.items():       # nothing created where nothing was
        assert p.exists() == existed, p


def test_huge_header_and_truncations_are_read_in_bounded_time(capsys, fx):
    for name in ('huge_header.mcap',):
        code, err, seconds = cli(capsys, ['inspect', str(fx / name)])
        assert code == 0 and err == '' and seconds < LIMIT_S
        code, err, seconds = cli(capsys, ['recover', str(fx / name), '-o', str(fx / 'o_hh')])
        assert code == 0 and len(err.splitlines()) == 1 and 'cut short' in err


def test_plot_refusal_keeps_the_earlier_figure(capsys, fx):
    keep = fx / 'keep.png'
    keep.write_bytes(b'earlier figure')
    code, err, seconds = cli(capsys, ['plot', str(fx / 'good'), '-o', str(keep)])
    assert_one_line(code, err, seconds, ['holds no activation'])
    assert keep.read_bytes() == b'earlier figure'


def test_recover_overwrite_never_deletes_other_files(capsys, fx):
    other = fx / 'mine'
    other.mkdir(exist_ok=True)
    (other / 'notes.txt').write_text('keep')
    code, err, seconds = cli(capsys, ['recover', str(fx / 'good'), '-o', str(other),
                                      '--overwrite'])
    assert_one_line(code, err, seconds, ['holds more than a bag'])
    assert (other / 'notes.txt').read_text() == 'keep'


def test_sweep_that_cannot_write_keeps_the_earlier_outputs(capsys, fx, tmp_path):
    (tmp_path / 'bias_stiffness.csv').mkdir()          # the CSV cannot be replaced
    (tmp_path / 'bias_stiffness.png').write_bytes(b'earlier figure')
    code, err, seconds = cli(capsys, ['sweep', 'bias_stiffness', SCENE, '-o', str(tmp_path)])
    assert_one_line(code, err, seconds, ['bias_stiffness.csv', 'is a directory'])
    # neither output replaced, no temporary file left behind
    assert sorted(os.listdir(tmp_path)) == ['bias_stiffness.csv', 'bias_stiffness.png']
    assert (tmp_path / 'bias_stiffness.png').read_bytes() == b'earlier figure'


@pytest.fixture
def small_disk(tmp_path):
    """A 64 KiB tmpfs (root only), unmounted afterwards."""
    d = tmp_path / 'disk'
    d.mkdir()
    r = subprocess.run(['mount', '-t', 'tmpfs', '-o', 'size=64k', 'tmpfs', str(d)],
                       capture_output=True)
    if r.returncode != 0:
        pytest.skip('mounting a small tmpfs needs root')
    yield d
    subprocess.run(['umount', '-l', str(d)], check=False)


def test_full_disk_leaves_no_half_recovery_and_no_half_figures(capsys, fx, tmp_path,
                                                               small_disk):
    big = tmp_path / 'big.mcap'
    rng = np.random.default_rng(0)
    with RecordingWriter(big, compression='none', chunk_bytes=4000) as w:
        c = w.add_channel('/dea_twin/note', STRING, message_definition(STRING), [])
        for i in range(300):
            w.write(c, rng.bytes(400), 10**18 + i)
    for out in ('fixed', 'fixed.mcap'):
        code, err, seconds = cli(capsys, ['recover', str(big), '-o', str(small_disk / out),
                                          '--compression', 'none'])
        assert_one_line(code, err, seconds, ['No space left on device', 'nothing kept'])
        assert os.listdir(small_disk) == []
    # the summary's figures: whole or not at all, the results untouched
    shutil.copytree(fx / 'res', small_disk / 'res')
    with contextlib.suppress(OSError), open(small_disk / 'fill', 'wb') as f:
        f.write(b'x' * 65536)
    parts = sorted(os.listdir(small_disk / 'res'))
    code, err, seconds = cli(capsys, ['study', '--summary', str(small_disk / 'res')])
    assert_one_line(code, err, seconds, ['No space left on device'])
    assert sorted(os.listdir(small_disk / 'res')) == parts


def test_summary_of_many_commands_is_bounded(capsys, tmp_path):
    """A figure row and a scatter figure per command: 1000 commands took > 10 min, 3.8 GB."""
    from dea_twin.study import load_study, run_study
    from dea_twin.study.summary import MAX_PANELS
    cmds = ''.join(f'  - activation: [0, {i / 40:.3f}, 0]\n' for i in range(40))
    study = tmp_path / 'many.yaml'
    study.write_text(f'scene: {SCENE}\nsamples: 2\nseed: 3\nmethod: monte_carlo\nvariables:\n'
                     '  de_stiffness: {distribution: normal, mean: 19600.0, std: 500.0}\n'
                     f'commands:\n{cmds}outputs: [stroke, ok]\n')
    run_study(load_study(str(study)), str(tmp_path / 'res'), workers=0, progress=False)
    code, err, seconds = cli(capsys, ['study', '--summary', str(tmp_path / 'res')])
    assert code == 0 and err == '' and seconds < LIMIT_S
    figures = sorted(p for p in os.listdir(tmp_path / 'res') if p.endswith('.png'))
    assert figures == ['summary_hist.png'] + [f'summary_scatter_{c}.png'
                                              for c in range(MAX_PANELS)]


# ------------------------------------------------------------------------ the Python API
@pytest.mark.parametrize('command', [
    {'voltage': ['1', '2', '3']},                      # text was parsed as numbers
    {'activation': [True, False, True]},               # booleans were taken as 1 and 0
    {'activation': np.array([1, 0, 1], dtype=bool)},
    {'voltage': [None, 0, 0]},                         # was reported as 'value nan'
    {'voltage': [[0], [0], [0]]},
    {'voltage': [0.0] * 10**6},
    {'voltage': [1e308, 0, 0]},
])
def test_update_refuses_what_is_not_a_command(command):
    twin = dea_twin.Twin(dea_twin.load_scene())
    before = twin.state
    with pytest.raises(CommandError):
        twin.update(**command)
    assert twin.state is before


def test_numbers_of_every_numeric_kind_are_commands():
    twin = dea_twin.Twin(dea_twin.load_scene())
    a = twin.update(voltage=np.array([200, 0, 0], dtype=np.uint8))
    b = twin.update(voltage=[np.float32(200.0), -0.0, 5e-324])
    assert a.ok and b.ok
    np.testing.assert_allclose(a.stroke, b.stroke, rtol=0, atol=1e-15)


def test_load_scene_refuses_what_is_not_a_path():
    for path in (5, [SCENE]):
        with pytest.raises(SceneError, match='is not a path'):
            dea_twin.load_scene(path)


def test_nan_activation_is_refused_as_pull_in_not_an_index_error():
    scene = dea_twin.load_scene()
    with pytest.raises(PullInError, match='taxel 2'):
        effective_de_stiffness(np.array([0.0, np.nan, 0.0]), scene)


# ------------------------------------------------------------------------ processes
def _limit_memory():
    resource.setrlimit(resource.RLIMIT_AS, (1 << 30, 1 << 30))


def _run(shell: str, env: dict | None = None, limit=None) -> subprocess.CompletedProcess:
    return subprocess.run(['bash', '-c', shell], capture_output=True, text=True, cwd=ROOT,
                          env={**os.environ, **(env or {})}, timeout=60, preexec_fn=limit)


PY = f'{sys.executable} -m dea_twin.cli'


def test_stdout_on_a_full_device_is_one_line():
    r = _run(f'{PY} solve {SCENE} --json >/dev/full')
    assert r.returncode == 2 and 'Traceback' not in r.stderr, r.stderr
    assert r.stderr.splitlines() == ['dea-twin solve: error: No space left on device']


def test_out_of_memory_is_one_line():
    t0 = time.monotonic()
    r = _run(f'{PY} solve {SCENE} --set taxels=100000', limit=_limit_memory)
    assert r.returncode == 2 and 'Traceback' not in r.stderr, r.stderr
    assert r.stderr.splitlines() == ['dea-twin solve: error: out of memory (a smaller scene, '
                                     'or more memory)']
    assert time.monotonic() - t0 < 30


def test_ascii_stdout_and_closed_stdout_still_succeed():
    r = _run(f'{PY} solve {SCENE}', env={'PYTHONIOENCODING': 'ascii', 'LC_ALL': 'C'})
    assert r.returncode == 0 and r.stderr == '', r.stderr
    assert 'stroke [\\xb5m]' in r.stdout
    r = _run(f'{PY} solve {SCENE} >&-')
    assert r.returncode == 0 and r.stderr == '', r.stderr


def test_unreadable_files_without_roots_privileges(tmp_path):
    """Mode 000 files and folders: root reads them anyway, so drop its DAC capabilities."""
    if shutil.which('capsh') is None or os.geteuid() != 0:
        pytest.skip('needs root and capsh (to read as a user would)')
    scene = tmp_path / 'scene.yaml'
    shutil.copy(SCENE, scene)
    bag = tmp_path / 'bag'
    with BagWriter(bag) as w:
        _write_bag(w, 3)
    scene.chmod(0)
    bag.chmod(0)
    try:
        r = _run(f'capsh --drop=cap_dac_override,cap_dac_read_search -- -c '
                 f'"{PY} solve {scene}; {PY} inspect {bag}; {PY} recover {bag} -o {tmp_path}/o"')
    finally:
        bag.chmod(0o755)
    assert 'Traceback' not in r.stderr and r.returncode == 2, r.stderr
    assert r.stderr.splitlines() == [
        f"dea-twin solve: error: scene file '{scene}': Permission denied",
        f"dea-twin inspect: error: cannot read '{bag}': Permission denied",
        f"dea-twin recover: error: cannot read '{bag}': Permission denied"]
    assert not (tmp_path / 'o').exists()

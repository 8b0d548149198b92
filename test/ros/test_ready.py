"""Ready at once: ``dea-twin run`` publishes its first state within READY_S of its start, on a
scene in time (its warm-up loads every compiled path first), also with the package folder
mounted read-only (the cache then comes from the user's folder, seeded from the package's).

Measured from the moment the process is started to the first ``~/strokes`` message a
subscriber receives over loopback DDS: what a user waits for.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time

import pytest
from std_msgs.msg import Float64MultiArray

from dea_twin.model import jitcache
from dea_twin.ros.topics import TOPIC_BY_NAME

from conftest import ROOT

READY_S = 10.0          # issue 17's bound for the first state of `dea-twin run`
SCENE = ROOT / 'config' / 'three_taxel_dynamic.yaml'
PACKAGE = ROOT / 'dea_twin'


def _first_state_after(probe, start: callable) -> tuple[float, subprocess.Popen]:
    got = probe.sub(Float64MultiArray, '/dea_twin/strokes', TOPIC_BY_NAME['~/strokes'].qos)
    t0 = time.monotonic()
    proc = start()
    probe.wait_for(lambda: len(got) > 0, timeout=60.0, what='the first state')
    return time.monotonic() - t0, proc


def _warm() -> None:
    env = {k: v for k, v in os.environ.items() if k != jitcache.ENV}
    out = subprocess.run([sys.executable, '-m', 'dea_twin.cli', 'warmup', '--keep'],
                         capture_output=True, text=True, env=env, cwd=ROOT, timeout=900)
    assert out.returncode == 0, out.stderr[-2000:]


def test_run_publishes_its_first_state_within_the_bound(procs, probe):
    _warm()                                  # what make's set-up step did
    seconds, proc = _first_state_after(
        probe, lambda: procs.start('twin', ['-m', 'dea_twin.cli', 'run', str(SCENE)]))
    assert proc.poll() is None, procs.log(proc)
    assert seconds <= READY_S, f'first state after {seconds:.1f} s:\n{procs.log(proc)}'


@pytest.mark.skipif(shutil.which('unshare') is None, reason='unshare (util-linux) not installed')
def test_run_is_ready_as_fast_with_the_package_folder_read_only(procs, probe, tmp_path):
    if subprocess.run(['unshare', '-m', 'true'], capture_output=True).returncode != 0:
        pytest.skip('no mount namespace here (unshare -m refused)')
    _warm()
    script = (f'mount --bind -o ro {PACKAGE} {PACKAGE} && touch {PACKAGE}/probe 2>/dev/null '
              f'&& exit 9; HOME={tmp_path} XDG_CACHE_HOME= exec {sys.executable} -m dea_twin.cli '
              f'run {SCENE}')
    seconds, proc = _first_state_after(
        probe, lambda: procs.start('twin', ['-c', 'import os, sys; os.execvp("unshare", '
                                            f'["unshare", "-m", "--propagation", "private", '
                                            f'"bash", "-c", {script!r}])']))
    assert proc.poll() is None, procs.log(proc)
    assert seconds <= READY_S, f'first state after {seconds:.1f} s:\n{procs.log(proc)}'
    assert jitcache.has_cache(str(tmp_path / '.cache' / 'dea_twin' / jitcache.folder_name()))

"""1 kHz of commands for 10 s: every command accounted for; latency next to a bare echo node."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

from conftest import SCENE, diag_values
from helpers import assert_allclose

import dea_twin
from dea_twin.ros.topics import COMMAND_QOS, STATE_QOS

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402

RATE_HZ = float(os.environ.get('DEA_TWIN_LOAD_RATE', 1000.0))
SECONDS = float(os.environ.get('DEA_TWIN_LOAD_SECONDS', 10.0))


def command(k: int) -> list[float]:
    if k % 50 == 49:
        return [0.0, 1.5, 0.0]                 # out of range: refused
    return [0.0, (k % 10) / 10, 0.0]


def test_1khz_commands_none_lost_unaccounted(procs, probe):
    procs.twin()
    pub = probe.pub(Float64MultiArray, '/dea_twin/activation', COMMAND_QOS)
    diag = probe.sub(DiagnosticArray, '/diagnostics', STATE_QOS)
    strokes = probe.sub(Float64MultiArray, '/dea_twin/strokes', STATE_QOS)
    probe.wait_for(lambda: pub.get_subscription_count() > 0 and diag and strokes, timeout=20,
                   what='the twin')
    probe.spin_for(0.5)
    n = int(RATE_HZ * SECONDS)
    msgs = [Float64MultiArray(data=command(k)) for k in range(n)]
    period = 1.0 / RATE_HZ
    t0 = time.perf_counter()
    late = 0
    for k, msg in enumerate(msgs):
        target = t0 + k * period
        while True:
            now = time.perf_counter()
            if now >= target:
                break
            if target - now > 0.002:
                time.sleep(0.001)
        late += (now - target) > 0.01
        pub.publish(msg)
    elapsed = time.perf_counter() - t0
    assert elapsed < SECONDS * 1.2, f'publishing {n} commands took {elapsed:.1f} s'

    def settled():
        if not diag:
            return False
        c = diag_values(diag[-1])
        return int(c['commands_received']) >= n
    try:
        probe.wait_for(settled, timeout=15, what=f'{n} commands received')
    finally:
        c = {k: int(v) for k, v in diag_values(diag[-1]).items() if k.startswith('commands')}
        print(f'\n{n} commands sent in {elapsed:.2f} s ({late} late by > 10 ms): {c}')
    assert c['commands_received'] == n, c
    assert c['commands_received'] == (c['commands_solved'] + c['commands_coalesced']
                                      + c['commands_refused']), c
    assert c['commands_refused'] == sum(1 for k in range(n) if k % 50 == 49)
    assert c['commands_solved'] > 0.1 * n
    # the newest command won: the final state is the last good command's
    probe.spin_for(0.3)
    last = next(command(k) for k in reversed(range(n)) if k % 50 != 49)
    twin = dea_twin.Twin(dea_twin.load_scene(SCENE))
    assert_allclose(strokes[-1].data, twin.update(activation=last).stroke, rtol=1e-6, atol=1e-10)


def test_latency_against_a_bare_echo_node(ros_env):
    r = subprocess.run([sys.executable, '-m', 'dea_twin.ros.latency', '--rounds', '150', '--json',
                        '--domain', str(int(ros_env['ROS_DOMAIN_ID']))], env=ros_env,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    twin, echo = json.loads(r.stdout)['results']
    print(f"\nlatency p50/p99 [ms]: dea_twin {twin['p50_ms']:.2f}/{twin['p99_ms']:.2f}, "
          f"echo {echo['p50_ms']:.2f}/{echo['p99_ms']:.2f}")
    assert twin['lost'] == 0 and echo['lost'] == 0
    assert twin['rounds'] == echo['rounds'] == 150
    # loose bounds: a solve is ~1 ms on the nominal scene; 2 cores shared with the test
    assert twin['p50_ms'] < 50 and twin['p99_ms'] < 250
    assert echo['p50_ms'] < 20

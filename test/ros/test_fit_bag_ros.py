"""Issue 23 end to end: a lockstep twin at known parameters, recorded by `dea-twin record`
over real DDS, driven by a controller that answers each state with the next command;
`dea-twin fit` on the bag folder gives the parameters back.

Oracle: the values the recorded twin was started with (its scene file), which the fit
does not see: it starts from the nominal scene."""

from __future__ import annotations

import json

import numpy as np
import yaml
from conftest import ROOT

from dea_twin.ros.topics import COMMAND_QOS

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402

DYNAMIC = ROOT / 'config' / 'three_taxel_dynamic.yaml'
EVERY = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5000,
                   reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
TRUE_DAMPING = 0.27                 # de_damping of the recorded twin (nominal 0.16)
COMMANDS = [[0.0, 0.0, 0.0]] * 2 + [[3800.0, 0.0, 1200.0]] * 80 + [[0.0, 2600.0, 0.0]] * 40


def _scene(tmp_path, name, **overrides):
    params = yaml.safe_load(DYNAMIC.read_text())['dea_twin']['ros__parameters']
    params.update(lockstep=True, publish_clock=True, dynamics_rtol=1e-7, **overrides)
    path = tmp_path / f'{name}.yaml'
    path.write_text(yaml.safe_dump({'dea_twin': {'ros__parameters': params}}))
    return path


def test_a_recorded_lockstep_twin_is_fitted_back(procs, probe, tmp_path):
    truth = _scene(tmp_path, 'truth', de_damping=TRUE_DAMPING)
    start = _scene(tmp_path, 'start')
    procs.start('twin', ['-m', 'dea_twin.cli', 'run', str(truth)])
    bag = tmp_path / 'bag'
    rec = procs.start('rec', ['-m', 'dea_twin.cli', 'record', '-o', str(bag)])
    voltage = probe.pub(Float64MultiArray, '/dea_twin/voltage', COMMAND_QOS)
    strokes = probe.sub(JointState, '/dea_twin/strokes_stamped', EVERY)
    # the twin and the recorder both on the command topic, the recorder on the outputs
    probe.wait_for(lambda: voltage.get_subscription_count() >= 2, timeout=180,
                   what='the lockstep twin and the recorder')
    probe.spin_for(2.0)
    first = len(strokes)
    for k, command in enumerate(COMMANDS):
        voltage.publish(Float64MultiArray(data=command))
        probe.wait_for(lambda: len(strokes) > first + k, timeout=10,
                       what=f'the state of command {k + 1}')
    probe.spin_for(1.0)
    assert procs.stop(rec) == 0, procs.log(rec)
    from dea_twin.cli import main
    report = tmp_path / 'report.json'
    code = main(['fit', str(start), str(bag), '--free', 'de_damping', '--sigma', 'stroke=1e-9',
                 '-o', str(tmp_path / 'fitted.yaml'), '--report', str(report)])
    assert code == 0
    r = json.loads(report.read_text())
    assert r['identifiable'], r['warnings']
    est, se = r['estimates']['de_damping'], r['std_errors']['de_damping']
    assert abs(est - TRUE_DAMPING) <= max(3 * se, 1e-4 * TRUE_DAMPING), (est, se)
    # and not by luck: the nominal value is far outside that
    assert abs(0.16 - TRUE_DAMPING) > 100 * max(3 * se, 1e-4 * TRUE_DAMPING)
    assert np.isfinite(r['chi2_reduced'])

"""The DDS environment guard: no ROS process starts off loopback or without a domain of its own."""

from __future__ import annotations

import os
import subprocess
import sys

from conftest import ROOT, SCENE

from dea_twin.ros.env import DdsEnvironmentError, ensure_loopback, loopback_env, profile_path


def _run(env, *args):
    return subprocess.run([sys.executable, '-m', 'dea_twin.cli', *args], env=env, cwd=ROOT,
                          capture_output=True, text=True, timeout=60)


def _base():
    env = {k: v for k, v in os.environ.items()
           if k not in ('ROS_DOMAIN_ID', 'FASTRTPS_DEFAULT_PROFILES_FILE',
                        'ROS_AUTOMATIC_DISCOVERY_RANGE')}
    return env


def test_run_and_record_refuse_without_a_domain(tmp_path):
    r = _run(_base(), 'run', str(SCENE))
    assert r.returncode == 2 and 'ROS_DOMAIN_ID is not set' in r.stderr
    r = _run(_base(), 'record', '-o', str(tmp_path / 'x.mcap'))
    assert r.returncode == 2 and 'ROS_DOMAIN_ID is not set' in r.stderr
    assert not (tmp_path / 'x.mcap').exists()


def test_run_refuses_other_discovery_ranges_and_missing_profiles():
    env = dict(_base(), ROS_DOMAIN_ID='77', ROS_AUTOMATIC_DISCOVERY_RANGE='SUBNET')
    r = _run(env, 'run', str(SCENE))
    assert r.returncode == 2 and "'SUBNET'" in r.stderr
    env = dict(_base(), ROS_DOMAIN_ID='77', FASTRTPS_DEFAULT_PROFILES_FILE='/nonexistent.xml')
    r = _run(env, 'run', str(SCENE))
    assert r.returncode == 2 and '/nonexistent.xml' in r.stderr


def test_bad_scene_is_a_one_line_error_before_ros_starts(tmp_path):
    bad = tmp_path / 'bad.yaml'
    bad.write_text('dea_twin:\n  ros__parameters:\n    bias_stifness: 1.0\n')
    r = _run(dict(_base(), ROS_DOMAIN_ID='77'), 'run', str(bad))
    assert r.returncode == 2 and "did you mean 'bias_stiffness'" in r.stderr


def test_loopback_env_pins_the_profile(monkeypatch):
    env = loopback_env(61, base={'FASTRTPS_DEFAULT_PROFILES_FILE': '/elsewhere.xml'})
    assert env['FASTRTPS_DEFAULT_PROFILES_FILE'] == str(profile_path())
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST' and env['ROS_DOMAIN_ID'] == '61'
    text = profile_path().read_text()
    assert '<useBuiltinTransports>false</useBuiltinTransports>' in text
    assert text.count('<address>127.0.0.1</address>') >= 3
    monkeypatch.delenv('ROS_DOMAIN_ID', raising=False)
    try:
        ensure_loopback()
    except DdsEnvironmentError as e:
        assert 'ROS_DOMAIN_ID' in str(e)
    else:
        raise AssertionError('ensure_loopback() accepted a missing ROS_DOMAIN_ID')

"""Fixtures for the ROS tests: real processes over loopback Fast DDS, a domain of this run's own.

The domain is 60 + (pid % 40) unless DEA_TWIN_TEST_DOMAIN is set; this process
gets the loopback environment (dea_twin.ros.env.loopback_env) before rclpy.init,
and every child process is started with the same environment.
"""

from __future__ import annotations

import os
import pathlib
import signal
import subprocess
import sys
import time
from typing import Callable

import pytest

rclpy = pytest.importorskip('rclpy', reason='rclpy (ros-jazzy-rclpy) is not installed')

from dea_twin.ros.env import loopback_env, own_domain, stop_process  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[2]
SCENE = ROOT / 'config' / 'three_taxel.yaml'


@pytest.fixture(scope='session')
def ros_env() -> dict[str, str]:
    """The loopback DDS environment of this run, applied to this process; rclpy initialised."""
    env = loopback_env(own_domain('DEA_TWIN_TEST_DOMAIN'))
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    rclpy.init()
    yield env
    rclpy.try_shutdown()
    for k, v in saved.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


class Processes:
    """Child processes of one test, stopped (SIGINT, then kill) at teardown."""

    def __init__(self, env: dict[str, str], tmp: pathlib.Path):
        self.env, self.tmp = env, tmp
        self.procs: list[tuple[str, subprocess.Popen, pathlib.Path]] = []

    def start(self, name: str, argv: list[str]) -> subprocess.Popen:
        log = self.tmp / f'{name}.log'
        f = open(log, 'w')
        p = subprocess.Popen([sys.executable, *argv], env=self.env, stdout=f,
                             stderr=subprocess.STDOUT, cwd=ROOT)
        f.close()
        self.procs.append((name, p, log))
        return p

    def twin(self, *ros_args: str, name: str = 'twin') -> subprocess.Popen:
        args = ['-m', 'dea_twin.cli', 'run', str(SCENE)]
        if ros_args:
            args += ['--ros-args', *ros_args]
        return self.start(name, args)

    def log(self, proc: subprocess.Popen) -> str:
        for _, p, log in self.procs:
            if p is proc:
                return log.read_text()
        return ''

    def stop(self, proc: subprocess.Popen, sig: int = signal.SIGINT, timeout: float = 10) -> int:
        if not stop_process(proc, timeout, sig):
            raise AssertionError(f'process did not stop on signal {sig}:\n{self.log(proc)}')
        return proc.returncode

    def stop_all(self) -> None:
        for _, p, _ in reversed(self.procs):
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for _, p, _ in self.procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


@pytest.fixture
def procs(ros_env, tmp_path) -> Processes:
    ps = Processes(ros_env, tmp_path)
    yield ps
    ps.stop_all()


class Probe:
    """A test-side rclpy node: publishers, subscriptions that keep every message, spinning."""

    def __init__(self, name: str = 'dea_twin_test_probe'):
        self.node = rclpy.create_node(name)
        self.got: dict[str, list] = {}

    def sub(self, msg_type, topic: str, qos, raw: bool = False) -> list:
        box = self.got.setdefault(topic, [])
        self.node.create_subscription(msg_type, topic, box.append, qos, raw=raw)
        return box

    def pub(self, msg_type, topic: str, qos):
        return self.node.create_publisher(msg_type, topic, qos)

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            rclpy.spin_once(self.node, timeout_sec=0.01)

    def wait_for(self, pred: Callable[[], bool], timeout: float = 15.0, what: str = '') -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            rclpy.spin_once(self.node, timeout_sec=0.01)
            if pred():
                return
        raise AssertionError(f'timed out after {timeout} s waiting for {what or pred}')

    def close(self) -> None:
        self.node.destroy_node()


@pytest.fixture
def probe(ros_env):
    p = Probe()
    yield p
    p.close()


def diag_values(msg) -> dict[str, str]:
    """{key: value} of the first status of a DiagnosticArray."""
    return {kv.key: kv.value for kv in msg.status[0].values}

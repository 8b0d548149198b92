"""The one place that decides the DDS environment: loopback only, a domain of our own.

Every ROS 2 process of dea_twin (the node, the recorder, the demo controller, the
tests) runs with

* ``FASTRTPS_DEFAULT_PROFILES_FILE`` = ``config/fastdds_loopback.xml`` (UDPv4 on
  127.0.0.1 only, built-in transports off, unicast discovery on loopback);
* ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``;
* an explicit ``ROS_DOMAIN_ID``.

:func:`loopback_env` builds that environment for a child process;
:func:`ensure_loopback` checks (and completes) it in this process before rclpy
starts; :func:`own_domain` picks a domain for a run and :func:`stop_process` ends a
child cleanly. Importing this module never imports rclpy.
"""

from __future__ import annotations

import os
import signal
import subprocess
from pathlib import Path
from typing import Mapping

from ..model.errors import DeaTwinError

PROFILE_NAME = 'fastdds_loopback.xml'


class DdsEnvironmentError(DeaTwinError):
    """The DDS environment is not the loopback one (missing profile, no domain id)."""


def profile_path() -> Path:
    """The packaged loopback Fast DDS profile (source tree first, then the ament share)."""
    here = Path(__file__).resolve().parents[2] / 'config' / PROFILE_NAME
    if here.is_file():
        return here
    for prefix in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
        cand = Path(prefix) / 'share' / 'dea_twin' / 'config' / PROFILE_NAME
        if prefix and cand.is_file():
            return cand
    raise DdsEnvironmentError(f"the loopback Fast DDS profile '{PROFILE_NAME}' was not found "
                              f'(looked in {here.parent} and the ament share of dea_twin)')


def _check_domain(domain_id: int) -> int:
    if isinstance(domain_id, bool) or not isinstance(domain_id, int):
        raise DdsEnvironmentError(f'ROS domain id {domain_id!r} is not an integer')
    if not 0 <= domain_id <= 232:
        raise DdsEnvironmentError(f'ROS domain id {domain_id} is outside 0..232')
    return domain_id


def loopback_env(domain_id: int, base: Mapping[str, str] | None = None) -> dict[str, str]:
    """A full environment for a child ROS process: ``base`` (default os.environ) plus loopback DDS.

    The profile is always the packaged loopback one, whatever ``base`` says.
    """
    env = dict(os.environ if base is None else base)
    env['FASTRTPS_DEFAULT_PROFILES_FILE'] = str(profile_path())
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['ROS_DOMAIN_ID'] = str(_check_domain(domain_id))
    env.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
    env.pop('ROS_STATIC_PEERS', None)
    env.pop('ROS_LOCALHOST_ONLY', None)
    env.setdefault('PYTHONUNBUFFERED', '1')
    return env


def ensure_loopback() -> dict[str, str]:
    """Make this process's DDS environment the loopback one, before rclpy.init().

    Sets FASTRTPS_DEFAULT_PROFILES_FILE to the packaged profile when unset and
    ROS_AUTOMATIC_DISCOVERY_RANGE to LOCALHOST when unset. Raises
    :class:`DdsEnvironmentError` when ROS_DOMAIN_ID is unset or invalid, when the
    profile file named does not exist, or when the discovery range is not LOCALHOST.
    Returns the DDS variables in effect.
    """
    profile = os.environ.get('FASTRTPS_DEFAULT_PROFILES_FILE')
    if not profile:
        os.environ['FASTRTPS_DEFAULT_PROFILES_FILE'] = profile = str(profile_path())
    elif not Path(profile).is_file():
        raise DdsEnvironmentError(f"FASTRTPS_DEFAULT_PROFILES_FILE '{profile}' does not exist")
    rng = os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    if rng != 'LOCALHOST':
        raise DdsEnvironmentError(f"ROS_AUTOMATIC_DISCOVERY_RANGE is '{rng}'; dea_twin runs "
                                  'only with LOCALHOST')
    dom = os.environ.get('ROS_DOMAIN_ID')
    if dom is None or not dom.strip():
        raise DdsEnvironmentError('ROS_DOMAIN_ID is not set; choose a domain of your own, '
                                  'e.g. ROS_DOMAIN_ID=60')
    try:
        _check_domain(int(dom))
    except ValueError:
        raise DdsEnvironmentError(f'ROS_DOMAIN_ID {dom!r} is not an integer') from None
    return {k: os.environ[k] for k in ('FASTRTPS_DEFAULT_PROFILES_FILE',
                                       'ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_DOMAIN_ID')}


def own_domain(variable: str | None = None, first: int = 60, count: int = 40) -> int:
    """A ROS_DOMAIN_ID for this run: ``$variable`` when that is set, else
    ``first + pid % count`` (so concurrent runs on one machine rarely meet)."""
    value = os.environ.get(variable) if variable else None
    return _check_domain(int(value)) if value else first + os.getpid() % count


def stop_process(proc: subprocess.Popen, timeout: float = 10.0,
                 sig: int = signal.SIGINT) -> bool:
    """Stop a child ROS process with ``sig`` (SIGINT: it finishes its work, e.g. a
    recording); kill it after ``timeout`` s. True when it stopped on the signal."""
    if proc.poll() is not None:
        return True
    proc.send_signal(sig)
    try:
        proc.wait(timeout)
        return True
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        return False

"""The one place that decides the DDS environment: loopback only, a domain of our own.

Every ROS 2 process of dea_twin (the node, the recorder, the demo controller, the
latency tool, the tests) runs with

* ``FASTRTPS_DEFAULT_PROFILES_FILE`` = ``config/fastdds_loopback.xml`` or a profile
  that passes :func:`check_profile` (one UDPv4 transport whitelisted to 127.0.0.0/8,
  built-in transports off, so no shared memory; every locator on loopback);
* ``SKIP_DEFAULT_XML_FILE=1``: Fast DDS 2.14 otherwise also loads
  ``DEFAULT_FASTRTPS_PROFILES.xml`` from the working directory, after the profile,
  and that file's default participant wins;
* ``ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT``: rmw_fastrtps then adds no
  transport, locator or peer of its own and the profile alone decides. With
  ``LOCALHOST`` (or ``ROS_LOCALHOST_ONLY=1``, which rcl maps to it) rmw adds a
  locator that binds a UDP socket on 0.0.0.0 and one on the interface address and
  brings shared memory back; with ``LOCALHOST`` or ``SUBNET`` it adds
  ``ROS_STATIC_PEERS`` as initial peers;
* ``RMW_IMPLEMENTATION=rmw_fastrtps_cpp`` (another rmw would ignore the profile) and
  an explicit ``ROS_DOMAIN_ID``;
* none of the variables that add peers or transports behind the profile's back
  (:data:`REFUSED`).

:func:`loopback_env` builds that environment for a child process;
:func:`ensure_loopback` checks it in this process (completing what is unset) before
rclpy starts, and raises :class:`DdsEnvironmentError` (one line naming the
variable or the profile's problem) otherwise. :func:`socket_addresses` lists the
sockets a process has bound and :func:`check_sockets` refuses any outside loopback,
to check the result after ``rclpy.init()``. :func:`own_domain` picks a domain
for a run and :func:`stop_process` ends a child cleanly. Importing this module
never imports rclpy.
"""

from __future__ import annotations

import ipaddress
import os
import re
import signal
import subprocess
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Mapping, MutableMapping, NamedTuple

from ..model.errors import DeaTwinError
from ..model.text import printable, shown

PROFILE_NAME = 'fastdds_loopback.xml'
DISCOVERY_RANGE = 'SYSTEM_DEFAULT'
RMW = 'rmw_fastrtps_cpp'
PROFILE_MAX_BYTES = 256 * 1024
INT32_MAX = 2 ** 31 - 1

#: Variables that add peers, transports or configuration behind the profile's back,
#: with why; refused when set to anything but an empty string.
REFUSED: dict[str, str] = {
    'ROS_STATIC_PEERS': 'rmw adds its peers as initial peers',
    'ROS_DISCOVERY_SERVER': 'Fast DDS turns the participant into a discovery-server client '
                            'of those addresses',
    'ROS_SUPER_CLIENT': 'it configures a discovery-server client',
    'FASTDDS_ENVIRONMENT_FILE': 'Fast DDS reads (and watches) further variables from that file',
    'FASTDDS_BUILTIN_TRANSPORTS': 'it chooses Fast DDS built-in transports, the profile turns '
                                  'them off',
    'RMW_FASTRTPS_USE_QOS_FROM_XML': 'the QoS of every topic are set in dea_twin/ros/topics.py, '
                                     'not in XML',
}

# Profile variables Fast DDS 2.14 reads (FASTRTPS_...) or 3.x will read (FASTDDS_...).
PROFILE_VARIABLES = ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE')


class DdsEnvironmentError(DeaTwinError):
    """The DDS environment is not the loopback one (a variable, the profile, no domain id)."""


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


# ----------------------------------------------------------------------------- profile

class _Bad(Exception):
    """A profile problem; check_profile turns it into a DdsEnvironmentError."""


def _local(tag: str) -> str:
    return tag.rsplit('}', 1)[-1]


def _elements(el: ET.Element) -> list[ET.Element]:
    """The element children of ``el`` (comments and processing instructions left out)."""
    return [c for c in el if isinstance(c.tag, str)]


def _where(path: tuple[str, ...]) -> str:
    return '/'.join(path)


def _text(el: ET.Element, path: tuple[str, ...]) -> str:
    if len(el):     # also a comment or PI: tinyxml2 would read only the text before it
        raise _Bad(f'<{_where(path)}> must hold a value, not elements or comments')
    if el.attrib:
        raise _Bad(f'<{_where(path)}> has attributes, which dea_twin does not check')
    v = el.text or ''
    if v != v.strip():
        raise _Bad(f'<{_where(path)}> is {shown(v)}, with spaces around the value (Fast DDS '
                   'would not read it)')
    return v


def _child_text(el: ET.Element, name: str, path: tuple[str, ...]) -> str:
    for c in _elements(el):
        if _local(c.tag) == name:
            return _text(c, path + (name,))
    raise _Bad(f'<{_where(path)}> has no <{name}>')


def _uint(el: ET.Element, path: tuple[str, ...], top: int = 2 ** 32 - 1) -> None:
    v = _text(el, path)
    if not v.isascii() or not v.isdigit() or int(v) > top:
        raise _Bad(f'<{_where(path)}> is {shown(v)}, not an integer in 0..{top}')


def _int32(el: ET.Element, path: tuple[str, ...]) -> None:
    _uint(el, path, INT32_MAX)


def _choice(*allowed: str):
    def check(el: ET.Element, path: tuple[str, ...]) -> None:
        v = _text(el, path)
        if v not in allowed:
            raise _Bad(f'<{_where(path)}> is {shown(v)}; dea_twin accepts only '
                       + ' or '.join(allowed))
    return check


def _any_text(el: ET.Element, path: tuple[str, ...]) -> None:
    _text(el, path)


def _loopback_address(el: ET.Element, path: tuple[str, ...]) -> None:
    v = _text(el, path)
    try:
        ok = ipaddress.IPv4Address(v) in ipaddress.IPv4Network('127.0.0.0/8')
    except ValueError:
        raise _Bad(f'<{_where(path)}> is {shown(v)}, not an IPv4 address in 127.0.0.0/8 '
                   '(names are resolved by Fast DDS, so they are refused)') from None
    if not ok:
        raise _Bad(f'<{_where(path)}> is {v}, outside loopback 127.0.0.0/8')


def _duration(el: ET.Element, path: tuple[str, ...]) -> None:
    _walk(el, path, {'sec': _choice_or_uint('DURATION_INFINITY'), 'nanosec': _uint},
          required=('sec',))


def _choice_or_uint(word: str, top: int = INT32_MAX):
    def check(el: ET.Element, path: tuple[str, ...]) -> None:
        if _text(el, path) != word:
            _uint(el, path, top)
    return check


def _locator_list(el: ET.Element, path: tuple[str, ...]) -> None:
    udpv4 = {'address': _loopback_address, 'port': lambda e, p: _uint(e, p, 65535)}

    def locator(loc: ET.Element, lpath: tuple[str, ...]) -> None:
        kinds = [_local(c.tag) for c in _elements(loc)]
        if kinds != ['udpv4'] or loc.attrib or (loc.text or '').strip():
            raise _Bad(f'<{_where(lpath)}> holds {kinds or "nothing"}; dea_twin accepts one '
                       '<udpv4> locator (no udpv6, tcp or shm)')
        _walk(_elements(loc)[0], lpath + ('udpv4',), udpv4, required=('address',))
    _walk(el, path, {'locator': locator}, repeat=('locator',), required=('locator',))


def _no_multicast(el: ET.Element, path: tuple[str, ...]) -> None:
    raise _Bad(f'<{_where(path)}> is refused: dea_twin uses no multicast locators (and an '
               'empty list makes Fast DDS ignore the whole file)')


def _walk(el: ET.Element, path: tuple[str, ...], children: dict, *, required: tuple = (),
          repeat: tuple = (), attrs: tuple = ()) -> None:
    """Check that ``el`` holds only the ``children`` named (each checked by its function)."""
    for a in el.attrib:
        if _local(a) not in attrs:
            raise _Bad(f'<{_where(path)}> has attribute {shown(_local(a))}, which dea_twin '
                       'does not check')
    if (el.text or '').strip():
        raise _Bad(f'<{_where(path)}> holds text {shown(el.text.strip())}')
    for c in el:
        if (c.tail or '').strip():
            raise _Bad(f'<{_where(path)}> holds text {shown(c.tail.strip())}')
    if not _elements(el):
        raise _Bad(f'<{_where(path)}> is empty (Fast DDS refuses the whole file then)')
    seen: set[str] = set()
    for c in _elements(el):
        name = _local(c.tag)
        if name not in children:
            raise _Bad(f'<{_where(path + (name,))}> is not an element dea_twin checks, so it '
                       'is refused (the accepted ones: check_profile in dea_twin/ros/env.py)')
        if name in seen and name not in repeat:
            raise _Bad(f'<{_where(path + (name,))}> appears twice')
        seen.add(name)
        children[name](c, path + (name,))
    for name in required:
        if name not in seen:
            raise _Bad(f'<{_where(path)}> has no <{name}>')


def _profile_checker(transport_ids: set[str], defaults: list[str]):
    """The checks of <participant>, <transport_descriptor>, <data_writer>/<data_reader>."""

    def whitelist(el, path):
        _walk(el, path, {'address': _loopback_address}, repeat=('address',), required=('address',))

    def transport(el, path):
        _walk(el, path, {
            'transport_id': _any_text,
            'type': _choice('UDPv4'),
            'interfaceWhiteList': whitelist,
            'maxInitialPeersRange': lambda e, p: _uint(e, p, 1000),
            'maxMessageSize': lambda e, p: _uint(e, p, 65500),
            'sendBufferSize': _int32, 'receiveBufferSize': _int32,
            'non_blocking_send': _choice('true', 'false'),
        }, required=('transport_id', 'type', 'interfaceWhiteList'))
        tid = _child_text(el, 'transport_id', path)
        if tid in transport_ids:
            raise _Bad(f'transport_id {shown(tid)} is declared twice')
        transport_ids.add(tid)

    user_ids: list[tuple[str, tuple[str, ...]]] = []

    def user_transports(el, path):
        def one(e, p):
            user_ids.append((_text(e, p), p))
        _walk(el, path, {'transport_id': one}, repeat=('transport_id',),
              required=('transport_id',))

    memory = _choice('PREALLOCATED_WITH_REALLOC', 'DYNAMIC_REUSABLE')

    def discovery(el, path):
        _walk(el, path, {
            'discoveryProtocol': _choice('SIMPLE'),
            'leaseDuration': _duration, 'leaseAnnouncement': _duration,
            'initialAnnouncements': lambda e, p: _walk(e, p, {'count': _int32,
                                                              'period': _duration}),
        })

    def builtin(el, path):
        _walk(el, path, {
            'discovery_config': discovery,
            'metatrafficUnicastLocatorList': _locator_list,
            'metatrafficMulticastLocatorList': _no_multicast,
            'initialPeersList': _locator_list,
            'avoid_builtin_multicast': _choice('true'),
            'readerHistoryMemoryPolicy': memory, 'writerHistoryMemoryPolicy': memory,
        }, required=('metatrafficUnicastLocatorList', 'initialPeersList'))

    def rtps(el, path):
        _walk(el, path, {
            'name': _any_text,
            'useBuiltinTransports': _choice('false'),
            'userTransports': user_transports,
            'defaultUnicastLocatorList': _locator_list,
            'defaultMulticastLocatorList': _no_multicast,
            'builtin': builtin,
            'sendSocketBufferSize': _int32, 'listenSocketBufferSize': _int32,
            'participantID': lambda e, p: _uint(e, p, 119),
        }, required=('useBuiltinTransports', 'userTransports', 'defaultUnicastLocatorList',
                     'builtin'))

    def participant(el, path):
        _walk(el, path, {'rtps': rtps}, required=('rtps',),
              attrs=('profile_name', 'is_default_profile'))
        if not el.get('profile_name'):
            raise _Bad(f'<{_where(path)}> has no profile_name')
        if el.get('is_default_profile', 'false') not in ('true', 'false'):
            raise _Bad(f'<{_where(path)}> is_default_profile is '
                       f'{shown(el.get("is_default_profile"))}')
        if el.get('is_default_profile') == 'true':
            defaults.append(el.get('profile_name'))

    def endpoint(el, path):
        sharing = {'kind': _choice('OFF')}
        _walk(el, path, {'qos': lambda e, p: _walk(e, p, {
            'data_sharing': lambda e2, p2: _walk(e2, p2, sharing, required=('kind',))})},
            attrs=('profile_name', 'is_default_profile'))
        if not el.get('profile_name'):
            raise _Bad(f'<{_where(path)}> has no profile_name')

    def transports(el, path):
        _walk(el, path, {'transport_descriptor': transport}, repeat=('transport_descriptor',))

    profiles = {'transport_descriptors': transports, 'participant': participant,
                'data_writer': endpoint, 'data_reader': endpoint}
    return profiles, user_ids


def check_profile(path: str | os.PathLike) -> Path:
    """Check that the Fast DDS XML profile at ``path`` keeps every participant on loopback.

    Accepted: a ``<dds><profiles>`` (or ``<profiles>``) document, at most
    :data:`PROFILE_MAX_BYTES`, without DOCTYPE or entities, holding only elements this
    check knows (unknown ones are refused, since Fast DDS ignores a file it cannot
    parse and falls back to every interface and shared memory), with exactly one
    default participant profile; every participant profile has
    ``useBuiltinTransports`` false, user transports that are declared UDPv4 descriptors
    whose ``interfaceWhiteList`` is inside 127.0.0.0/8, unicast locators and initial
    peers inside 127.0.0.0/8 (literal IPv4 ``udpv4`` locators) and no multicast
    locators; data-writer/-reader profiles may only turn data sharing OFF.
    Returns the resolved path; raises :class:`DdsEnvironmentError` naming the first
    problem.
    """
    p = Path(path)
    label = f"Fast DDS profile '{printable(str(path), 120)}'"
    try:
        if not p.is_file():
            raise DdsEnvironmentError(f'{label} does not exist or is not a file')
        size = p.stat().st_size
        if size > PROFILE_MAX_BYTES:
            raise DdsEnvironmentError(f'{label} is {size} bytes, more than {PROFILE_MAX_BYTES}')
        raw = p.read_bytes()
    except OSError as e:
        raise DdsEnvironmentError(f'{label} cannot be read ({e.strerror})') from None
    upper = raw.upper()
    if b'<!DOCTYPE' in upper or b'<!ENTITY' in upper:
        raise DdsEnvironmentError(f'{label} has a DOCTYPE or ENTITY declaration; refused')
    if b'<![CDATA[' in upper:
        raise DdsEnvironmentError(f'{label} has a CDATA section; refused (tinyxml2, the parser '
                                  'of Fast DDS, reads a value split by one differently)')
    try:
        raw.decode('utf-8')
    except UnicodeDecodeError:
        raise DdsEnvironmentError(f'{label} is not UTF-8, the only encoding Fast DDS '
                                  'reads') from None
    decl = re.match(rb'(\xef\xbb\xbf)?<\?xml[^>]*encoding\s*=\s*["\']([^"\']*)', raw)
    if decl and decl.group(2).lower() not in (b'utf-8', b'utf8'):
        raise DdsEnvironmentError(f'{label} declares encoding '
                                  f'{shown(decl.group(2).decode("utf-8", "replace"))}; '
                                  'Fast DDS reads UTF-8 only')
    if re.search(rb'</?\s*[A-Za-z_][\w.-]*:', raw):
        raise DdsEnvironmentError(f'{label} uses a namespace prefix on an element; Fast DDS '
                                  'reads only unprefixed names')
    try:
        parser = ET.XMLParser(target=ET.TreeBuilder(insert_comments=True, insert_pis=True))
        parser.feed(raw)
        root = parser.close()
    except ET.ParseError as e:
        raise DdsEnvironmentError(f'{label} is not well-formed XML ({e})') from None
    transport_ids: set[str] = set()
    defaults: list[str] = []
    checks, user_ids = _profile_checker(transport_ids, defaults)
    try:
        name = _local(root.tag)
        if name == 'dds':
            _walk(root, ('dds',), {'profiles': lambda e, q: _walk(e, q, checks,
                                   repeat=tuple(checks))}, required=('profiles',))
        elif name == 'profiles':
            _walk(root, ('profiles',), checks, repeat=tuple(checks))
        else:
            raise _Bad(f'the root element is <{printable(name)}>, not <dds> or <profiles>')
        if len(defaults) != 1:
            raise _Bad(f'{len(defaults)} participant profiles have is_default_profile="true"; '
                       'exactly one must (else Fast DDS uses its built-in transports)')
        for tid, where in user_ids:
            if tid not in transport_ids:
                raise _Bad(f'<{_where(where)}> {shown(tid)} names no declared '
                           'transport_descriptor')
    except _Bad as e:
        raise DdsEnvironmentError(f'{label}: {e}') from None
    return p.resolve()


# ------------------------------------------------------------------------- environment

def check_environment(env: MutableMapping[str, str]) -> dict[str, str]:
    """Check (and complete, in place) the DDS variables of ``env``; see the module doc.

    Unset (or empty) profile, range, rmw and SKIP_DEFAULT_XML_FILE are set to the
    loopback values; anything set otherwise, a refused variable, a profile that fails
    :func:`check_profile` or a missing/invalid ROS_DOMAIN_ID raises
    :class:`DdsEnvironmentError`. Returns the DDS variables in effect.
    """
    for var, why in REFUSED.items():
        value = env.get(var)
        if value:
            raise DdsEnvironmentError(f'{var} is set ({shown(value)}); dea_twin refuses it '
                                      f'because {why}. Unset it')
    lho = env.get('ROS_LOCALHOST_ONLY')
    if lho not in (None, '', '0'):
        raise DdsEnvironmentError(f'ROS_LOCALHOST_ONLY is {shown(lho)}; unset it: rcl maps 1 to '
                                  'rmw\'s LOCALHOST range, which binds sockets on 0.0.0.0 and '
                                  'the interface address (the profile keeps DDS on loopback)')
    rng = env.get('ROS_AUTOMATIC_DISCOVERY_RANGE')
    if not rng:
        env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = rng = DISCOVERY_RANGE
    elif rng != DISCOVERY_RANGE:
        raise DdsEnvironmentError(
            f'ROS_AUTOMATIC_DISCOVERY_RANGE is {shown(rng)}; dea_twin runs only with '
            f'{DISCOVERY_RANGE} (rmw then adds no transport or peer of its own; LOCALHOST '
            'binds 0.0.0.0 and the interface address)')
    rmw = env.get('RMW_IMPLEMENTATION')
    if not rmw:
        env['RMW_IMPLEMENTATION'] = rmw = RMW
    elif rmw != RMW:
        raise DdsEnvironmentError(f'RMW_IMPLEMENTATION is {shown(rmw)}; dea_twin runs only with '
                                  f'{RMW}, the rmw its loopback profile is for')
    skip = env.get('SKIP_DEFAULT_XML_FILE')
    if not skip:
        env['SKIP_DEFAULT_XML_FILE'] = skip = '1'
    elif skip != '1':
        raise DdsEnvironmentError(f'SKIP_DEFAULT_XML_FILE is {shown(skip)}; it must be 1 (else '
                                  'a DEFAULT_FASTRTPS_PROFILES.xml in the working directory '
                                  'overrides the profile)')
    if not env.get(PROFILE_VARIABLES[0]):
        env[PROFILE_VARIABLES[0]] = str(profile_path())
    for var in PROFILE_VARIABLES:
        if env.get(var):
            try:
                check_profile(env[var])
            except DdsEnvironmentError as e:
                raise DdsEnvironmentError(f'{var}: {e}') from None
    dom = env.get('ROS_DOMAIN_ID')
    if dom is None or not dom.strip():
        raise DdsEnvironmentError('ROS_DOMAIN_ID is not set; choose a domain of your own, '
                                  'e.g. ROS_DOMAIN_ID=60')
    try:
        _check_domain(int(dom))
    except ValueError:
        raise DdsEnvironmentError(f'ROS_DOMAIN_ID {shown(dom)} is not an integer') from None
    keys = (PROFILE_VARIABLES[0], 'ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_DOMAIN_ID',
            'RMW_IMPLEMENTATION', 'SKIP_DEFAULT_XML_FILE')
    return {k: env[k] for k in keys}


def loopback_env(domain_id: int, base: Mapping[str, str] | None = None) -> dict[str, str]:
    """A full environment for a child ROS process: ``base`` (default os.environ) plus loopback DDS.

    The profile, range, rmw and SKIP_DEFAULT_XML_FILE are always the loopback ones and
    the refused variables are removed, whatever ``base`` says; the result passes
    :func:`check_environment` unchanged.
    """
    env = dict(os.environ if base is None else base)
    for var in (*REFUSED, 'ROS_LOCALHOST_ONLY', *PROFILE_VARIABLES):
        env.pop(var, None)
    env[PROFILE_VARIABLES[0]] = str(profile_path())
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = DISCOVERY_RANGE
    env['RMW_IMPLEMENTATION'] = RMW
    env['SKIP_DEFAULT_XML_FILE'] = '1'
    env['ROS_DOMAIN_ID'] = str(_check_domain(domain_id))
    env.setdefault('PYTHONUNBUFFERED', '1')
    return env


def ensure_loopback() -> dict[str, str]:
    """Check this process's DDS environment (see :func:`check_environment`) before rclpy.init().

    Completes unset variables in ``os.environ``; raises :class:`DdsEnvironmentError`
    (one line) when a variable or the profile would let DDS leave loopback, or when
    ROS_DOMAIN_ID is unset or invalid. Returns the DDS variables in effect.
    """
    return check_environment(os.environ)


# ------------------------------------------------------------------------ verification

class Socket(NamedTuple):
    """One bound socket of a process: ``proto`` 'udp'/'tcp'/'udp6'/'tcp6', local address, port."""
    proto: str
    address: str
    port: int


def _hex_address(hexaddr: str) -> str:
    raw = bytes.fromhex(hexaddr)
    if len(raw) == 4:
        return str(ipaddress.IPv4Address(raw[::-1]))
    words = b''.join(raw[i:i + 4][::-1] for i in range(0, 16, 4))
    return str(ipaddress.IPv6Address(words))


def socket_addresses(pid: int | str = 'self') -> list[Socket]:
    """The UDP and TCP sockets process ``pid`` holds, from /proc/PID/fd and /proc/PID/net.

    Only sockets the process has open (by inode) are listed, with their local address.
    """
    inodes = set()
    fd_dir = Path(f'/proc/{pid}/fd')
    for fd in fd_dir.iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith('socket:['):
            inodes.add(target[8:-1])
    found = []
    for proto in ('udp', 'udp6', 'tcp', 'tcp6'):
        try:
            lines = Path(f'/proc/{pid}/net/{proto}').read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            f = line.split()
            if len(f) > 9 and f[9] in inodes:
                host, port = f[1].split(':')
                found.append(Socket(proto, _hex_address(host), int(port, 16)))
    return found


def off_loopback(sockets: list[Socket]) -> list[Socket]:
    """The sockets of ``sockets`` bound outside 127.0.0.0/8 and ::1."""
    return [s for s in sockets if not ipaddress.ip_address(s.address).is_loopback]


def check_sockets(pid: int | str = 'self') -> list[Socket]:
    """Raise :class:`DdsEnvironmentError` when process ``pid`` holds a socket bound outside
    loopback; else return its sockets. Meant right after ``rclpy.init()`` (which creates
    the DDS participant) as a second line behind :func:`ensure_loopback`: a leak the
    checks above did not foresee then ends the process with one line instead of
    going unnoticed.
    """
    socks = socket_addresses(pid)
    bad = off_loopback(socks)
    if bad:
        shown = ', '.join(f'{s.proto} {s.address}:{s.port}' for s in bad[:4])
        raise DdsEnvironmentError(f'{len(bad)} socket(s) bound outside loopback ({shown}); '
                                  'the DDS environment is not the loopback one')
    return socks


# ------------------------------------------------------------------------------ helpers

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

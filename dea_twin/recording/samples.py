"""The twin's command and output topics of a recording, decoded: one record per message.

What is read (any namespace: :attr:`~.reader.RecordedMessage.output_name` counts, the
topic's last name, or ``measured/NAME`` under a ``measured`` parent, so the exact and
the measured outputs of MODEL.md 12 stay apart):

=================================  ==============================  =====================
output name                        type                            quantity, time
=================================  ==============================  =====================
``activation``, ``voltage``        ``std_msgs/Float64MultiArray``  the command, log time
``strokes``, ``capacitance``       ``std_msgs/Float64MultiArray``  the output, log time
``strokes_stamped``,               ``sensor_msgs/JointState``      the output, header
``capacitance_stamped``                                            stamp
``measured/strokes``,              ``std_msgs/Float64MultiArray``  the measured output,
``measured/capacitance``                                           log time
``measured/joint_states``,         ``sensor_msgs/JointState``      the measured output,
``measured/capacitance_stamped``                                   header stamp
=================================  ==============================  =====================

The values are ``data`` (Float64MultiArray) or ``position`` (JointState) in SI units. A
topic of one of these names but another type is not the twin's and is passed over.

The header stamp is the twin's own clock (the simulated time of a step); the log time
is the recorder's receive time, which on a loaded machine bunches the steps (issue 19).
Messages are decoded with the ``rosbags`` type store for Jazzy (pure Python, no ROS
environment needed), read with the truncation-tolerant :func:`~.reader.iter_messages`.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Iterable
from typing import Iterator, NamedTuple

import numpy as np

from ..model.text import one_line, printable, shown
from .errors import RecordingError
from .reader import iter_messages

F64 = 'std_msgs/msg/Float64MultiArray'
JOINT_STATE = 'sensor_msgs/msg/JointState'
COMMANDS = ('activation', 'voltage')
OUTPUTS = ('strokes', 'capacitance')
MEASURED = ('measured/strokes', 'measured/capacitance')
QUANTITIES = COMMANDS + OUTPUTS + MEASURED


class Form(NamedTuple):
    """How one topic carries a quantity: its message type and whether it is stamped."""

    quantity: str       # one of QUANTITIES
    type: str           # F64 or JOINT_STATE
    stamped: bool       # True: JointState, its header stamp is the time


# output name -> Form: the one table of the twin's recorded topics (module docstring)
FORMS: dict[str, Form] = {
    **{q: Form(q, F64, False) for q in QUANTITIES},
    'strokes_stamped': Form('strokes', JOINT_STATE, True),
    'capacitance_stamped': Form('capacitance', JOINT_STATE, True),
    'measured/joint_states': Form('measured/strokes', JOINT_STATE, True),
    'measured/capacitance_stamped': Form('measured/capacitance', JOINT_STATE, True),
}


class Sample(NamedTuple):
    """One decoded message: ``time_ns`` [ns] (its header stamp when stamped, else its log
    time), ``log_ns`` [ns] (the recorder's log time), ``values`` (n,) float64 [SI] (the
    first ``max_values`` of the message's when the read was cut), ``taxels`` (how many
    values the message holds)."""

    time_ns: int
    log_ns: int
    values: np.ndarray
    taxels: int


@functools.lru_cache(maxsize=1)
def typestore():
    """The ``rosbags`` type store of ROS 2 Jazzy (made once a process)."""
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_JAZZY)


def _names(quantities: Iterable[str]) -> tuple[str, ...]:
    """The quantities asked for, each one of QUANTITIES; RecordingError otherwise."""
    if isinstance(quantities, str) or not isinstance(quantities, Iterable):
        raise RecordingError(f'quantities {shown(quantities, 80)} must be a list of names')
    names = tuple(quantities)
    unknown = [q for q in names if q not in QUANTITIES]
    if unknown:
        raise RecordingError(f'no recorded quantity {shown(unknown, 80)} (one of '
                             f'{", ".join(QUANTITIES)})')
    return names


def _check_count(name: str, value: object) -> None:
    """RecordingError unless ``value`` is None or an integer >= 0."""
    if value is not None and (not isinstance(value, int) or isinstance(value, bool) or value < 0):
        raise RecordingError(f'{name} {printable(repr(value), 80)} must be an integer >= 0 or None')


def _decode(ts, data: bytes, type_name: str) -> object:
    """A CDR payload (its 4-byte encapsulation header, then the message) as a ``rosbags``
    message. Bytes after the message are ignored, as ROS 2's own type support ignores
    them: rclpy's ``serialize_message`` leaves its size estimate's padding there (8 bytes
    for a JointState), which ``Typestore.deserialize_cdr`` would refuse."""
    if len(data) < 4 or data[:2] not in (b'\x00\x00', b'\x00\x01'):
        raise ValueError(f'its CDR header {data[:4].hex() or "(none)"} is not plain CDR, '
                         'big or little endian')
    msgdef = ts.get_msgdef(type_name)
    decode = msgdef.deserialize_cdr_le if data[1] else msgdef.deserialize_cdr_be
    return decode(data[4:], 0, msgdef.cls, ts)[0]


def iter_samples(path: str | os.PathLike, quantities: Iterable[str] = QUANTITIES, *,
                 max_values: int | None = None) -> Iterator[tuple[Form, Sample]]:
    """(form, sample) of every message of ``quantities`` in a bag folder or MCAP file, in
    file order; ``max_values``: keep at most that many values per message (``taxels``
    still counts them all). RecordingError naming the topic and the message (its index on
    the topic and its log time) when a payload is not valid CDR of its type."""
    wanted = set(_names(quantities))
    _check_count('max_values', max_values)
    ts = typestore()
    counts: dict[str, int] = {}
    for m in iter_messages(path):
        form = FORMS.get(m.output_name)
        if form is None or form.quantity not in wanted or m.type != form.type:
            continue
        counts[m.topic] = index = counts.get(m.topic, 0) + 1
        try:
            msg = _decode(ts, m.data, m.type)
        except Exception as e:          # rosbags' SerdeError, struct.error, ... on bad CDR
            raise RecordingError(
                f'message {index} on {printable(m.topic, 120)} (log time {m.log_time_ns} ns) '
                f'is not a valid {m.type} ({printable(one_line(e, 100)) or type(e).__name__})'
            ) from None
        if form.stamped:
            st = msg.header.stamp
            time_ns, values = int(st.sec) * 1_000_000_000 + int(st.nanosec), msg.position
        else:
            time_ns, values = m.log_time_ns, msg.data
        kept = values if max_values is None else values[:max_values]
        yield form, Sample(time_ns, m.log_time_ns, np.array(kept, dtype=np.float64), len(values))


def read_samples(path: str | os.PathLike, quantities: Iterable[str] = QUANTITIES, *,
                 max_values: int | None = None, limit: int | None = None
                 ) -> dict[tuple[str, bool], list[Sample]]:
    """{(quantity, stamped): samples in file order} of a recording (:func:`iter_samples`);
    ``limit``: RecordingError when more than that many messages of ``quantities`` are
    recorded (before the rest is decoded)."""
    _check_count('limit', limit)
    wanted = _names(quantities)
    out: dict[tuple[str, bool], list[Sample]] = {}
    count = 0
    for form, sample in iter_samples(path, wanted, max_values=max_values):
        count += 1
        if limit is not None and count > limit:
            raise RecordingError(f'more than {limit} messages of {", ".join(wanted)} '
                                 f'(at most {limit} are read)')
        out.setdefault((form.quantity, form.stamped), []).append(sample)
    return out


def preferred(recorded: dict[tuple[str, bool], list[Sample]], *, stamped_only: bool = False
              ) -> dict[str, tuple[bool, list[Sample]]]:
    """{quantity: (stamped, samples in time order)}: for each quantity its stamped topic
    when the recording has one (the twin's clock), else its unstamped one (log times;
    none with ``stamped_only``). The sort is stable: samples of one time keep file order."""
    out: dict[str, tuple[bool, list[Sample]]] = {}
    for (quantity, stamped) in sorted(recorded, key=lambda k: not k[1]):   # stamped first
        if quantity not in out and (stamped or not stamped_only):
            out[quantity] = (stamped, sorted(recorded[quantity, stamped], key=lambda s: s.time_ns))
    return out

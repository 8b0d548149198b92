"""The node's commands as plain values: what a command message asks of the twin, checked
and merged with the last command, without rclpy (the node extracts the numbers from the
message, :mod:`dea_twin.ros.convert`, and hands them here).

``~/activation`` and ``~/voltage`` carry a command for every taxel. ``~/taxel_commands``
(a JointState, as ros2_control's topic bridge sends it) may name only some taxels, in
the field the scene's ``command_interface`` names (effort = voltage [V], position =
activation [0, 1]); the taxels it does not name keep their last command. What the
controller sent is checked alone first (the taxels not named at 0), so a refusal names
a value it sent, never one of the last command's; then the merged command is checked.
Every check is the twin's own (:meth:`dea_twin.Twin.command`, which builds the model's
one validated :class:`~dea_twin.model.command.Command`), so a command is refused with
the same message whether it comes from ROS or from Python.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from ..model.command import Command
from ..model.errors import CommandError
from ..model.text import values_text
from ..model.twin import Twin

# The command of every taxel: topic -> what its values are.
WHOLE = {'~/activation': 'activation', '~/voltage': 'voltage'}
# The command of some taxels, by joint name, in the field command_interface names.
BY_TAXEL = '~/taxel_commands'


def whole(twin: Twin, kind: str, values: np.ndarray) -> Command:
    """The command ``kind`` ('activation' or 'voltage') of ``values`` (N,) for every
    taxel, checked by the twin; CommandError naming the fault."""
    return twin.command(**{kind: values})


def merged(twin: Twin, kind: str, sent: Mapping[int, float], last: Command | None) -> Command:
    """The command of taxels ``sent`` (index -> value of ``kind``) over ``last`` (the
    taxels not named keep it; every taxel at 0 when None); CommandError naming the fault.

    A merge that mixes kinds is a voltage command: the others keep their voltage (or
    the voltage equivalent V_full sqrt(a) of their last activation), and an activation
    sent becomes V_full sqrt(a)."""
    n = twin.scene.n
    idx = np.fromiter(sent.keys(), dtype=np.intp, count=len(sent))
    vals = np.fromiter(sent.values(), dtype=float, count=len(sent))
    alone = np.zeros(n)
    alone[idx] = vals
    checked = whole(twin, kind, alone)
    if len(sent) == n or last is None:
        return checked
    if kind == 'activation' and last.voltage is None:
        a = last.activation.copy()
        a[idx] = vals
        combined = {'activation': a}
    else:
        v_full = twin.scene.full_activation_voltage
        v = (last.voltage.copy() if last.voltage is not None
             else v_full * np.sqrt(last.activation))
        v[idx] = vals if kind == 'voltage' else v_full * np.sqrt(vals)
        combined = {'voltage': v}
    try:
        return twin.command(**combined)
    except CommandError as e:   # only a last command made invalid by a parameter change
        raise CommandError(f'taxel command: the last command of the taxels not named is '
                           f'no longer valid ({e})') from None


def held(command: Command | None, n: int) -> dict[str, np.ndarray]:
    """A held command as :meth:`dea_twin.Twin.advance` takes it (every taxel of ``n`` at
    0 when None)."""
    if command is None:
        return {'activation': np.zeros(n)}
    return command.kwargs()


def describe(command: Command) -> str:
    """A command for a message: 'voltage [0.0, 3000.0, 0.0] V' or 'activation ...'."""
    if command.voltage is not None:
        return f'voltage {values_text(command.voltage)} V'
    return f'activation {values_text(command.activation)}'

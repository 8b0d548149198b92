"""The time response through the hardware (MODEL.md 12): amplifier pieces, faults, breakdown.

    run = integrate_hardware(twin, t_rel, u, is_voltage, rtol)   # a scene with spec.in_time

A scene whose amplifier, faults or breakdown field act in time
(:attr:`~dea_twin.model.hardware.HardwareSpec.in_time`) is integrated here, one
integration per stretch of the amplifier's output (:meth:`Amplifier.pieces`: u_amp
linear in time on each, exact in every stage, :mod:`dea_twin.model.integrator.inputs`),
split where the form of the drive changes:

* a piece of the amplifier ends (a delayed command arrives, a ramp reaches its set-point);
* a fault appears (its time): the stretch ends there, the fault is applied (an Event), the
  response goes on: ``open`` / ``short`` drive the taxel's electrode with 0 V (R = 0: its
  DE voltage is 0 at once; R > 0: the charge is dumped, Q_i = 0, and stays 0), ``stuck``
  freezes the amplifier channel (:meth:`Amplifier.stick`), ``sensor_dropout`` only
  blanks the measured outputs;
* a DE breaks down (``breakdown_field`` > 0): the integrator's event (its field
  E_i = v_i / z_i reaches E_b, located inside the step), the stretch is integrated again
  up to that time without the event, and the taxel is shorted from then on (an Event
  'breakdown').

A jump of the drive into an ideal source (R = 0: a set-point arriving with no slew limit,
a fault) restarts the steps small and counts the jump of V as work done by the source (as
a new command does, dea_twin/model/response.py); a charge dumped counts likewise; the
work along a ramp into an ideal source is the stepper's (``inputs.ramp_work_power``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from .clock import initial_state
from .dynamics import DynamicSystem, DynState
from .faults import Event, onsets
from .hardware import HardwareSpec, Memory, caught_up, drive_of, initial_memory
from .integrator import (BREAKDOWN, OK, PULL_IN, Inputs, IntegratorOptions, RawTrajectory,
                         integrate)
from .response import check_pull_in, level_code, level_of, stroke_scale
from .sensing import EPS0
from .status import Status


@dataclass
class HardwareRun:
    """One integration through the hardware: the integrator's outputs joined (raw), the
    final DynState, and per output time k: amplifier (K, N) u_amp [V], drive (K, N) [V],
    rate (K, N) [V/s] of the drive, broken (K, N) bool; the Events in time order and the
    Memory at the final state."""

    dsys: DynamicSystem
    level: str
    y0: DynState
    raw: RawTrajectory
    final: DynState
    options: IntegratorOptions
    amplifier: np.ndarray
    drive: np.ndarray
    rate: np.ndarray
    broken: np.ndarray
    events: list
    memory: Memory
    start_energy: float = 0.0    # [J] kinetic + V + W at the start (the energy residual's 0)


def state_memory(twin) -> Memory:
    """The hardware Memory of twin.state (a new one when the State has none)."""
    mem = twin.state.hardware
    if mem is None or mem.amplifier.spec != twin.hardware.amplifier or (
            mem.amplifier.n != twin.scene.n):
        base = initial_memory(twin.hardware, twin.state.t)
        if mem is not None and mem.amplifier.n == twin.scene.n:
            # the keys changed (a reconfigure): the channels keep their output and faults
            amp = type(base.amplifier)(twin.hardware.amplifier, twin.scene.n, twin.state.t,
                                       mem.amplifier.output)
            amp.stick(mem.amplifier.stuck)
            return Memory(amp, mem.broken.copy(), mem.command)
        return base
    return mem


def _jumped(dsys: DynamicSystem, y: DynState, d_old: np.ndarray, d_new: np.ndarray,
            Q_new: np.ndarray | None = None) -> DynState:
    """y after a jump of the drive d_old -> d_new (N,) [V] and the charges to Q_new (None:
    kept): the jump of V at q (the activations of R = 0 taxels and of the changed charges)
    counted as work, and the steps restarted small when anything jumped."""
    Q = y.Q if Q_new is None else Q_new
    ideal = ~(dsys.R > 0)
    if not (np.any((d_old != d_new) & ideal) or Q_new is not None and np.any(Q_new != y.Q)):
        return y
    a_old = dsys.activation(dsys.de_voltage(y.q, y.Q, d_old))
    a_new = dsys.activation(dsys.de_voltage(y.q, Q, d_new))
    jump = dsys.potential(y.q, a_new, y.e) - dsys.potential(y.q, a_old, y.e)
    return replace(y, Q=np.array(Q, dtype=float), work=y.work + jump, h=0.0)


def _join(parts: list[RawTrajectory], N: int, n: int, code, event_time, event_taxel
          ) -> RawTrajectory:
    """One RawTrajectory of the kept outputs of the parts (their counts summed)."""
    def cat(name, shape):
        arrays = [getattr(p, name) for p in parts]
        return np.concatenate(arrays) if arrays else np.empty((0,) + shape)
    return RawTrajectory(
        t=cat('t', ()), q=cat('q', (n,)), v=cat('v', (n,)), e=cat('e', (N, 4)),
        Q=cat('Q', (N,)), dissipated=cat('dissipated', ()), work=cat('work', ()),
        code=Status(int(code)), event_time=float(event_time), event_taxel=int(event_taxel),
        steps=sum(p.steps for p in parts), rejected=sum(p.rejected for p in parts),
        newton_iterations=sum(p.newton_iterations for p in parts),
        wall_time=sum(p.wall_time for p in parts),
        factorisations=sum(p.factorisations for p in parts))


def _kept(raw: RawTrajectory, count: int) -> RawTrajectory:
    """The first ``count`` outputs of raw (its counts kept)."""
    return replace(raw, t=raw.t[:count], q=raw.q[:count], v=raw.v[:count], e=raw.e[:count],
                   Q=raw.Q[:count], dissipated=raw.dissipated[:count],
                   work=raw.work[:count])


def integrate_hardware(twin, t_rel: np.ndarray, u: np.ndarray, is_voltage: bool,
                       rtol: float) -> HardwareRun:
    """The response from twin.state to the command u (N,) [V] given now, through the
    amplifier, the faults and the breakdown rule, at the output times t_rel (T,) [s]
    after now (the module docstring). The twin is not changed (its sensors neither: the
    caller measures)."""
    spec: HardwareSpec = twin.hardware
    dsys = twin.clock.dynamic
    level = level_of(twin, rtol)
    code = level_code(level, dsys)
    check_pull_in(twin, u)
    y0 = initial_state(twin, dsys)
    t0 = y0.t
    memory = state_memory(twin)
    amp = caught_up(spec, memory, t0)
    broken = memory.broken.copy()
    command = memory.command
    if command is None or not np.array_equal(command, u):
        amp.command(u, t0)
        command = np.array(u, dtype=float)
    options = IntegratorOptions(rtol=rtol, stroke_scale=stroke_scale(twin, u, is_voltage, dsys))
    N, n = dsys.N, dsys.n
    eps = EPS0 * float(twin.scene.relative_permittivity)
    eb = eps * spec.breakdown_field if spec.breakdown_field > 0 else math.inf
    imax = spec.amplifier.current_limit or math.inf
    t_abs = t0 + t_rel
    t_end = float(t_abs[-1])
    times = sorted({f.time for f in spec.faults if f.time is not None and t0 < f.time <= t_end})
    st = twin.state
    d_prev = drive_of(st.amplifier_output, spec.masks(t0, broken).unpowered)
    y = replace(y0, dissipated=0.0, work=0.0)
    a_start = dsys.activation(dsys.de_voltage(y0.q, y0.Q, d_prev))
    start_energy = ((dsys.kinetic(y0.v) if level == 'inertial' else 0.0)
                    + dsys.potential(y0.q, a_start, y0.e))
    parts, rows_amp, rows_drive, rows_rate, rows_broken = [], [], [], [], []
    events: list[Event] = []
    k, t = 0, t0
    end_code, t_event, taxel = OK, math.nan, -1
    while True:
        unpowered = spec.masks(t, broken).unpowered
        stop = min([x for x in times if x > t] + [t_end])
        piece = amp.pieces(stop)[0] if stop > t else None
        b = piece.t1 if piece is not None else t
        d0 = drive_of(piece.u0 if piece is not None else amp.output, unpowered)
        rate = drive_of(piece.rate, unpowered) if piece is not None else np.zeros(N)
        y = _jumped(dsys, y, d_prev, d0)
        j = int(np.searchsorted(t_abs, b, side='right'))
        want = t_abs[k:j]
        t_out = want if (len(want) and want[-1] == b) else np.append(want, b)
        if b <= t and not len(want):
            break
        inputs = Inputs.of(rate, t, imax, np.where(broken, math.inf, eb))
        raw, final = integrate(dsys, y, t_out, d0, code, options, inputs=inputs)
        kept = min(len(raw.t), j - k)
        if kept:
            tk = raw.t[:kept]
            parts.append(_kept(raw, kept))
            rows_amp.append(piece.at(tk) if piece is not None else np.tile(amp.output, (kept, 1)))
            rows_drive.append(d0 + np.multiply.outer(tk - t, rate))
            rows_rate.append(np.tile(rate, (kept, 1)))
            rows_broken.append(np.tile(broken, (kept, 1)))
        else:
            parts.append(_kept(raw, 0))
        k += kept
        if raw.code == BREAKDOWN:
            te, i = float(raw.event_time), int(raw.event_taxel)
            if te > final.t:
                # the state at the breakdown: this stretch again, up to it, without the event
                raw2, final = integrate(dsys, final, np.array([te]), d0, code, options,
                                        inputs=Inputs.of(rate, t, imax, np.full(N, math.inf)))
                parts.append(_kept(raw2, 0))
                if raw2.code != OK:
                    end_code, t_event = raw2.code, raw2.event_time
                    taxel = raw2.event_taxel
                    break
            amp.advance(te)
            d_prev = d0 + rate * (te - t)
            broken[i] = True
            events.append(Event(te, i + 1, 'breakdown'))
            y = _jumped(dsys, final, d_prev, d_prev, _dumped(final.Q, dsys, broken))
            t = te
            continue
        if raw.code != OK:
            end_code, t_event, taxel = raw.code, raw.event_time, raw.event_taxel
            if raw.code == PULL_IN:
                events.append(Event(float(t_event), int(taxel) + 1, 'pull_in'))
            y = final                   # the last good output (or this stretch's start)
            if y.t > amp.t:
                amp.advance(y.t)
            break
        amp.advance(b)
        d_prev = d0 + rate * (b - t)
        y, t_prev, t = final, t, b
        for f in onsets(spec.faults, t_prev, b):
            events.append(Event(b, f.taxel, f.kind))
        m = spec.masks(b, broken)
        amp.stick(m.stuck)
        y = _jumped(dsys, y, d_prev, d_prev, _dumped(y.Q, dsys, m.unpowered))
        if t >= t_end:
            break
    raw = _join(parts, N, n, end_code, t_event, taxel)
    def rows(chunks, dtype=float):
        return np.concatenate(chunks) if chunks else np.empty((0, N), dtype=dtype)
    return HardwareRun(dsys=dsys, level=level, y0=y0, raw=raw, final=y, options=options,
                       amplifier=rows(rows_amp), drive=rows(rows_drive), rate=rows(rows_rate),
                       broken=rows(rows_broken, bool), events=events,
                       memory=Memory(amp, broken, command), start_energy=start_energy)


def _dumped(Q: np.ndarray, dsys: DynamicSystem, unpowered: np.ndarray) -> np.ndarray:
    """The charges Q (N,) [C] with those of the unpowered taxels behind a resistance
    dumped (0); an ideal source's is C u and follows its drive."""
    return np.where(unpowered & (dsys.R > 0), 0.0, Q)

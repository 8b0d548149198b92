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

One :class:`Walk` does it for both callers. ``simulate`` (:func:`integrate_hardware`)
walks to every output time at once, one integration per stretch (its last stretch ends
on the last output time). ``advance`` (dea_twin/model/rig.py) walks one output time per
call (:meth:`Walk.step_to`) and keeps the walk between calls: inside a stretch the
integrator overshoots the call's end (never the stretch's: ``integrate(...,
t_stop=b)`` cuts the step reaching b as one integration of the stretch does), the state
at the call's end is interpolated in that step, and the next call goes on from its end
with its rates and factor, one memory and charge target per stretch; a breakdown found
past the last output is kept until a call passes it and then handled as one integration
handles it (integrated again from the last output before it). So N calls of advance(dt)
take the steps of one simulate over the same times.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from .amplifier import Amplifier, Piece
from .clock import initial_state
from .dynamics import DynamicSystem, DynState
from .faults import Event, onsets
from .hardware import HardwareSpec, Memory, caught_up, drive_of, initial_memory
from .integrator import (BREAKDOWN, OK, PULL_IN, Inputs, IntegratorOptions, RawTrajectory,
                         Segment, StepperMemory, charge_target, integrate, segment_state)
from .response import check_pull_in, level_code, level_of, status_of, stroke_scale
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


@dataclass
class Stretch:
    """One stretch of a :class:`Walk`: [t, b] [s] (b may be inf: the amplifier held and no
    fault ahead) with the drive d0 + rate (t' - t) (N,) [V], [V/s] of the amplifier's
    ``piece`` (None: a stretch of no length), its stepper ``inputs`` and its start ``y``
    (after the drive's jump). A chain of calls (:meth:`Walk.step_to`) keeps where its
    integrator is inside it: ``final`` (the end of the last step), ``segment`` (that step,
    when it ends past the last output), ``memory`` and ``charge_tol`` (one per stretch, as
    one integration of it has), ``last`` (the state at the last output, with the
    integrator's crossing times and next step: where a breakdown's re-integration starts,
    as in one integration of the stretch), ``broke`` (a breakdown (time, taxel) found past
    the last output) and ``done`` (the integrator is at b)."""

    t: float
    b: float
    piece: Piece | None
    d0: np.ndarray
    rate: np.ndarray
    inputs: Inputs
    y: DynState
    final: DynState | None = None
    segment: Segment | None = None
    memory: StepperMemory | None = None
    charge_tol: np.ndarray | None = None
    last: DynState | None = None
    broke: tuple[float, int] | None = None
    done: bool = False

    def drive_at(self, t: float) -> np.ndarray:
        """The drive (N,) [V] at t [s] in the stretch."""
        return self.d0 + self.rate * (t - self.t)


@dataclass
class Step:
    """What :meth:`Walk.step_to` reached: ok, the DynState ``y`` at the time asked, the
    ``drive`` (N,) [V] there, the ``amplifier`` there (a copy: the State's), ``broken``
    (N,) bool; the integrator's counts; status and message (of a failure: ``y`` None);
    ``last`` False when the walk cannot go on from here (a pull-in just past it: the next
    call starts from the twin's state and meets it, as the plain chain does)."""

    ok: bool
    y: DynState | None
    drive: np.ndarray | None
    amplifier: Amplifier | None
    broken: np.ndarray
    message: str
    status: Status = Status.INTEGRATED
    steps: int = 0
    newton: int = 0
    wall: float = 0.0
    goes_on: bool = True


class Walk:
    """The response from twin.state to the command u (N,) [V] given now, through the
    amplifier, the faults and the breakdown rule, stretch by stretch (the module
    docstring), resumable: :func:`integrate_hardware` walks it to every output time of a
    ``simulate`` at once; a chain of ``advance`` calls walks it one time per call
    (:meth:`step_to`), its integrator going on inside a stretch as one integration of it
    does (overshooting each call's end, never the stretch's), so N calls give the states of
    one simulate over the same times. The twin is not changed (its sensors neither)."""

    def __init__(self, twin, u: np.ndarray, is_voltage: bool, rtol: float):
        spec: HardwareSpec = twin.hardware
        self.spec = spec
        self.dsys = dsys = twin.clock.dynamic
        self.level = level_of(twin, rtol)
        self.code = level_code(self.level, dsys)
        check_pull_in(twin, u)
        y0 = initial_state(twin, dsys)
        t0 = y0.t
        memory = state_memory(twin)
        self.amp = caught_up(spec, memory, t0)
        self.broken = memory.broken.copy()
        command = memory.command
        if command is None or not np.array_equal(command, u):
            self.amp.command(u, t0)
            command = np.array(u, dtype=float)
        self.command = command
        self.options = IntegratorOptions(rtol=rtol,
                                         stroke_scale=stroke_scale(twin, u, is_voltage, dsys))
        eps = EPS0 * float(twin.scene.relative_permittivity)
        self.eb = eps * spec.breakdown_field if spec.breakdown_field > 0 else math.inf
        self.imax = spec.amplifier.current_limit or math.inf
        self.times = sorted({f.time for f in spec.faults if f.time is not None and t0 < f.time})
        self.y0 = y0
        self.d_prev = drive_of(twin.state.amplifier_output, spec.masks(t0, self.broken).unpowered)
        self.y = replace(y0, dissipated=0.0, work=0.0)
        a_start = dsys.activation(dsys.de_voltage(y0.q, y0.Q, self.d_prev))
        self.start_energy = ((dsys.kinetic(y0.v) if self.level == 'inertial' else 0.0)
                             + dsys.potential(y0.q, a_start, y0.e))
        self.t = t0
        self.events: list[Event] = []
        self.stretch: Stretch | None = None

    # -- the stretches (one code for simulate's walk and advance's) -------------------
    def begin(self, t_end: float) -> Stretch:
        """The stretch from now to the first change of the drive's form, at most t_end [s]
        (inf: none); the walk's state jumps to its drive."""
        spec, t, N = self.spec, self.t, self.dsys.N
        unpowered = spec.masks(t, self.broken).unpowered
        stop = min([x for x in self.times if x > t] + [t_end])
        piece = self.amp.pieces(stop)[0] if stop > t else None
        b = piece.t1 if piece is not None else t
        d0 = drive_of(piece.u0 if piece is not None else self.amp.output, unpowered)
        rate = drive_of(piece.rate, unpowered) if piece is not None else np.zeros(N)
        self.y = _jumped(self.dsys, self.y, self.d_prev, d0)
        inputs = Inputs.of(rate, t, self.imax, np.where(self.broken, math.inf, self.eb))
        return Stretch(t, b, piece, d0, rate, inputs, self.y)

    def amplifier_rows(self, s: Stretch, t: np.ndarray) -> np.ndarray:
        """u_amp (K, N) [V] at the times t (K,) of the stretch s."""
        return s.piece.at(t) if s.piece is not None else np.tile(self.amp.output, (len(t), 1))

    def reintegrate(self, s: Stretch, y: DynState, te: float):
        """(raw, the state at te): the stretch s from y to te [s] without the breakdown
        event (the state where a breakdown found inside a step happens)."""
        return integrate(self.dsys, y, np.array([te]), s.d0, self.code, self.options,
                         inputs=Inputs.of(s.rate, s.t, self.imax, np.full(self.dsys.N, math.inf)))

    def break_down(self, s: Stretch, te: float, i: int, y: DynState) -> None:
        """Taxel i (0-based) breaks down at te [s], y the state there: shorted from then on
        (an Event), its charge dumped; the walk goes on from te."""
        self.amp.advance(te)
        self.d_prev = s.drive_at(te)
        self.broken[i] = True
        self.events.append(Event(te, i + 1, 'breakdown'))
        self.y = _jumped(self.dsys, y, self.d_prev, self.d_prev,
                         _dumped(y.Q, self.dsys, self.broken))
        self.t = te
        self.stretch = None

    def break_from(self, s: Stretch, y: DynState, te: float, i: int) -> RawTrajectory | None:
        """Taxel i breaks down at te [s], reached from y: integrated on to te without the
        event when y is before it (:meth:`reintegrate`: that RawTrajectory is returned,
        else None), then :meth:`break_down`; the walk goes on from te unless that
        integration failed (its code not OK: the walk is left as it was)."""
        raw = None
        if te > y.t:
            raw, y = self.reintegrate(s, y, te)
            if raw.code != OK:
                return raw
        self.break_down(s, te, i, y)
        return raw

    def _break_from(self, s: Stretch, y: DynState, te: float, i: int, counts) -> 'Step | None':
        """:meth:`break_from` in advance's chain (its counts added): the failed Step when
        the integration to te fails, else None (the walk goes on from te)."""
        raw = self.break_from(s, y, te, i)
        if raw is None:
            return None
        _count(counts, raw)
        return self._failed(raw, counts) if raw.code != OK else None

    def finish(self, s: Stretch, y: DynState) -> None:
        """The stretch s ends at its b with the state y: the amplifier moved on, the faults
        appearing there applied (Events; a stuck channel frozen, a charge dumped)."""
        b = s.b
        self.amp.advance(b)
        self.d_prev = s.drive_at(b)
        self.y = y
        t_prev, self.t = self.t, b
        for f in onsets(self.spec.faults, t_prev, b):
            self.events.append(Event(b, f.taxel, f.kind))
        m = self.spec.masks(b, self.broken)
        self.amp.stick(m.stuck)
        self.y = _jumped(self.dsys, self.y, self.d_prev, self.d_prev,
                         _dumped(self.y.Q, self.dsys, m.unpowered))
        self.stretch = None

    def stop(self, raw: RawTrajectory, y: DynState) -> None:
        """The walk ends at y (a pull-in, a failed step): a pull-in is an Event."""
        if raw.code == PULL_IN:
            self.events.append(Event(float(raw.event_time), int(raw.event_taxel) + 1,
                                     'pull_in'))
        self.y = y
        if y.t > self.amp.t:
            self.amp.advance(y.t)

    # -- advance's chain ----------------------------------------------------------------
    def step_to(self, t1: float) -> Step:
        """Walk on to t1 [s] (after the last call's time): the state there, interpolated
        in the integrator's step when t1 is inside it (the chain of the module docstring).
        The walk's own state (the integrator's position, the amplifier at the stretch's
        start, the pending breakdown) carries to the next call."""
        counts = [0, 0, 0.0]
        dsys, n, N = self.dsys, self.dsys.n, self.dsys.N
        while True:
            s = self.stretch
            if s is None:
                s = self.stretch = self.begin(math.inf)
                s.final, s.memory = s.y, StepperMemory.new(n, N)
                s.charge_tol = charge_target(dsys, self.options.rtol, s.y.q, s.y.Q, s.d0)
            if s.broke is not None:             # a breakdown found past the last output
                te, i = s.broke
                if t1 <= te:
                    return self._row(s, self._inside(s, t1, s.last), counts)
                failed = self._break_from(s, s.last, te, i, counts)
                if failed is not None:
                    return failed
                continue
            if s.segment is not None and t1 <= (s.b if s.done else s.segment.t1):
                return self._row(s, self._inside(s, t1, s.final), counts)
            if s.done:
                self.finish(s, s.final)
                continue
            end = min(t1, s.b)
            if s.segment is not None:
                s.memory.follow(s.segment)    # go on with the last step's end and rates
            raw, final = integrate(dsys, s.final, np.array([end]), s.d0, self.code,
                                   self.options, charge_tol=s.charge_tol, overshoot=True,
                                   memory=s.memory, inputs=s.inputs, t_stop=s.b)
            _count(counts, raw)
            reached = len(raw.t) == 1
            if raw.code == BREAKDOWN:
                te, i = float(raw.event_time), int(raw.event_taxel)
                if reached:                   # past this output, inside the kept step
                    s.segment, s.broke = raw.segment, (te, i)
                    s.last = _output(raw, final.crossed, final.h)
                    if end == t1:
                        return self._row(s, s.last, counts)
                    continue
                # before it: from the last output of the stretch (or its start), with the
                # integrator's crossing times and step when it stopped, as one integration
                y = (s.y if s.last is None
                     else replace(s.last, crossed=raw.crossed, h=raw.next_step))
                failed = self._break_from(s, y, te, i, counts)
                if failed is not None:
                    return failed
                continue
            if raw.code != OK:
                if raw.code == PULL_IN and reached and raw.segment is not None:
                    # the pull-in is past this call's end, inside the last step: this state
                    # is good; the next call starts from it and meets the pull-in there
                    row = self._row(s, _output(raw, final.crossed, final.h), counts)
                    row.goes_on = False
                    return row
                self.stop(raw, final)
                return self._failed(raw, counts)
            s.segment, s.final = raw.segment, final
            seg = raw.segment
            if end == s.b or (seg is not None and
                              final.t > s.b - 0.5e-3 * (seg.t1 - seg.t0)):
                # the step reaching b is cut there (the stepper's sliver rule), as in one
                # integration of the stretch, which ends on b
                s.done, s.final = True, replace(final, t=s.b)
            if end < t1:
                continue
            s.last = _output(raw, final.crossed, final.h)
            if s.done and t1 >= s.b:
                self.finish(s, s.final)       # the faults at b act on the State at b
                return self._row(None, self.y, counts)
            return self._row(s, s.last, counts)

    def _inside(self, s: Stretch, t1: float, like: DynState) -> DynState:
        """The state at t1 [s] inside the stretch's kept step (its crossing times and next
        step those of ``like``); it becomes the stretch's last output."""
        seg = s.segment
        q, v, e, Q = segment_state(seg, min(t1, seg.t1), self.dsys.n, self.dsys.N)
        s.last = DynState(t=float(t1), q=q, v=v, e=e, Q=Q, crossed=like.crossed, h=like.h)
        return s.last

    def _row(self, s: Stretch | None, y: DynState, counts) -> Step:
        """The Step at y: inside the stretch s (its drive and amplifier output there), or
        (s None) at the walk's own state, after a stretch's end."""
        amp = self.amp.copy()
        if s is None:
            drive = drive_of(amp.output, self.spec.masks(y.t, self.broken).unpowered)
        else:
            drive = s.drive_at(y.t)
            if y.t > amp.t:
                amp.advance(y.t)
        return Step(True, y, drive, amp, self.broken.copy(),
                    f'{self.level} response through the hardware', steps=counts[0],
                    newton=counts[1], wall=counts[2])

    def _failed(self, raw: RawTrajectory, counts) -> Step:
        ok, status, message = status_of(raw, self.level, self.dsys)
        return Step(False, None, None, None, self.broken.copy(), message, status,
                    counts[0], counts[1], counts[2], goes_on=False)


def _output(raw: RawTrajectory, crossed, h: float) -> DynState:
    """The DynState of raw's one output (crossing times and next step given)."""
    return DynState(t=float(raw.t[0]), q=raw.q[0].copy(), v=raw.v[0].copy(),
                    e=raw.e[0].copy(), Q=raw.Q[0].copy(), crossed=crossed, h=h)


def _count(counts: list, raw: RawTrajectory) -> None:
    counts[0] += raw.steps
    counts[1] += raw.newton_iterations
    counts[2] += raw.wall_time


def integrate_hardware(twin, t_rel: np.ndarray, u: np.ndarray, is_voltage: bool,
                       rtol: float) -> HardwareRun:
    """The response from twin.state to the command u (N,) [V] given now, through the
    amplifier, the faults and the breakdown rule, at the output times t_rel (T,) [s]
    after now (the module docstring): a :class:`Walk` to every output time, each stretch
    one integration. The twin is not changed (its sensors neither: the caller measures)."""
    w = Walk(twin, u, is_voltage, rtol)
    dsys, N, n = w.dsys, w.dsys.N, w.dsys.n
    t_abs = w.t + t_rel
    t_end = float(t_abs[-1])
    parts, rows_amp, rows_drive, rows_rate, rows_broken = [], [], [], [], []
    k = 0
    end_code, t_event, taxel = OK, math.nan, -1
    while True:
        s = w.begin(t_end)
        b = s.b
        j = int(np.searchsorted(t_abs, b, side='right'))
        want = t_abs[k:j]
        t_out = want if (len(want) and want[-1] == b) else np.append(want, b)
        if b <= s.t and not len(want):
            break
        raw, final = integrate(dsys, s.y, t_out, s.d0, w.code, w.options, inputs=s.inputs)
        kept = min(len(raw.t), j - k)
        parts.append(_kept(raw, kept))
        if kept:
            tk = raw.t[:kept]
            rows_amp.append(w.amplifier_rows(s, tk))
            rows_drive.append(s.d0 + np.multiply.outer(tk - s.t, s.rate))
            rows_rate.append(np.tile(s.rate, (kept, 1)))
            rows_broken.append(np.tile(w.broken, (kept, 1)))
        k += kept
        if raw.code == BREAKDOWN:
            raw2 = w.break_from(s, final, float(raw.event_time), int(raw.event_taxel))
            if raw2 is not None:
                parts.append(_kept(raw2, 0))
                if raw2.code != OK:
                    end_code, t_event, taxel = raw2.code, raw2.event_time, raw2.event_taxel
                    break
            continue
        if raw.code != OK:
            end_code, t_event, taxel = raw.code, raw.event_time, raw.event_taxel
            w.stop(raw, final)            # the last good output (or this stretch's start)
            break
        w.finish(s, final)
        if w.t >= t_end:
            break
    raw = _join(parts, N, n, end_code, t_event, taxel)
    def rows(chunks, dtype=float):
        return np.concatenate(chunks) if chunks else np.empty((0, N), dtype=dtype)
    return HardwareRun(dsys=dsys, level=w.level, y0=w.y0, raw=raw, final=w.y,
                       options=w.options, amplifier=rows(rows_amp), drive=rows(rows_drive),
                       rate=rows(rows_rate), broken=rows(rows_broken, bool), events=w.events,
                       memory=Memory(w.amp, w.broken, w.command),
                       start_energy=w.start_energy)


def _dumped(Q: np.ndarray, dsys: DynamicSystem, unpowered: np.ndarray) -> np.ndarray:
    """The charges Q (N,) [C] with those of the unpowered taxels behind a resistance
    dumped (0); an ideal source's is C u and follows its drive."""
    return np.where(unpowered & (dsys.R > 0), 0.0, Q)

"""The runner: a study's chunks as tasks on ``dask.distributed``, each written as it lands.

A chunk is solved by :func:`solve_chunk` alone (a pure function of its
:class:`ChunkTask`). Every scene is a cold start (``Twin(scene)``, the assembly path of
MODEL.md Fig. 2) by default: measured (docs/BENCHMARKS.md, "Study throughput"), the cold
start from the assembled predictor is cheaper than following the neighbour, N = 3 and
N = 100 alike. The cold starts of a chunk go through :mod:`dea_twin.model.batch` where
it applies (the scenes differ only in its BATCH_KEYS, on a base scene its fast path
covers): every scene's constants built at once, one to three compiled calls per
scene, the rows to the bit those of a Twin per scene; a scene that leaves the fast
path is then solved by a Twin of its own. With ``warm_start: true`` each scene after
the first follows its neighbour by ``Twin.reconfigure``, a warm start from the
neighbour's reference (a parameter change followed continuously, as on hardware: the
choice for scenes with more than one stable state, where the path decides the
branch). Then the commands are applied in the study file's order, each warm-started
from the last (as on hardware), and the twin returns to the zero command before it
moves on. A reconfigure that fails falls back to a cold start; a scene whose
reference cannot be solved, or a command that is refused or not verified, is a row
with ``ok`` False and a ``message``, never a failed study.

The chunks are the unit of work, of retry and of output: the client writes each part
as it arrives, so a rerun skips the chunks already written, a worker killed
mid-study costs only the chunk it held (the scheduler re-runs it; ``retries``
re-runs a chunk that raised), and the result does not depend on scheduling.
"""

from __future__ import annotations

import os
import sys
import time
import uuid
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from ..model import batch
from ..model.command import Command
from ..model.errors import CommandError, DeaTwinError, EquilibriumError, SceneError
from ..model.scene import Scene
from ..model.text import one_line
from ..model.twin import Twin
from . import output
from .errors import StudyError
from .sampling import (Samples, chunks as make_chunks, default_chunk_size, draw, overrides_of,
                       tour)
from .spec import Study

RETRIES = 3
CONNECT_TIMEOUT = 10.0         # s to reach a --scheduler before giving up (one line, exit 2)
# With the default workers (None), a study estimated (serial_seconds) at most this
# long runs in this process, without a cluster: a LocalCluster of 2 costs ~3 s to start
# and stop on a quiet 2-core machine (measured: start 1.5 s, the workers' first import
# of dea_twin 1.1 s, close 0.5 s), more than such a study takes on its own.
IN_PROCESS_SECONDS = 3.0
PER_SCENE_S, PER_TAXEL_S = 0.47e-3, 0.032e-3
BATCH_SCENE_S, BATCH_TAXEL_S = 25e-6, 10e-6
# Part files per results directory, at most: a chunk size of 1 on a 1e6-scene study
# would write a million files (and a task each, ~1 ms of scheduler time apiece).
MAX_CHUNKS = 100_000


@dataclass(frozen=True)
class ChunkTask:
    """One chunk: what a worker needs, as plain data.

    scenes: (m,) scene indices; values: key -> (m,) or (m, size); unit: (m, d) their
    coordinates (sampling.Samples.unit) when the chunk is warm-started (walked along
    sampling.tour), else None (cold starts do not depend on the order).
    """

    index: int
    scene_params: Mapping[str, Any]
    layout: output.Layout
    scenes: np.ndarray
    values: Mapping[str, np.ndarray]
    unit: np.ndarray | None = None     # (m, d) coordinates of the scenes, for a warm tour
    batched: bool = True               # cold starts through dea_twin.model.batch where it applies


@dataclass(frozen=True)
class RunReport:
    """What a run did. computed / skipped: chunk indices; elapsed [s]."""

    directory: str
    scenes: int
    chunks: int
    chunk_size: int
    computed: tuple[int, ...]
    skipped: tuple[int, ...]
    rows: int
    rows_ok: int
    elapsed: float
    workers: int | None = None
    scheduler: str | None = None
    status: int = 0                    # 0: every chunk written; 1: stopped by max_chunks
    message: str = field(default='')
    # chunk -> why its part failed its check on resume (corrupt, a copy): computed again
    recomputed: Mapping[int, str] = field(default_factory=dict)


def _move(twin: Twin | None, base: Scene, overrides: dict) -> tuple[Twin | None, Any, str]:
    """The twin at the reference of ``base.replace(**overrides)``, or (None, stats, why).

    Warm from ``twin`` (reconfigure) when there is one, else, or when that fails, a
    cold start. ``stats``: the failed reference solve (iterations, residual) or None.
    """
    if twin is not None:
        try:
            twin.reconfigure(**overrides)
            return twin, None, ''
        except DeaTwinError:
            pass                          # the twin is left as it was
    try:
        return Twin(base.replace(**overrides)), None, ''
    except EquilibriumError as e:
        return None, e.result, f'reference state not solved: {e}'
    except SceneError as e:  # a rule that the up-front checks of the draws do not know
        return None, None, f'scene refused: {e}'


def solve_chunk(task: ChunkTask):
    """Solve every scene and command of a chunk; returns its pyarrow Table."""
    layout = task.layout
    base = Scene.from_params(task.scene_params)
    rows = output.ChunkRows(layout, len(task.scenes))
    zero = [0.0] * layout.n
    warm: Twin | None = None
    walk = (tour(task.unit) if task.unit is not None
            else _batched(task, base, rows) if task.batched else range(len(task.scenes)))
    for step, j in enumerate(walk):
        s = task.scenes[j]
        row = {k: v[j] for k, v in task.values.items()}
        twin, stats, why = _move(warm, base, overrides_of(layout.variables, row))
        if twin is not None and layout.warm_start:
            warm = twin
        for c, cmd in enumerate(layout.commands):
            state = None
            if twin is not None:
                try:
                    state = twin.update(**cmd.kwargs())
                except CommandError as e:     # e.g. a voltage above this scene's max_voltage
                    state, why = None, f'command refused: {e}'
            rows.add(int(s), row, c, state, stats, why)
        if (twin is not None and layout.warm_start and step + 1 < len(task.scenes)
                and np.any(twin.state.activation)):
            twin.update(activation=zero)     # back to the reference before the next scene
    return rows.table()


def _batched(task: ChunkTask, base: Scene, rows: output.ChunkRows) -> list[int]:
    """The rows of a chunk of cold starts that :func:`dea_twin.model.batch.cold_starts`
    answers, put in ``rows``; returns the scenes (positions in the chunk) left to solve
    one by one (every one when the batch does not apply: another key varies, a feature
    the batch leaves out, a command the base scene refuses, values that are not numbers)."""
    layout = task.layout
    every = list(range(len(task.scenes)))
    if not every or batch.unsupported(base, [v.key for v in layout.variables]):
        return every
    try:
        commands = [Command.of(base, **c.kwargs(), static=True) for c in layout.commands]
        values = {k: np.asarray(v, dtype=float) for k, v in task.values.items()}
    except (CommandError, TypeError, ValueError):
        return every
    found = batch.cold_starts(base, values, commands)
    physical = 'physical' in layout.outputs
    for j in np.flatnonzero(found.solved):
        row = {k: v[j] for k, v in task.values.items()}
        for c, out in enumerate(found.outputs):
            rows.put(int(task.scenes[j]), row, c, int(out.iterations[j]),
                     float(out.residual[j]),
                     physical=bool(out.physical[j]) if physical else None,
                     outputs={o: getattr(out, o)[j] for o in rows.arrays})
    return [int(j) for j in np.flatnonzero(~found.solved)]


@dataclass(frozen=True)
class Plan:
    """A study cut into chunks: samples, chunk size and each chunk's scenes (solve order)."""

    study: Study
    samples: Samples
    chunk_size: int
    chunks: tuple[np.ndarray, ...]
    batched: bool = True

    def task(self, index: int) -> ChunkTask:
        scenes = self.chunks[index]
        return ChunkTask(index=index, scene_params=self.study.scene_params,
                         layout=output.Layout.of(self.study), scenes=scenes,
                         values={k: v[scenes] for k, v in self.samples.values.items()},
                         unit=self.samples.unit[scenes] if self.study.warm_start else None,
                         batched=self.batched)


def plan(study: Study, chunk_size: int | None = None, batched: bool = True) -> Plan:
    """Draw the scenes and cut them into chunks (StudyError on a bad draw, or on more
    than MAX_CHUNKS chunks). batched False: every cold start one by one (a Twin per
    scene; the same rows, slower: for the benchmark's comparison)."""
    k = chunk_size or study.chunk_size or default_chunk_size(study)
    if k < 1:
        raise StudyError(f'chunk size {k} must be >= 1')
    count = -(-study.scenes // k)
    if count > MAX_CHUNKS:
        raise StudyError(f'chunk size {k}: {count} chunks of the {study.scenes} scenes, more '
                         f'than {MAX_CHUNKS} part files; use a chunk size of at least '
                         f'{-(-study.scenes // MAX_CHUNKS)}')
    samples = draw(study)
    return Plan(study, samples, k, make_chunks(samples, k), batched)


def local_cluster(workers: int):
    """A LocalCluster of ``workers`` processes, 1 thread each, on 127.0.0.1 only: the
    scheduler, nannies and workers listen on loopback, the dashboard is off (the
    scheduler's and workers' HTTP endpoints bind to 127.0.0.1, a free port)."""
    import logging

    from distributed import LocalCluster
    return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                        host='127.0.0.1', dashboard_address=None, worker_dashboard_address=None,
                        scheduler_kwargs={'dashboard_address': '127.0.0.1:0'},
                        silence_logs=logging.ERROR)


def run_study(study: Study, directory: str, *, workers: int | None = None,
              scheduler: str | None = None, client=None, chunk_size: int | None = None,
              progress: bool = True, max_chunks: int | None = None,
              retries: int = RETRIES, batched: bool = True) -> RunReport:
    """Run a study into ``directory`` (resumable); returns a :class:`RunReport`.

    workers: LocalCluster size (default: one per core, or this process alone when the
    study is estimated to take at most IN_PROCESS_SECONDS); 0 runs the chunks in this
    process, without Dask. A cluster of our own starts in a thread while this process
    solves the first chunks (see _run_booting). scheduler: address of a running Dask
    scheduler (its workers need dea_twin installed). client: an existing distributed.Client (tests,
    benchmarks). chunk_size: scenes per chunk (default: the study file's, else the
    earlier run's in ``directory``, else ``default_chunk_size``). max_chunks: compute at
    most this many chunks, then stop (resumable). A chunk that still fails after
    ``retries`` (or whose workers keep dying) raises StudyError; the parts written stay.
    batched: cold starts through :mod:`dea_twin.model.batch` where it applies (False:
    one Twin per scene; the same rows).
    """
    t0 = time.perf_counter()
    if chunk_size is None and study.chunk_size is None:
        chunk_size = output.written_chunk_size(directory, study)   # resume as cut before
    p = plan(study, chunk_size, batched)
    meta = output.study_metadata(study, p.chunk_size, len(p.chunks))
    done, bad = output.prepare(directory, study, p.chunk_size, p.chunks)
    pending = [i for i in range(len(p.chunks)) if i not in done]
    stopped = max_chunks is not None and len(pending) > max_chunks
    if stopped:
        pending = pending[:max_chunks]
    bar = _progress(progress, sum(len(p.chunks[i]) for i in pending), study)
    small = serial_seconds(sum(len(p.chunks[i]) for i in pending), study.n,
                           batched and takes_batch(study)) <= IN_PROCESS_SECONDS
    local = scheduler is None and client is None and (workers == 0 or workers is None and small)
    computed: list[int] = []
    n_workers = None
    try:
        if pending and local:
            computed = _run_here(p, pending, directory, meta, bar)
        elif pending and client is not None:
            n_workers = len(client.scheduler_info().get('workers', {}))
            computed = _run_on(client, p, pending, directory, meta, retries, bar)
        elif pending:
            computed, n_workers = _run_booting(p, pending, directory, meta, retries, bar,
                                               workers, scheduler)
    finally:
        bar.close()
    rows, rows_ok = _count(directory, len(p.chunks))
    return RunReport(directory=directory, scenes=study.scenes, chunks=len(p.chunks),
                     chunk_size=p.chunk_size, computed=tuple(sorted(computed)),
                     skipped=tuple(sorted(done)), rows=rows, rows_ok=rows_ok,
                     elapsed=time.perf_counter() - t0, workers=n_workers, scheduler=scheduler,
                     status=1 if stopped else 0,
                     message=(f'stopped after {max_chunks} chunks (rerun to resume)'
                              if stopped else ''), recomputed=bad)


def serial_seconds(scenes: int, n: int, batched: bool = False) -> float:
    """Rough time [s] of ``scenes`` cold-start scenes of N = n taxels in one process:
    PER_SCENE_S + n PER_TAXEL_S each one by one (the chunk rates of docs/BENCHMARKS.md,
    0.57 ms per scene at N = 3 and 3.7 ms at N = 100, fitted by a line), BATCH_SCENE_S
    + n BATCH_TAXEL_S batched (dea_twin.model.batch: 56 us and 1.04 ms, measured the
    same way)."""
    if batched:
        return scenes * (BATCH_SCENE_S + n * BATCH_TAXEL_S)
    return scenes * (PER_SCENE_S + n * PER_TAXEL_S)


def takes_batch(study: Study) -> bool:
    """The study's cold starts go through :mod:`dea_twin.model.batch` (a scene that leaves
    its fast path still goes one by one)."""
    return not study.warm_start and not batch.unsupported(study.scene,
                                                          [v.key for v in study.variables])


def _run_here(p: Plan, pending: list[int], directory: str, meta: dict, bar,
              until=None) -> list[int]:
    """Solve and write the pending chunks in this process, in order, until ``until()``
    is true (checked between chunks); returns the chunks written (removed from
    ``pending``)."""
    computed = []
    while pending and not (until is not None and until()):
        i = pending.pop(0)
        output.write_part(directory, i, solve_chunk(p.task(i)), meta)
        computed.append(i)
        bar.update(len(p.chunks[i]))
    return computed


def _run_booting(p: Plan, pending: list[int], directory: str, meta: dict, retries: int, bar,
                 workers: int | None, scheduler: str | None) -> tuple[list[int], int]:
    """Start a cluster of our own (or connect to ``scheduler``) in a thread, solving
    chunks in this process meanwhile; the chunks left go to the cluster once it is up.

    The start is the cost this hides: a LocalCluster's worker processes each import
    dea_twin and numba (~2.5 s on a quiet 2-core machine, measured; ~10 s under load),
    and this process would wait idle for it. It stops solving at the first chunk end
    after the cluster is up (a chunk: ~0.4 s at N = 3). Returns (computed, workers)."""
    from concurrent.futures import ThreadPoolExecutor
    pending = list(pending)
    pool = ThreadPoolExecutor(1, thread_name_prefix='dea-twin-cluster-start')
    boot = pool.submit(_connect, workers, scheduler)
    pool.shutdown(wait=False)
    try:
        computed = _run_here(p, pending, directory, meta, bar, until=boot.done)
        c, cluster = boot.result()          # StudyError when it could not start
    except BaseException:
        _close(*_when_up(boot))             # never leave a cluster running behind us
        raise
    try:
        n_workers = len(c.scheduler_info().get('workers', {}))
        if pending:
            computed += _run_on(c, p, pending, directory, meta, retries, bar)
    finally:
        _close(c, cluster)
    return computed, n_workers


def _when_up(boot) -> tuple[Any, Any]:
    """(client, cluster) of a start that may still be under way, (None, None) if it failed."""
    try:
        return boot.result()
    except BaseException:
        return None, None


def _connect(workers: int | None, scheduler: str | None) -> tuple[Any, Any]:
    """(client, cluster): a client on ``scheduler``, or on a new LocalCluster (cluster
    None for a scheduler); StudyError when it cannot connect."""
    from distributed import Client
    cluster = None
    try:
        if scheduler is None:
            cluster = local_cluster(workers or os.cpu_count() or 1)
        own = (Client(scheduler, timeout=CONNECT_TIMEOUT) if scheduler is not None
               else Client(cluster))
    except (OSError, ValueError, TypeError, RuntimeError) as e:   # refused, timed out, bad address,
        # or a nanny that failed to start its worker
        _close(None, cluster)
        where = f'the Dask scheduler {scheduler!r}' if scheduler is not None else 'the cluster'
        raise StudyError(f"cannot connect to {where}: {one_line(e, 200)}"
                         ) from None
    return own, cluster


def _close(client, cluster) -> None:
    """Close our client, then our cluster (either may be None)."""
    try:
        if client is not None:
            client.close()
    finally:
        if cluster is not None:
            cluster.close()


def _run_on(client, p: Plan, pending: list[int], directory: str, meta: dict, retries: int,
            bar) -> list[int]:
    """Submit the pending chunks, write each part as it completes; returns their indices."""
    from distributed import as_completed
    token = uuid.uuid4().hex[:8]
    futures = {}
    for i in pending:
        fut = client.submit(solve_chunk, p.task(i), key=f'dea-twin-chunk-{i:05d}-{token}',
                            retries=retries, pure=False)
        futures[fut] = i
    computed = []
    try:
        for fut in as_completed(list(futures)):
            i = futures[fut]
            try:
                table = fut.result()
            except Exception as e:             # after the retries, or KilledWorker
                raise StudyError(f'chunk {i} failed on the cluster: {type(e).__name__}: '
                                 f"{' '.join(str(e).split())} (the chunks written so far are "
                                 'kept: rerun to resume)') from e
            output.write_part(directory, i, table, meta)
            computed.append(i)
            bar.update(len(p.chunks[i]))
            fut.release()
    except BaseException:
        client.cancel(list(futures))
        raise
    return computed


def _count(directory: str, chunks: int) -> tuple[int, int]:
    """(rows, rows with ok) over this plan's parts written so far (their ok column only;
    a part of another chunk count, or not a regular file, is not read)."""
    import pyarrow.parquet as pq
    rows = ok = 0
    for index, path in output.parts(directory).items():
        if index >= chunks or output.regular_size(path, 'part file') is None:
            continue
        try:
            t = pq.read_table(path, columns=['ok'])
        except (OSError, ValueError) as e:     # pyarrow's errors are both
            raise StudyError(f"'{path}' is not a readable part file "
                             f"({one_line(e, 200)})") from None
        rows += t.num_rows
        ok += int(np.count_nonzero(t.column('ok').to_numpy(zero_copy_only=False)))
    return rows, ok


def _progress(enabled: bool, total: int, study: Study):
    from tqdm import tqdm
    return tqdm(total=total, unit='scene', desc=os.path.basename(study.path),
                disable=(None if enabled else True), file=sys.stderr, smoothing=0.1)

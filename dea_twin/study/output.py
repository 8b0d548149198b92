"""The output of a study: Parquet files of one row per scene and command (pyarrow).

A results directory holds ``study.json`` (the manifest: the study's digest, chunk
size and counts) and one ``part-XXXXX.parquet`` per chunk, each written atomically
(a temporary file in the same directory, then ``os.replace``), so a part that exists
is complete. Columns, in order:

* ``scene``: the scene's index in the study (``g * samples + j``, dea_twin/study/sampling.py);
* one column per scalar variable (its key), ``key_i`` (i from 1) per taxel (junction);
* ``command``: the command's index in the study file;
* the outputs: ``stroke_i`` [m], ``G_x_i``, ``G_y_i`` [m], ``theta_i`` [rad],
  ``capacitance_i`` [F] (NaN where the state is not ``ok``), ``ok``, ``physical``
  (null where not ``ok``), ``iterations`` (Newton iterations of the solve) and
  ``residual`` [N];
* ``message``: why a row is not ``ok`` (the solver's message, the refused command or
  the failed reference state), null where it is.

``study.json`` also keeps, once, the study file as written, the base scene's values,
the command labels and the variable columns. Every part's schema metadata carries
what it is (the study's digest, seed, method, the chunk index and count, the package
versions of the run) and ``data_sha256``: a digest of its columns and of that
metadata (:func:`content_digest`). A resume re-reads every part and recomputes one
that is unreadable, whose digest does not match (bytes flipped behind an intact
footer), or that holds other scenes than the plan puts in its chunk (a copy of
another part); the summary refuses such a part with one line. Only regular files are
read (a FIFO in place of ``study.json`` or a part would block the reader forever).
"""

from __future__ import annotations

import contextlib
import glob
import hashlib
import json
import os
import platform
import re
import secrets
import stat
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from ..model.text import one_line, shown
from .errors import StudyError
from .spec import CommandPattern, Study, Variable

MANIFEST = 'study.json'
PART = 'part-{:05d}.parquet'
PART_RE = re.compile(r'^part-(\d{5,})\.parquet$')
META_PREFIX = 'dea_twin.'
FORMAT = '2'                   # parts with data_sha256; format 1 (no key) carried the study text
DIGEST = 'data_sha256'
# study.json holds the study file (<= 1 MiB, the YAML reader's cap) and the base
# scene's values (a scene file of <= 1 MiB plus the study's `set`): 16 MiB is ample.
MAX_MANIFEST_BYTES = 16 << 20
# A part of m rows and c columns is ~8 c m bytes of Parquet (measured: 667 rows x 20
# columns, 75 kB); a file far bigger than that is not one of ours and is not read.
PART_ROW_BYTES, PART_SLACK_BYTES = 4096, 8 << 20
VERSIONED = ('dea_twin', 'numpy', 'scipy', 'numba', 'dask', 'distributed', 'pyarrow')


@dataclass(frozen=True)
class Layout:
    """What a chunk needs to build its rows (picklable, sent to every worker)."""

    n: int
    variables: tuple[Variable, ...]
    commands: tuple[CommandPattern, ...]
    outputs: tuple[str, ...]
    warm_start: bool = False

    @classmethod
    def of(cls, study: Study) -> 'Layout':
        return cls(study.n, study.variables, study.commands, study.outputs, study.warm_start)

    def output_columns(self) -> list[str]:
        n, cols = range(1, self.n + 1), []
        for o in self.outputs:
            if o == 'G':
                cols += [f'G_x_{i}' for i in n] + [f'G_y_{i}' for i in n]
            elif o in ('stroke', 'theta', 'capacitance'):
                cols += [f'{o}_{i}' for i in n]
            else:
                cols.append(o)
        return cols + ['message']

    def variable_columns(self) -> list[str]:
        return [c for v in self.variables for c in v.columns]

    def columns(self) -> list[str]:
        return ['scene', *self.variable_columns(), 'command', *self.output_columns()]


class ChunkRows:
    """The rows of one chunk, filled scene by scene and command by command."""

    PER_TAXEL = {'stroke': 'stroke', 'theta': 'theta', 'capacitance': 'capacitance'}

    def __init__(self, layout: Layout, scenes: int):
        self.layout = layout
        m = scenes * len(layout.commands)
        n = layout.n
        self.m, self.k = m, 0
        self.scene = np.zeros(m, np.int64)
        self.command = np.zeros(m, np.int32)
        self.variables: dict[str, list] = {v.key: [] for v in layout.variables}
        self.arrays = {o: np.full((m, 2 * n if o == 'G' else n), np.nan)
                       for o in ('stroke', 'G', 'theta', 'capacitance') if o in layout.outputs}
        self.ok = np.zeros(m, bool)
        self.physical: list[bool | None] = [None] * m
        self.iterations: list[int | None] = [None] * m
        self.residual = np.full(m, np.nan)
        self.message: list[str | None] = [None] * m

    def add(self, scene: int, values: dict[str, Any], command: int, state=None,
            stats=None, message: str | None = None) -> None:
        """One row. ``state``: the dea_twin.State solved (None when none was, e.g. the
        reference failed); ``stats``: a SolveResult-like object with ``iterations`` and
        ``residual`` for a failed reference; ``message``: why there is no state."""
        src = state if state is not None else stats
        its, res = (None, np.nan) if src is None else (int(src.iterations), float(src.residual))
        if state is None or not state.ok:
            self.put(scene, values, command, its, res,
                     message=message if state is None else str(state.message))
            return
        physical = bool(state.physical) if 'physical' in self.layout.outputs else None
        self.put(scene, values, command, its, res, physical=physical,
                 outputs={o: getattr(state, o) for o in self.arrays})

    def put(self, scene: int, values: dict[str, Any], command: int, iterations: int | None,
            residual: float, *, message: str | None = None, physical: bool | None = None,
            outputs: dict[str, np.ndarray] | None = None) -> None:
        """One row from its values: ``outputs`` (a verified state's: stroke, theta,
        capacitance (N,), G (N, 2), those of the layout) makes it ``ok``, with
        ``physical`` (None unless asked for); without them ``message`` says why not."""
        k = self.k
        self.k += 1
        self.scene[k], self.command[k] = scene, command
        for key, lst in self.variables.items():
            lst.append(values[key])
        self.iterations[k] = iterations
        self.residual[k] = residual
        if outputs is None:
            self.message[k] = message
            return
        self.ok[k] = True
        self.physical[k] = physical
        for o, arr in self.arrays.items():
            if o == 'G':
                g = np.asarray(outputs['G'])
                arr[k] = np.concatenate([g[:, 0], g[:, 1]])
            else:
                arr[k] = np.asarray(outputs[o])

    def table(self):
        """The pyarrow Table of the rows, sorted by (scene, command)."""
        import pyarrow as pa
        if self.k != self.m:
            raise RuntimeError(f'chunk has {self.k} of {self.m} rows')
        cols: dict[str, Any] = {'scene': pa.array(self.scene, pa.int64())}
        for v in self.layout.variables:
            vals = self.variables[v.key]
            if v.per_taxel:
                mat = np.asarray(vals, dtype=float)
                for i, name in enumerate(v.columns):
                    cols[name] = pa.array(mat[:, i], pa.float64())
            else:
                cols[v.key] = pa.array([x.item() if isinstance(x, np.generic) else x
                                        for x in vals])
        cols['command'] = pa.array(self.command, pa.int32())
        names = iter(self.layout.output_columns())
        for o in self.layout.outputs:
            if o in self.arrays:
                for j in range(self.arrays[o].shape[1]):
                    cols[next(names)] = pa.array(self.arrays[o][:, j], pa.float64())
            elif o == 'ok':
                cols[next(names)] = pa.array(self.ok, pa.bool_())
            elif o == 'physical':
                cols[next(names)] = pa.array(self.physical, pa.bool_())
            elif o == 'iterations':
                cols[next(names)] = pa.array(self.iterations, pa.int32())
            elif o == 'residual':
                cols[next(names)] = pa.array(self.residual, pa.float64())
        cols[next(names)] = pa.array(self.message, pa.string())
        t = pa.table(cols)
        return t.sort_by([('scene', 'ascending'), ('command', 'ascending')])


def versions() -> dict[str, str]:
    """Versions of Python and of the packages that compute or store the results."""
    from importlib import metadata
    out = {'python': platform.python_version()}
    for name in VERSIONED:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = 'not installed'
    return out


def study_metadata(study: Study, chunk_size: int, chunks: int) -> dict[str, str]:
    """The metadata every part carries (without its chunk index and digest): what it is,
    in O(1) bytes; the study text and the scene live once, in study.json."""
    return {
        'format': FORMAT,
        'study_file': study.path,
        'study_sha256': study.digest,
        'scene_file': study.scene_path,
        'seed': str(study.seed),
        'method': study.method,
        'samples': str(study.samples),
        'scenes': str(study.scenes),
        'chunk_size': str(chunk_size),
        'chunks': str(chunks),
        'versions': json.dumps(versions(), sort_keys=True),
    }


def manifest_of(study: Study, chunk_size: int, chunks: int) -> dict[str, Any]:
    """study.json: the run's identity (digest, chunking) and, once, the study itself."""
    return {'format': int(FORMAT), 'study_sha256': study.digest, 'study_file': study.path,
            'chunk_size': chunk_size, 'chunks': chunks, 'scenes': study.scenes,
            'scene_file': study.scene_path, 'commands': [str(c) for c in study.commands],
            'variables': Layout.of(study).variable_columns(), 'study': study.text,
            'scene': study.scene_params}


def _encode(meta: Mapping[str, str]) -> dict[bytes, bytes]:
    return {(META_PREFIX + k).encode(): v.encode() for k, v in meta.items()}


def decode(raw: Mapping[bytes, bytes] | None) -> dict[str, str]:
    """The dea_twin.* entries of a Parquet schema's metadata, prefix dropped (bytes that
    are not UTF-8 are replaced, so a damaged entry fails the digest, not the reader)."""
    out = {}
    for k, v in (raw or {}).items():
        k = k.decode('utf-8', 'replace')
        if k.startswith(META_PREFIX):
            out[k[len(META_PREFIX):]] = v.decode('utf-8', 'replace')
    return out


def content_digest(table, meta: Mapping[str, str]) -> str:
    """sha256 of a part's columns (names, types, nulls, values) and of its dea_twin.*
    metadata except the digest itself: the same for the table written and the table
    Parquet reads back (whatever its chunking), different when a byte of either changes.

    Numbers without nulls are hashed from Arrow's own buffers (no copy): ~10 us a
    column, where converting every column (is_null, fill_null, to_numpy) took ~0.6 ms,
    0.4 s for the 700 columns of an N = 100 part (measured, machine under load)."""
    import pyarrow as pa
    h = hashlib.sha256(json.dumps([sorted((k, v) for k, v in meta.items() if k != DIGEST),
                                   table.column_names, [str(t) for t in table.schema.types],
                                   table.num_rows]).encode())
    for col in table.columns:
        t, nulls = col.type, col.null_count
        h.update(b'|%d|' % nulls)
        if nulls:
            h.update(np.packbits(col.is_null().to_numpy()).tobytes())
        if (pa.types.is_integer(t) or pa.types.is_floating(t)) and not nulls:
            for chunk in col.chunks:
                h.update(chunk.to_numpy(zero_copy_only=True))
        elif pa.types.is_integer(t) or pa.types.is_floating(t) or pa.types.is_boolean(t):
            h.update(np.ascontiguousarray(col.fill_null(False if pa.types.is_boolean(t) else 0)
                                          .to_numpy()).tobytes())
        else:                                  # text, or a type no part of ours has
            h.update(json.dumps(col.to_pylist(), default=str).encode())
    return h.hexdigest()


def part_path(directory: str, index: int) -> str:
    return os.path.join(directory, PART.format(index))


def regular_size(path: str, what: str) -> int | None:
    """Size [bytes] of a regular file, None when nothing is there; StudyError for
    anything else (a FIFO blocks its reader forever, a device streams without end)."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return None
    except OSError as e:
        raise StudyError(f"{what} '{path}': {e.strerror}") from None
    if not stat.S_ISREG(st.st_mode):
        kind = ('a directory' if stat.S_ISDIR(st.st_mode) else 'a FIFO' if
                stat.S_ISFIFO(st.st_mode) else 'a socket' if stat.S_ISSOCK(st.st_mode) else
                'a device' if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode) else
                'not a file')
        raise StudyError(f"{what} '{path}' is {kind}, not a regular file: a results "
                         'directory holds only files dea-twin wrote (move it away, or write '
                         'to a new directory)')
    return st.st_size


def atomic_write(path: str, write) -> None:
    """``write(f)`` into a new temporary file next to ``path`` (O_EXCL | O_NOFOLLOW, so
    never into a FIFO or a symlink planted there; mode 0666 less the umask, as open()
    gives), fsync, then rename over ``path``."""
    directory, name = os.path.split(path)
    tmp = os.path.join(directory, f'.{name}.{os.getpid()}.{secrets.token_hex(4)}.tmp')
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, 'O_NOFOLLOW', 0),
                 0o666)
    try:
        with os.fdopen(fd, 'wb') as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def write_part(directory: str, index: int, table, meta: Mapping[str, str]) -> str:
    """Write chunk ``index`` atomically (temp file + rename), its content digest in its
    metadata; returns its path."""
    import pyarrow.parquet as pq
    path = part_path(directory, index)
    full = {**meta, 'chunk': str(index)}
    full[DIGEST] = content_digest(table, full)
    table = table.replace_schema_metadata(_encode(full))
    try:
        regular_size(path, 'part file')
        atomic_write(path, lambda f: pq.write_table(table, f))
    except OSError as e:                    # disk full, folder gone: the parts so far stay
        raise StudyError(f"cannot write '{path}': {e.strerror or e} (the chunks written so "
                         'far are kept: rerun to resume)') from None
    return path


def parts(directory: str) -> dict[int, str]:
    """chunk index -> path of every part file in the directory (names as PART writes
    them: 'part-000001.parquet' is not chunk 1's)."""
    out = {}
    for p in glob.glob(os.path.join(glob.escape(directory), 'part-*.parquet')):
        m = PART_RE.match(os.path.basename(p))
        if m and os.path.basename(p) == PART.format(int(m.group(1))):
            out[int(m.group(1))] = p
    return dict(sorted(out.items()))


def read_manifest(directory: str) -> dict[str, Any] | None:
    """study.json of ``directory`` (None when there is none); StudyError when it is not
    a regular file, is too big, or is not a JSON object."""
    path = os.path.join(directory, MANIFEST)
    size = regular_size(path, 'study manifest')
    if size is None:
        return None
    if size > MAX_MANIFEST_BYTES:
        raise StudyError(f"'{path}' is not a study manifest: {size} bytes, more than "
                         f'{MAX_MANIFEST_BYTES}')
    try:
        with open(path, 'rb') as f:
            old = json.loads(f.read(MAX_MANIFEST_BYTES + 1))
    except (OSError, ValueError, RecursionError) as e:
        raise StudyError(f"'{path}' is not a study manifest: "
                         f"{one_line(e, 200)}") from None
    if not isinstance(old, dict):
        raise StudyError(f"'{path}' is not a study manifest (not a JSON object)")
    return old


def written_chunk_size(directory: str, study: Study) -> int | None:
    """The chunk size of this study's earlier run into ``directory``, if there was one."""
    try:
        old = read_manifest(directory)
    except StudyError:
        return None                         # prepare() says what is wrong with it
    if old is not None and old.get('study_sha256') == study.digest:
        k = old.get('chunk_size')
        return k if isinstance(k, int) and not isinstance(k, bool) and k >= 1 else None
    return None


def _max_part_bytes(rows: int) -> int:
    return PART_SLACK_BYTES + PART_ROW_BYTES * rows


def check_part(path: str, index: int, scenes: np.ndarray, commands: int,
               study: Study) -> str | None:
    """Why the part at ``path`` is not chunk ``index`` of ``study`` as the plan cuts it
    (scenes: the chunk's scene indices; commands: per scene), or None when it is.

    Read whole and checked by content: its digest, its chunk index, its scenes and
    commands. StudyError when it is not a regular file or is another study's (a
    verified part, or a format-1 one, of another digest): never recomputed over."""
    import pyarrow.parquet as pq
    rows = len(scenes) * commands
    size = regular_size(path, 'part file')
    if size is None:
        return 'gone'
    if size > _max_part_bytes(rows):
        return f'{size} bytes, more than a part of {rows} rows can be'
    try:
        table = pq.read_table(path)
        meta = decode(table.schema.metadata)
        intact = meta.get(DIGEST) == content_digest(table, meta)
    except Exception as e:      # pyarrow raises OSError, ArrowException, and others on bad bytes
        return f"unreadable ({type(e).__name__}: {' '.join(str(e).split())[:120]})"
    old = meta.get('format') is None and DIGEST not in meta
    if (intact or old) and meta.get('study_sha256') != study.digest:
        raise StudyError(f"'{path}' belongs to another study (sha256 "
                         f"{str(meta.get('study_sha256', '?'))[:12]}, this one "
                         f'{study.digest[:12]}): write to a new directory')
    if old:
        return 'written by an older dea_twin, without a content digest'
    if not intact:
        return 'its content does not match its digest (corrupted)'
    if meta.get('chunk') != str(index):
        return f"it holds chunk {shown(meta.get('chunk'))}, not {index} (a copy of another part)"
    want_scene = np.repeat(np.sort(np.asarray(scenes, np.int64)), commands)
    want_command = np.tile(np.arange(commands), len(scenes))
    names = table.column_names
    if 'scene' not in names or 'command' not in names or table.num_rows != rows or not (
            np.array_equal(table.column('scene').to_numpy(), want_scene)
            and np.array_equal(table.column('command').to_numpy(), want_command)):
        return 'it holds other scenes or commands than the plan puts in this chunk'
    return None


def prepare(directory: str, study: Study, chunk_size: int,
            chunks: Sequence[np.ndarray]) -> tuple[set[int], dict[int, str]]:
    """Create or re-open a results directory; returns (the chunks already written and
    verified, {chunk: why} of the parts that failed their check and are computed again).

    chunks: each chunk's scene indices (the plan). A directory that holds another
    study's results (another digest, or the same study cut into other chunks) is
    refused with StudyError, never mixed.
    """
    if os.path.exists(directory) and not os.path.isdir(directory):
        raise StudyError(f"output '{directory}' exists and is not a directory")
    try:
        os.makedirs(directory, exist_ok=True)
    except OSError as e:
        raise StudyError(f"cannot create the output directory '{directory}': "
                         f'{e.strerror}') from None
    manifest = os.path.join(directory, MANIFEST)
    old = read_manifest(directory)
    if old is not None:
        if old.get('study_sha256') != study.digest:
            raise StudyError(f"output '{directory}' holds the results of another study "
                             f"('{shown(old.get('study_file'))}', sha256 "
                             f"{str(old.get('study_sha256'))[:12]}; this one: "
                             f'{study.digest[:12]}): the study or its scene has changed; '
                             'write to a new directory')
        if old.get('chunk_size') != chunk_size:
            raise StudyError(f"output '{directory}' was cut into chunks of "
                             f"{shown(old.get('chunk_size'))} scenes, not {chunk_size}: resume "
                             f"with --chunk-size {shown(old.get('chunk_size'))} or write to a "
                             'new directory')
    else:
        text = json.dumps(manifest_of(study, chunk_size, len(chunks)), indent=1).encode()
        try:
            atomic_write(manifest, lambda f: f.write(text))
        except OSError as e:
            raise StudyError(f"cannot write '{manifest}': {e.strerror or e}") from None
    done, bad = set(), {}
    commands = len(study.commands)
    for index, path in parts(directory).items():
        if index >= len(chunks):
            continue
        why = check_part(path, index, chunks[index], commands, study)
        if why is None:
            done.add(index)
        else:
            bad[index] = why
    return done, bad


def read_results(directory: str) -> tuple[Any, dict[str, Any]]:
    """(table, metadata): every part of a results directory, sorted by (scene, command).

    Each part is checked by content (its digest and chunk index) and no scene may be in
    two parts: StudyError naming the part otherwise. metadata: the first part's entries,
    'parts', and from study.json (or the parts' columns) 'commands' (labels, a list)
    and 'variables' (the variable columns, a list)."""
    import pyarrow as pa
    if not os.path.isdir(directory):
        raise StudyError(f"results directory '{directory}' not found")
    found = parts(directory)
    if not found:
        raise StudyError(f"results directory '{directory}' has no part-*.parquet files")
    manifest = read_manifest(directory) or {}
    k, labels = manifest.get('chunk_size'), manifest.get('commands')
    cap = (_max_part_bytes(k * len(labels)) if isinstance(k, int) and isinstance(labels, list)
           else None)
    tables = [_read_part(p, i, directory, cap) for i, p in found.items()]
    meta: dict[str, Any] = decode(tables[0].schema.metadata)
    digests = {decode(t.schema.metadata).get('study_sha256') for t in tables}
    if len(digests) != 1 or manifest.get('study_sha256', meta.get('study_sha256')) not in digests:
        raise StudyError(f"results directory '{directory}' mixes parts of several studies")
    try:
        table = pa.concat_tables([t.replace_schema_metadata(None) for t in tables])
        table = table.sort_by([('scene', 'ascending'), ('command', 'ascending')])
    except pa.ArrowException as e:
        raise StudyError(f"results directory '{directory}': parts that do not fit together "
                         f"({one_line(e, 200)})") from None
    _refuse_repeats(directory, table)
    meta['parts'] = str(len(found))
    meta['commands'] = _labels(directory, manifest, meta)
    names = table.column_names
    meta['variables'] = names[1:names.index('command')]
    return table, meta


def _refuse_repeats(directory: str, table) -> None:
    """StudyError when a (scene, command) row is in the table twice (two parts with the
    same scenes: a copy of a part under another chunk's name). table: sorted."""
    scene = table.column('scene').to_numpy(zero_copy_only=False)
    command = table.column('command').to_numpy(zero_copy_only=False)
    same = (scene[1:] == scene[:-1]) & (command[1:] == command[:-1])
    if same.any():
        k = int(np.argmax(same))
        raise StudyError(f"results directory '{directory}': scene {int(scene[k])} command "
                         f'{int(command[k])} is in more than one part ({int(same.sum())} rows '
                         'twice): a part was copied; rerun the study into it to recompute')


def _labels(directory: str, manifest: Mapping[str, Any], meta: Mapping[str, str]) -> list[str]:
    """The commands' labels: study.json's, else a format-1 part's, else none."""
    labels = manifest.get('commands')
    if labels is None and 'commands' in meta:
        with contextlib.suppress(ValueError, RecursionError):
            labels = json.loads(meta['commands'])
    if labels is None:
        return []
    if not isinstance(labels, list) or not all(isinstance(x, str) for x in labels):
        raise StudyError(f"'{os.path.join(directory, MANIFEST)}': 'commands' is not a list of "
                         'labels')
    return labels


def _read_part(path: str, index: int, directory: str, cap: int | None):
    """One part file as a table, checked by content; StudyError naming it when it is not
    a readable, intact part of chunk ``index`` (of at most ``cap`` bytes)."""
    import pyarrow.parquet as pq
    size = regular_size(path, 'part file')
    if cap is not None and size is not None and size > cap:
        raise StudyError(f"'{path}' is not a part of this study: {size} bytes, more than a "
                         f'chunk of it can be ({cap})')
    try:
        table = pq.read_table(path)
    except Exception as e:      # pyarrow raises OSError, ArrowException, and others on bad bytes
        raise StudyError(f"'{path}' is not a readable part file "
                         f"({one_line(e, 200)})") from None
    missing = [c for c in ('scene', 'command', 'ok') if c not in table.column_names]
    if missing:
        raise StudyError(f"'{path}' is not a part of a study: no column {missing[0]!r}")
    meta = decode(table.schema.metadata)
    if DIGEST in meta or meta.get('format') is not None:
        rerun = f'rerun the study into {directory} to recompute it'
        if meta.get(DIGEST) != content_digest(table, meta):
            raise StudyError(f"'{path}': its content does not match its digest (corrupted): "
                             + rerun)
        count = meta.get('chunks', '')
        if meta.get('chunk') != str(index) or not (count.isdigit() and index < int(count)):
            raise StudyError(f"'{path}' holds chunk {shown(meta.get('chunk'))} of "
                             f"{shown(meta.get('chunks'))}, not {index} (a copy of another "
                             'part): ' + rerun)
    return table

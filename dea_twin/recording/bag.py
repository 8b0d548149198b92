"""rosbag2 bag folders: ``DIR/metadata.yaml`` and ``DIR/DIR_0.mcap``, named as Jazzy names them.

    with BagWriter('session') as w:          # creates session/, refuses an existing one
        ch = w.add_channel(...); w.write(ch, ...)
    # -> session/session_0.mcap (complete) and session/metadata.yaml

:func:`resolve_recording` turns what a user names (a bag folder, or a bare .mcap
file) into the MCAP file to read: the folder's ``metadata.yaml`` lists it, and
a folder left by a killed recorder (no metadata.yaml yet) holds one ``*.mcap``.
"""

from __future__ import annotations

import os
import shutil
import stat
from pathlib import Path

from mcap.records import Header

from ..model.text import shown
from .errors import RecordingError
from .mcapio import MAGIC, CutShort, Framed, open_recording, records
from .metadata import METADATA_FILE, read_metadata_yaml, write_metadata_yaml
from .writer import LIBRARY, RecordingWriter


def bag_file_name(folder: str | os.PathLike) -> str:
    """The storage file rosbag2 writes first in a bag folder: '<name>_0.mcap'."""
    name = Path(os.path.abspath(folder)).name
    if not name:
        raise RecordingError(f"'{os.fspath(folder)}' has no name to give its bag file")
    return f'{name}_0.mcap'


def check_output(path: str | os.PathLike, overwrite: bool = False) -> None:
    """Refuse an existing output (file or bag folder) unless ``overwrite``; changes nothing.

    With ``overwrite``, only a recording this package wrote is replaced: a regular
    ``.mcap`` file whose MCAP header names this writer's library, or a real folder
    holding nothing but such files and a readable metadata.yaml. Never a symbolic
    link, a device, a FIFO, another file or folder (:func:`replaceable`).
    """
    p = Path(path)
    if p.suffix != '.mcap':         # a bag folder: metadata.yaml lists its file by name
        try:
            bag_file_name(p).encode('utf-8')
        except UnicodeEncodeError:
            raise RecordingError(f'output folder name {os.fspath(p)!r} is not UTF-8 text; '
                                 "metadata.yaml could not name its file") from None
    if not (p.exists() or p.is_symlink()):
        parent = p.absolute().parent
        if not parent.is_dir():
            raise RecordingError(f"cannot write '{p}': folder '{parent}' does not exist")
        return
    if not overwrite:
        kind = 'folder' if p.is_dir() else 'file'
        raise RecordingError(f"output {kind} '{p}' exists (use --overwrite to replace it)")
    why = replaceable(p)
    if why:
        raise RecordingError(f"output {shown(os.fspath(p), 200)} {why}; --overwrite replaces "
                             'only a recording dea-twin wrote, so it is left as it is')


def replaceable(p: Path) -> str:
    """'' when ``p`` is a recording this package wrote (see :func:`check_output`), else
    what it is instead."""
    try:
        st = os.lstat(p)
    except OSError as e:
        return f'cannot be examined ({e.strerror})'
    if stat.S_ISLNK(st.st_mode):
        return 'is a symbolic link'
    if stat.S_ISREG(st.st_mode):
        if p.suffix != '.mcap':
            return 'is a file, not a bag folder'
        return '' if _ours(p) else 'is not an MCAP file written by dea-twin'
    if not stat.S_ISDIR(st.st_mode):
        return 'is not a regular file or folder (a device, FIFO or socket)'
    try:
        entries = sorted(p.iterdir())
    except OSError as e:
        return f'cannot be listed ({e.strerror})'
    others = [c.name for c in entries
              if not (stat.S_ISREG(os.lstat(c).st_mode)
                      and (c.name in (METADATA_FILE, METADATA_FILE + '.tmp')
                           or (c.suffix == '.mcap' and _ours(c))))]
    if others:
        names = ', '.join(shown(o, 60) for o in others[:3])
        return f'holds more than a bag dea-twin wrote ({names})'
    if not any(c.suffix == '.mcap' for c in entries):
        return 'holds no recording'
    if (p / METADATA_FILE).exists():
        try:
            read_metadata_yaml(p)
        except RecordingError:
            return f'has a {METADATA_FILE} that is not bag metadata'
    return ''


def _ours(path: Path) -> bool:
    """Whether ``path`` is an MCAP file whose header names this package's writer."""
    try:
        f, size = open_recording(path)
    except RecordingError:
        return False
    with f:
        try:
            first = next(records(f, len(MAGIC), size), None)
        except CutShort:
            return False
    return (isinstance(first, Framed) and isinstance(first.record, Header)
            and first.record.library == LIBRARY)


def prepare_output(path: str | os.PathLike, overwrite: bool = False) -> None:
    """:func:`check_output`, then remove the existing output that ``overwrite`` replaces."""
    check_output(path, overwrite)
    p = Path(path)
    if p.is_dir() and not p.is_symlink():
        shutil.rmtree(p)
    elif p.exists() or p.is_symlink():
        p.unlink()


class BagWriter(RecordingWriter):
    """A rosbag2 bag folder being written: ``close()`` also writes ``metadata.yaml``.

    Creates ``folder`` (it must not exist: see :func:`prepare_output`); the MCAP file
    is ``folder/<name>_0.mcap``. Other arguments as :class:`RecordingWriter`.
    """

    def __init__(self, folder: str | os.PathLike, **kwargs):
        self.folder = Path(folder)
        name = bag_file_name(folder)
        try:
            self.folder.mkdir(mode=0o755)
        except FileExistsError:
            raise RecordingError(f"output folder '{self.folder}' exists "
                                 '(use --overwrite to replace it)') from None
        except OSError as e:
            raise RecordingError(f"cannot create '{self.folder}': {e.strerror}") from None
        super().__init__(self.folder / name, relative_file_path=name, **kwargs)

    def close(self) -> None:
        was_closed = self.closed
        super().close()
        if not was_closed:
            write_metadata_yaml(self.folder, self.bag_info())


def resolve_recording(path: str | os.PathLike) -> Path:
    """The MCAP file of a recording: ``path`` itself, or the one of the bag folder ``path``."""
    p = Path(path)
    if p.is_dir():
        try:
            os.listdir(p)
        except OSError as e:        # a folder we may not read (mode 000, without root)
            raise RecordingError(f"cannot read '{p}': {e.strerror}") from None
        if (p / METADATA_FILE).is_file():
            info = read_metadata_yaml(p)
            if info.storage_identifier != 'mcap':
                raise RecordingError(f"bag '{p}' uses storage '{info.storage_identifier}', "
                                     'not mcap')
            if len(info.relative_file_paths) != 1:
                raise RecordingError(f"bag '{p}' has {len(info.relative_file_paths)} files; "
                                     'only single-file bags are supported')
            name = info.relative_file_paths[0]
            if os.path.isabs(name) or '..' in Path(name).parts or '\0' in name:
                raise RecordingError(f"bag '{p}': metadata.yaml lists {shown(name)}, which is "
                                     'not a file inside the bag folder')
            f = p / name
            if not f.is_file():
                raise RecordingError(f"bag '{p}': '{f.name}' listed in metadata.yaml is missing "
                                     'or not a file')
            return _inside(p, f)
        if (p / METADATA_FILE).exists():
            raise RecordingError(f"bag '{p}': {METADATA_FILE} is not a regular file")
        files = sorted(p.glob('*.mcap'))
        if len(files) != 1:
            raise RecordingError(f"'{p}' is not a bag folder (no metadata.yaml and "
                                 f"{len(files)} .mcap files)")
        return _inside(p, files[0])
    try:
        os.stat(p)
    except OSError as e:            # missing, a symlink loop, a folder we may not enter
        raise RecordingError(f"cannot read '{p}': {e.strerror}") from None
    return p


def _inside(folder: Path, file: Path) -> Path:
    """``file`` of the bag ``folder``; RecordingError when it resolves outside the folder
    (through a symbolic link in the folder, or the file itself being one)."""
    if not file.resolve().is_relative_to(folder.resolve()):
        name = shown(os.fspath(file.relative_to(folder)), 200)
        raise RecordingError(f"bag '{folder}': {name} resolves outside the bag folder")
    return file

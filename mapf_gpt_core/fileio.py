"""Atomic file writes: a reader (a policy node watching its weights, a resumed data job)
never sees half a file, and an interrupted or failed write leaves the old file in place and
no temporary file behind.

`check_writable` / `check_writable_folder` let a command refuse an output it could never write
before it starts the work; both raise `OutputError`, an OSError whose message names the path
and the reason (a directory where a file should be, a file where a folder should be, no
permission, a read-only file system).
"""
from __future__ import annotations

import errno
import hashlib
import json
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path

from mapf_gpt_core.errors import MapfGptError


class OutputError(MapfGptError, OSError):
    """An output that cannot be written. str() is one line naming the path and the reason;
    `errno` is the failed call's, when there was one."""

    def __init__(self, message: str, code: int | None = None):
        super().__init__(message)
        self.errno = code


def _reason(exc: OSError, folder) -> str:
    if exc.errno in (errno.EACCES, errno.EPERM):
        return f"no permission to write in {folder}"
    if exc.errno == errno.EROFS:
        return f"{folder} is on a read-only file system"
    return exc.strerror or str(exc)


def _existing_folder(start: Path, label: str) -> Path:
    """The nearest of `start` and its ancestors that exists; OutputError if it is no folder
    (then nothing below it can be created)."""
    folder = start
    while not os.path.lexists(folder) and folder != folder.parent:
        folder = folder.parent
    if not folder.is_dir():
        what = ("a broken symbolic link" if folder.is_symlink() else
                "a file, not a folder" if folder.is_file() else "not a folder")
        raise OutputError(f"cannot write {label}: {folder} is {what}", errno.ENOTDIR)
    return folder


def _probe(start: Path, label: str) -> None:
    """Create and remove an empty file in the nearest existing folder of `start`: the one test
    that also catches read-only file systems and what permission bits do not say (root)."""
    folder = _existing_folder(start, label)
    try:
        fd, probe = tempfile.mkstemp(prefix=".mapf-gpt-probe.", suffix=".tmp", dir=folder)
    except OSError as e:
        raise OutputError(f"cannot write {label}: {_reason(e, folder)}", e.errno) from e
    os.close(fd)
    os.unlink(probe)


def _label(path: Path, what: str) -> str:
    return f"{what} {path}" if what else str(path)


def check_writable(path, what: str = "") -> Path:
    """OutputError unless a file can be written at `path` (with the folders above it): `path`
    is not a directory, no existing ancestor is a file, and the nearest existing folder takes a
    new file. `what` (an option such as "--output") starts the message. Creates nothing."""
    path = Path(path)
    label = _label(path, what)
    if path.is_dir():
        raise OutputError(f"cannot write {label}: is a directory, not a file", errno.EISDIR)
    _probe(path.parent, label)
    return path


def check_writable_folder(path, what: str = "") -> Path:
    """OutputError unless `path` is, or can be created as, a folder that takes new files."""
    path = Path(path)
    label = _label(path, what)
    if os.path.lexists(path) and not path.is_dir():
        raise OutputError(f"cannot write {label}: {path} is a file, not a folder", errno.ENOTDIR)
    _probe(path, label)
    return path


def _temp_beside(path: Path, suffix: str) -> Path:
    """An empty temporary file in `path`'s folder (created with the folders above it)."""
    label = str(path)
    if path.is_dir():
        raise OutputError(f"cannot write {label}: is a directory, not a file", errno.EISDIR)
    _existing_folder(path.parent, label)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    except OSError as e:
        raise OutputError(f"cannot write {label}: {_reason(e, path.parent)}", e.errno) from e
    os.close(fd)
    return Path(tmp)


def commit(tmp: Path, path: Path, mode: int = 0o644) -> Path:
    """fsync the finished temporary file `tmp` and rename it over `path` (removing it instead,
    and raising OutputError, when that fails)."""
    try:
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        os.chmod(tmp, mode)
        os.replace(tmp, path)
    except OSError as e:
        discard(tmp)
        raise OutputError(f"cannot write {path}: {_reason(e, path.parent)}", e.errno) from e
    return path


def discard(tmp: Path) -> None:
    """Remove a temporary file that will not be committed (gone already: fine)."""
    try:
        os.unlink(tmp)
    except FileNotFoundError:
        pass


def temp_for(path, suffix: str | None = None) -> tuple[Path, Path]:
    """(path, temporary file beside it) for a writer that keeps its file open a long time (the
    streaming recorder): finish with `commit(tmp, path)` or `discard(tmp)`. The temporary name
    ends with `suffix`, by default ".tmp" plus the target's suffix (writers that pick a format
    by suffix see the right one)."""
    path = Path(path)
    return path, _temp_beside(path, f".tmp{path.suffix}" if suffix is None else suffix)


@contextmanager
def atomic_path(path, mode: int = 0o644, suffix: str | None = None):
    """Yield a temporary path beside `path` for a writer that takes a file name (matplotlib,
    Pillow, Rerun); on a clean exit it is fsynced and renamed over `path`, on any exception it
    is removed (an OSError becomes OutputError naming `path`). `mode` replaces mkstemp's 0600,
    since these files are meant to be shared."""
    path, tmp = temp_for(path, suffix)
    try:
        yield tmp
    except OSError as e:
        discard(tmp)
        if isinstance(e, OutputError):
            raise
        raise OutputError(f"cannot write {path}: {_reason(e, path.parent)}", e.errno) from e
    except BaseException:
        discard(tmp)
        raise
    commit(tmp, path, mode)


def atomic_write(path, write, mode: int = 0o644) -> Path:
    """Call `write(f)` on a temporary binary file beside `path`, fsync it, then rename it over
    `path`; a failure (OutputError for an OSError) leaves the old file and no temporary."""
    path = Path(path)
    with atomic_path(path, mode, suffix=".tmp") as tmp:
        with open(tmp, "wb") as f:
            write(f)
    return path


def atomic_write_json(path, obj, indent: int | None = 1) -> Path:
    """`obj` as JSON (one trailing newline) through `atomic_write`."""
    data = (json.dumps(obj, indent=indent) + "\n").encode()
    return atomic_write(path, lambda f: f.write(data))


def file_digest(path) -> str:
    """sha256 of a file's bytes, read in 1 MiB blocks (checkpoint ids, shard checksums)."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()

"""Atomic file writes: a reader (a policy node watching its weights, a resumed data job)
never sees half a file, and an interrupted or failed write leaves the old file in place and
no temporary file behind.

`check_writable` / `check_writable_folder` let a command refuse an output it could never write
before it starts the work; both raise `OutputError`, an OSError whose message names the path
and the reason (a directory where a file should be, a file where a folder should be, no
permission, a read-only file system). `check_distinct` refuses an output that is, or aliases
(the same inode through a hard or symbolic link), an input or another output of the same
command, so a result never replaces what it was computed from.

Inputs: `check_input_file` accepts only a regular file no larger than a bound, before a byte
is read (a FIFO, a device such as /dev/zero, a folder or a huge sparse file is one
`InputFileError`); `read_bounded` reads such a file whole.
"""
from __future__ import annotations

import errno
import hashlib
import json
import os
import stat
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


class InputFileError(MapfGptError, ValueError):
    """An input file that is not read: missing, not a regular file, or larger than its bound.
    str() is one line naming the path and the reason."""


def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a regular file"


def check_input_file(path, what: str = "input", max_bytes: int | None = None) -> os.stat_result:
    """The stat of `path` (symbolic links followed) when it is a regular file of at most
    `max_bytes` bytes; else InputFileError naming it. Nothing is opened, so a FIFO cannot
    block and a device cannot stream without end."""
    path = os.fspath(path)
    try:
        st = os.stat(path)
    except OSError as e:
        raise InputFileError(f"cannot read {what} {path!r}: {e.strerror or e}") from e
    if not stat.S_ISREG(st.st_mode):
        raise InputFileError(f"{what} {path!r} is {_kind(st.st_mode)}, not a regular file")
    if max_bytes is not None and st.st_size > max_bytes:
        raise InputFileError(f"{what} {path!r} is {st.st_size:,} bytes, more than the limit of "
                             f"{max_bytes:,} bytes")
    return st


def read_bounded(path, what: str, max_bytes: int) -> bytes:
    """The bytes of a regular file of at most `max_bytes` (`check_input_file`), opened without
    blocking and checked again on the open file (it may have been swapped since the stat)."""
    check_input_file(path, what, max_bytes)
    try:
        fd = os.open(os.fspath(path), os.O_RDONLY | os.O_NONBLOCK)
    except OSError as e:
        raise InputFileError(f"cannot read {what} {os.fspath(path)!r}: {e.strerror or e}") from e
    with os.fdopen(fd, "rb") as f:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise InputFileError(f"{what} {os.fspath(path)!r} is {_kind(st.st_mode)}, not a "
                                 f"regular file")
        data = f.read(max_bytes + 1)
    if len(data) > max_bytes:
        raise InputFileError(f"{what} {os.fspath(path)!r} is more than the limit of "
                             f"{max_bytes:,} bytes")
    return data


def _refuse_constant(name: str):
    raise ValueError(f"{name} is not a JSON number")


def read_json(path, what: str, max_bytes: int):
    """A JSON file read through `read_bounded`; NaN / Infinity (not JSON, though Python's
    json module writes and reads them) and malformed text are InputFileError."""
    data = read_bounded(path, what, max_bytes)
    try:
        return json.loads(data, parse_constant=_refuse_constant)
    except (ValueError, UnicodeDecodeError) as e:
        raise InputFileError(f"{what} {os.fspath(path)!r} is not valid JSON: {e}") from e


def finite_json(obj):
    """`obj` with every non-finite float (inf, NaN, which JSON cannot hold) replaced by None."""
    if isinstance(obj, float):
        return obj if obj == obj and obj not in (float("inf"), float("-inf")) else None
    if isinstance(obj, dict):
        return {k: finite_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite_json(v) for v in obj]
    return obj


def _identity(path) -> tuple:
    """What makes two paths one file: the (device, inode) of an existing one (hard and
    symbolic links alike), else its resolved path."""
    try:
        st = os.stat(path)
        return ("inode", st.st_dev, st.st_ino)
    except OSError:
        return ("path", os.path.realpath(path))


def check_distinct(outputs: dict, inputs: dict | None = None) -> None:
    """OutputError when an output path (option -> path; None skipped) is, or aliases, one of
    `inputs` or another output: writing it would replace what the command reads or writes."""
    seen: dict[tuple, str] = {}
    for option, path in (inputs or {}).items():
        if path is not None and os.path.exists(path):  # (a generator spec names no file)
            seen.setdefault(_identity(path), f"the input {option} {path}")
    for option, path in outputs.items():
        if path is None:
            continue
        key = _identity(path)
        if key in seen:
            raise OutputError(f"cannot write {option} {path}: it is {seen[key]} (the same file); "
                              f"choose another path", errno.EEXIST)
        seen[key] = f"the output {option} {path}"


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
    """`obj` as JSON (one trailing newline) through `atomic_write`. Always valid JSON: a
    non-finite float (inf, NaN) is written as null."""
    try:
        text = json.dumps(obj, indent=indent, allow_nan=False)
    except ValueError:  # inf or NaN somewhere: JSON has no such number
        text = json.dumps(finite_json(obj), indent=indent, allow_nan=False)
    data = (text + "\n").encode()
    return atomic_write(path, lambda f: f.write(data))


def file_digest(path) -> str:
    """sha256 of a file's bytes, read in 1 MiB blocks (checkpoint ids, shard checksums)."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()

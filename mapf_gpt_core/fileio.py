"""Atomic file writes: a reader (a policy node watching its weights, a resumed data job)
never sees half a file, and an interrupted write leaves the old file in place."""
from __future__ import annotations

import hashlib
import json
import os
import tempfile
from pathlib import Path


def atomic_write(path, write, mode: int = 0o644) -> Path:
    """Call `write(f)` on a temporary binary file beside `path`, fsync it, then rename it over
    `path`. `mode` replaces mkstemp's 0600, since these files are meant to be shared."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, mode)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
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

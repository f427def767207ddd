"""Numba's on-disk cache checks only the source file of each compiled function, not the
modules it calls into: lacam.py and refine.py inline kernels from pibt.py and lacam.py, and
grid.py's cached kernel compiles in the BFS of ../distances.py, so after an edit of pibt.py a
cached LaCAM would silently keep running the old PIBT. We keep a
digest of all kernel sources beside the cache and drop this package's cache when it changes.
"""
from __future__ import annotations

import hashlib
from pathlib import Path

_HERE = Path(__file__).resolve().parent
_KERNELS = tuple(_HERE / f for f in ("pibt.py", "lacam.py", "refine.py", "grid.py")) + (
    _HERE.parent / "distances.py",)


def drop_stale_numba_cache() -> None:
    try:
        digest = hashlib.sha256(b"".join(f.read_bytes() for f in _KERNELS)).hexdigest()
        cache = _HERE / "__pycache__"
        stamp = cache / "kernels.sha256"
        if stamp.exists() and stamp.read_text().strip() == digest:
            return
        cache.mkdir(exist_ok=True)
        for f in list(cache.glob("*.nbi")) + list(cache.glob("*.nbc")):
            f.unlink(missing_ok=True)
        stamp.write_text(digest)
    except OSError:
        pass  # read-only install: Numba then compiles in memory or uses its own cache dir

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


def drop_stale_numba_cache(directory: Path = _HERE, sources: tuple = _KERNELS,
                           module: str | None = None) -> None:
    """Drop the Numba cache of `directory` when `sources` changed; with `module`, only that
    module's cache files (mapf_gpt_core/shield.py compiles pibt.py's kernels into its own)."""
    try:
        digest = hashlib.sha256(b"".join(f.read_bytes() for f in sources)).hexdigest()
        cache = directory / "__pycache__"
        stamp = cache / f"{module or 'kernels'}.sha256"
        if stamp.exists() and stamp.read_text().strip() == digest:
            return
        cache.mkdir(exist_ok=True)
        prefix = f"{module}." if module else ""
        for f in list(cache.glob(prefix + "*.nbi")) + list(cache.glob(prefix + "*.nbc")):
            f.unlink(missing_ok=True)
        stamp.write_text(digest)
    except OSError:
        pass  # read-only install: Numba then compiles in memory or uses its own cache dir

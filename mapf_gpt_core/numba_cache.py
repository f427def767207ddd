"""The one list of Numba cache stamps, and the function that keeps each cache honest.

Numba's on-disk cache checks only the source file of each compiled function, not the modules it
calls into: expert/lacam.py and expert/refine.py inline kernels from expert/pibt.py and
expert/lacam.py, expert/grid.py's cached kernel compiles in the BFS of distances.py,
shield.py and lacam_policy.py compile expert/pibt.py's kernels into their own, and costtogo.py
and goalfields.py those of costtogo_values.py. After an edit of
pibt.py such a cache would silently keep running the old PIBT. So each cache below has a stamp,
`__pycache__/NAME.sha256` beside it, holding a digest of every source compiled into it; when
the digest changes, the cache files are dropped and Numba compiles afresh.

A module whose cached kernels call into another file's kernels adds its entry here and calls
`drop_stale(NAME)` before its first `@njit(cache=True)`.
"""
from __future__ import annotations

import hashlib
from pathlib import Path

_CORE = Path(__file__).resolve().parent
_EXPERT = _CORE / "expert"

# name -> (folder whose __pycache__ holds the cache, module prefix of its cache files or None
# for every file there, the sources compiled into it)
STAMPS: dict[str, tuple[Path, str | None, tuple[Path, ...]]] = {
    "kernels": (_EXPERT, None, (_EXPERT / "pibt.py", _EXPERT / "lacam.py", _EXPERT / "refine.py",
                                _EXPERT / "grid.py", _CORE / "distances.py")),
    "shield": (_CORE, "shield", (_CORE / "shield.py", _EXPERT / "pibt.py")),
    "lacam_policy": (_CORE, "lacam_policy", (_CORE / "lacam_policy.py", _EXPERT / "pibt.py")),
    "costtogo": (_CORE, "costtogo", (_CORE / "costtogo.py", _CORE / "costtogo_values.py")),
    "goalfields": (_CORE, "goalfields", (_CORE / "goalfields.py", _CORE / "costtogo_values.py")),
}


def drop_stale(name: str) -> None:
    """Drop the Numba cache files of STAMPS[name] when its sources changed since the stamp."""
    directory, module, sources = STAMPS[name]
    try:
        digest = hashlib.sha256(b"".join(f.read_bytes() for f in sources)).hexdigest()
        cache = directory / "__pycache__"
        stamp = cache / f"{name}.sha256"
        if stamp.exists() and stamp.read_text().strip() == digest:
            return
        cache.mkdir(exist_ok=True)
        prefix = f"{module}." if module else ""
        for f in list(cache.glob(prefix + "*.nbi")) + list(cache.glob(prefix + "*.nbc")):
            f.unlink(missing_ok=True)
        stamp.write_text(digest)
    except OSError:
        pass  # read-only install: Numba then compiles in memory or uses its own cache dir

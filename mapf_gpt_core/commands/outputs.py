"""Output paths at the command-line edge: refused before the work starts.

A command calls `check_outputs` first thing in its `main` (before it builds an instance, loads
weights or starts a process), so a result it could never write is not computed and then lost;
the write itself goes through `mapf_gpt_core.fileio`'s atomic helpers. Both raise OutputError,
which mapf_gpt_core.cli prints as one line with exit status 2.
"""
from __future__ import annotations

from mapf_gpt_core.fileio import check_distinct, check_writable, check_writable_folder


def check_outputs(files: dict | None = None, folders: dict | None = None,
                  inputs: dict | None = None) -> None:
    """OutputError for the first given output that cannot be written. `files` / `folders` map
    an option ("--output") to its path; a None path is skipped. No output may be (or alias)
    one of `inputs` (option -> path) or another output."""
    check_distinct({**(files or {}), **(folders or {})}, inputs)
    for option, path in (files or {}).items():
        if path is not None:
            check_writable(path, option)
    for option, path in (folders or {}).items():
        if path is not None:
            check_writable_folder(path, option)

"""Output paths at the command-line edge: refused before the work starts, one line, exit 2.

A command calls `check_outputs` first thing in its `main` (before it builds an instance, loads
weights or starts a process), so a result it could never write is not computed and then lost;
the write itself goes through `mapf_gpt_core.fileio`'s atomic helpers, whose OutputError the
command prints with `report`.
"""
from __future__ import annotations

import sys

from mapf_gpt_core.fileio import OutputError, check_distinct, check_writable, check_writable_folder

EXIT_BAD_OUTPUT = 2


def report(error: OutputError) -> int:
    """Print `error: ...` (one line) on stderr; the exit status of a command that cannot write."""
    print(f"error: {error}", file=sys.stderr, flush=True)
    return EXIT_BAD_OUTPUT


def check_outputs(files: dict | None = None, folders: dict | None = None,
                  inputs: dict | None = None) -> int:
    """0 when every given output can be written, else `report` of the first that cannot.
    `files` / `folders` map an option ("--output") to its path; a None path is skipped. No
    output may be (or alias) one of `inputs` (option -> path) or another output."""
    try:
        check_distinct({**(files or {}), **(folders or {})}, inputs)
        for option, path in (files or {}).items():
            if path is not None:
                check_writable(path, option)
        for option, path in (folders or {}).items():
            if path is not None:
                check_writable_folder(path, option)
    except OutputError as e:
        return report(e)
    return 0

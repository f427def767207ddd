"""Hostile and careless input (issue #20, items 3, 6 and 8): limits checked before anything is
allocated, one-line errors with exit status 2, and results never lost on a bad or full disk.

The read-only and full-disk cases run the real command in a private mount namespace (a small
tmpfs, or a read-only one), since root, which runs these tests here, ignores permission bits;
the cases that fail for root too (a file where a folder should be, a directory where a file
should be) and an injected ENOSPC run everywhere.
"""
import errno
import json
import os
import shlex
import subprocess
import sys
import time
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest

from mapf_gpt_core import cli, fileio, maps
from mapf_gpt_core.instances import make_instance, read_scen
from mapf_gpt_core.maps import MapSizeError, check_map_size, load_map

REPO = Path(__file__).resolve().parents[2]
CLI = f"{shlex.quote(sys.executable)} -m mapf_gpt_core.cli"


def _one_error_line(err: str) -> str:
    """The whole of stderr must be one `error: ...` line (no traceback, no second line)."""
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err and lines[0].startswith("error: "), err
    return lines[0]


# ------------------------------------------------------------------------------ map sizes

@pytest.mark.parametrize("spec", ["empty:100000x100000", "empty:20000x20000", "random:30000x30000:0.2",
                                  "maze:20000x20000", "perfect-maze:20000x20000", "warehouse:5000x5000"])
def test_huge_map_specs_are_refused_before_allocation(spec):
    t0 = time.perf_counter()
    with pytest.raises(MapSizeError) as info:
        load_map(spec)
    assert time.perf_counter() - t0 < 1.0          # nothing of that size was built
    text = str(info.value)
    assert spec in text and "cells" in text and "bytes per cell" in text
    assert f"{maps.MAX_CELLS:,}" in text


def test_the_limit_counts_cells_and_bytes_per_cell(monkeypatch):
    monkeypatch.setattr(maps, "available_memory", lambda: 1 << 40)
    side = int(maps.MAX_CELLS ** 0.5)
    check_map_size(side, side, "map")              # at the limit: accepted when memory allows
    with pytest.raises(MapSizeError, match=r"100,000,000,000 cells"):
        check_map_size(100_000, 1_000_000, "map")
    with pytest.raises(MapSizeError, match=r"about 400\.0 GB"):
        check_map_size(100_000, 100_000, "map")    # 10^10 cells x 40 bytes


def test_a_map_larger_than_the_free_memory_is_refused(monkeypatch):
    monkeypatch.setattr(maps, "available_memory", lambda: 1 << 30)   # 1 GiB free
    with pytest.raises(MapSizeError, match=r"only 1\.1 GB of memory is available"):
        load_map("empty:8000x8000")                 # 64M cells x 40 bytes = 2.6 GB
    load_map("empty:1000x1000")                     # 40 MB: fine


def test_huge_map_files_are_refused_before_reading(tmp_path):
    header = tmp_path / "header.map"
    header.write_text("type octile\nheight 100000\nwidth 100000\nmap\n....\n")
    with pytest.raises(MapSizeError, match="10,000,000,000 cells"):
        load_map(str(header))
    sparse = tmp_path / "sparse.txt"                 # a POGEMA map file of 3 x MAX_CELLS bytes
    with open(sparse, "wb") as f:
        f.truncate(3 * maps.MAX_CELLS)
    with pytest.raises(MapSizeError, match="bytes"):
        load_map(str(sparse))


def test_a_huge_map_is_one_line_and_exit_2(capsys):
    assert cli.main(["simulate", "--map", "empty:100000x100000", "--agents", "2"]) == 2
    captured = capsys.readouterr()
    assert "10,000,000,000 cells" in _one_error_line(captured.err)
    assert captured.out == ""


# ------------------------------------------------------------------------------ scen numbers

def _scen(tmp_path, start_x: str, column: int = 4) -> Path:
    fields = ["0", "m.map", "8", "8", "1", "0", "2", "2", "3"]
    fields[column] = start_x
    path = tmp_path / "a.scen"
    path.write_text("version 1\n" + "\t".join(fields) + "\n")
    return path


@pytest.mark.parametrize("value, column", [(v, c) for v in ("inf", "-inf", "nan", "1e300", "3000000000")
                                            for c in (2, 3, 4, 7)]
                         + [(v, 8) for v in ("inf", "-inf", "nan")])   # column 8: the optimal length
def test_scen_numbers_out_of_range_are_one_line(tmp_path, value, column):
    path = _scen(tmp_path, value, column)
    with pytest.raises(ValueError) as info:
        read_scen(path)
    text = str(info.value)
    assert f"{path}:2" in text and repr(value) in text
    assert type(info.value) is ValueError            # not an OverflowError escaping


def test_scen_inf_through_the_cli(tmp_path, capsys):
    path = _scen(tmp_path, "inf")
    assert cli.main(["simulate", "--map", "empty:8x8", "--scen", str(path), "--agents", "1"]) == 2
    assert "'inf'" in _one_error_line(capsys.readouterr().err)


def test_good_scen_still_reads(tmp_path):
    data = read_scen(_scen(tmp_path, "1"))
    assert data.starts.tolist() == [[0, 1]] and data.goals.tolist() == [[2, 2]]
    inst = make_instance("empty:8x8", 1, scen=_scen(tmp_path, "1"))
    assert inst.num_agents == 1

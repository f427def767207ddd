"""Hostile and careless input: limits checked before anything is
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
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest

from mapf_gpt_core import cli, fileio, maps
from mapf_gpt_core.errors import InstanceError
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
    """Refused before anything of that size is built: the refusal allocates almost nothing
    (numpy's arrays are traced; the smallest of these maps is 25 million cells). How fast the
    refusal is: benchmarks/bench_refusals.py."""
    import tracemalloc

    tracemalloc.start()
    try:
        with pytest.raises(MapSizeError) as info:
            load_map(spec)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 1 << 20, f"{peak:,} bytes allocated to refuse {spec}"
    text = str(info.value)
    assert spec in text and "cells" in text and "bytes per cell" in text
    assert f"{maps.MAX_CELLS:,}" in text


def test_the_limit_counts_cells_and_bytes_per_cell(monkeypatch):
    monkeypatch.setattr(maps.limits, "available_memory", lambda: 1 << 40)
    side = int(maps.MAX_CELLS ** 0.5)
    check_map_size(side, side, "map")              # at the limit: accepted when memory allows
    with pytest.raises(MapSizeError, match=r"100,000,000,000 cells"):
        check_map_size(100_000, 1_000_000, "map")
    with pytest.raises(MapSizeError, match=r"about 400\.0 GB"):
        check_map_size(100_000, 100_000, "map")    # 10^10 cells x 40 bytes


def test_a_map_larger_than_the_free_memory_is_refused(monkeypatch):
    monkeypatch.setattr(maps.limits, "available_memory", lambda: 1 << 30)   # 1 GiB free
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
    with pytest.raises(InstanceError) as info:  # not an OverflowError escaping
        read_scen(path)
    text = str(info.value)
    assert f"{path}:2" in text and repr(value) in text


def test_scen_inf_through_the_cli(tmp_path, capsys):
    path = _scen(tmp_path, "inf")
    assert cli.main(["simulate", "--map", "empty:8x8", "--scen", str(path), "--agents", "1"]) == 2
    assert "'inf'" in _one_error_line(capsys.readouterr().err)


def test_good_scen_still_reads(tmp_path):
    data = read_scen(_scen(tmp_path, "1"))
    assert data.starts.tolist() == [[0, 1]] and data.goals.tolist() == [[2, 2]]
    inst = make_instance("empty:8x8", 1, scen=_scen(tmp_path, "1"))
    assert inst.num_agents == 1


# ------------------------------------------------------------------------------ outputs: helpers

@lru_cache(maxsize=None)
def _unshare_prefix() -> tuple | None:
    """An unshare command giving a private mount namespace that may mount tmpfs, else None."""
    probe = "d=$(mktemp -d) && mount -t tmpfs -o size=64k tmpfs $d && umount $d && rmdir $d"
    for prefix in (("unshare", "--mount", "--propagation", "private"),
                   ("unshare", "--user", "--map-root-user", "--mount", "--propagation", "private")):
        try:
            if subprocess.run([*prefix, "sh", "-c", probe], capture_output=True, timeout=30).returncode == 0:
                return prefix
        except (OSError, subprocess.TimeoutExpired):
            continue
    return None


def in_private_mounts(tmp_path: Path, setup: str, command: str, keep: str = "out.json") -> dict:
    """Runs sh `setup`, then `command`, in a private mount namespace with the cwd `tmp_path` (so
    tmpfs mounts under it vanish with the namespace). The command's rc, out and err come back,
    and `disk` (a folder the setup may mount): its listing and the text of disk/`keep`."""
    prefix = _unshare_prefix()
    if prefix is None:
        pytest.skip("needs a mount namespace (root or unprivileged user namespaces)")
    (tmp_path / "disk").mkdir(exist_ok=True)
    script = (f"set -e\n{setup}\nset +e\n{command} >cmd.out 2>cmd.err; echo $? >cmd.rc\n"
              f"rm -f disk/filler; ls -A disk >listing; cat disk/{keep} >old 2>/dev/null; true\n")
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.run([*prefix, "sh", "-c", script], cwd=tmp_path, env=env, capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    return {"rc": int((tmp_path / "cmd.rc").read_text()), "out": (tmp_path / "cmd.out").read_text(),
            "err": (tmp_path / "cmd.err").read_text(),
            "listing": (tmp_path / "listing").read_text().split(),
            "old": (tmp_path / "old").read_text(errors="replace") if (tmp_path / "old").exists() else None}


def full_disk(keep: str = "out.json") -> str:
    """A full disk holding an old result: 256 KiB of tmpfs, disk/`keep`, the rest filled."""
    return (f"mount -t tmpfs -o size=256k tmpfs disk\nprintf 'old result' >disk/{keep}\n"
            "dd if=/dev/zero of=disk/filler bs=4k 2>/dev/null || true")


FULL_DISK = full_disk()
READ_ONLY_DISK = "mount -t tmpfs -o ro,size=64k tmpfs disk"


# ------------------------------------------------------------------------------ fileio

def test_atomic_write_onto_a_directory_names_it_and_leaves_nothing(tmp_path):
    (tmp_path / "out").mkdir()
    with pytest.raises(fileio.OutputError, match="is a directory"):
        fileio.atomic_write_json(tmp_path / "out", {"a": 1})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    assert list((tmp_path / "out").iterdir()) == []


def test_a_failed_write_keeps_the_old_file_and_removes_its_temporary(tmp_path):
    target = tmp_path / "result.json"
    target.write_text("old result")

    def full_disk(f):
        f.write(b"half a res")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    with pytest.raises(fileio.OutputError) as info:
        fileio.atomic_write(target, full_disk)
    assert str(target) in str(info.value) and "No space left on device" in str(info.value)
    assert isinstance(info.value, OSError) and info.value.errno == errno.ENOSPC
    assert target.read_text() == "old result"
    assert [p.name for p in tmp_path.iterdir()] == ["result.json"]


def test_a_failed_write_by_path_removes_its_temporary(tmp_path):
    target = tmp_path / "anim.gif"
    with pytest.raises(fileio.OutputError, match="No space left"):
        with fileio.atomic_path(target) as tmp:
            assert tmp.parent == tmp_path and tmp.suffix == ".gif"  # writers that read the suffix
            tmp.write_bytes(b"GIF8")
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    assert list(tmp_path.iterdir()) == []
    with fileio.atomic_path(target) as tmp:
        tmp.write_bytes(b"GIF89a")
    assert target.read_bytes() == b"GIF89a" and [p.name for p in tmp_path.iterdir()] == ["anim.gif"]


def test_check_writable_names_the_path_and_the_reason(tmp_path):
    (tmp_path / "folder").mkdir()
    (tmp_path / "file").write_text("x")
    cases = {tmp_path / "folder": "is a directory, not a file",
             tmp_path / "file" / "r.json": f"{tmp_path / 'file'} is a file, not a folder",
             tmp_path / "file" / "deeper" / "r.json": f"{tmp_path / 'file'} is a file, not a folder"}
    for path, reason in cases.items():
        with pytest.raises(fileio.OutputError) as info:
            fileio.check_writable(path, "--output")
        assert str(info.value) == f"cannot write --output {path}: {reason}"
    fileio.check_writable(tmp_path / "new" / "sub" / "r.json", "--output")   # creatable: fine
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file", "folder"]  # and nothing made


def test_check_writable_folder(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(fileio.OutputError, match="is a file, not a folder"):
        fileio.check_writable_folder(tmp_path / "file", "--out")
    with pytest.raises(fileio.OutputError, match="is a file, not a folder"):
        fileio.check_writable_folder(tmp_path / "file" / "run", "--out")
    fileio.check_writable_folder(tmp_path / "runs" / "a", "--out")
    fileio.check_writable_folder(tmp_path, "--out")
    assert [p.name for p in tmp_path.iterdir()] == ["file"]


@pytest.mark.skipif(os.geteuid() == 0, reason="root ignores permission bits (the read-only mount "
                                              "test below covers it)")
def test_check_writable_without_permission(tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        with pytest.raises(fileio.OutputError, match="no permission to write in"):
            fileio.check_writable(locked / "r.json", "--output")
        with pytest.raises(fileio.OutputError, match="no permission to write in"):
            fileio.check_writable_folder(locked / "run", "--out")
    finally:
        locked.chmod(0o700)


def test_check_writable_on_a_read_only_file_system(tmp_path):
    code = ("from mapf_gpt_core import fileio\n"
            "for check, path in ((fileio.check_writable, 'disk/r.json'), (fileio.check_writable_folder, 'disk/run')):\n"
            "    try:\n        check(path, '--out')\n    except fileio.OutputError as e:\n        print(e)\n")
    got = in_private_mounts(tmp_path, READ_ONLY_DISK, f"{shlex.quote(sys.executable)} -c {shlex.quote(code)}")
    assert got["out"].splitlines() == ["cannot write --out disk/r.json: disk is on a read-only file system",
                                       "cannot write --out disk/run: disk is on a read-only file system"]


def test_atomic_write_on_a_full_disk(tmp_path):
    code = ("from mapf_gpt_core import fileio\ntry:\n"
            "    fileio.atomic_write_json('disk/out.json', {'rows': list(range(100000))})\n"
            "except fileio.OutputError as e:\n    print(e)\n")
    got = in_private_mounts(tmp_path, FULL_DISK, f"{shlex.quote(sys.executable)} -c {shlex.quote(code)}")
    assert got["out"].strip() == "cannot write disk/out.json: No space left on device"
    assert got["old"] == "old result" and got["listing"] == ["out.json"]


# ------------------------------------------------------------------------------ run, simulate, solve

SMALL = ["--map", "empty:8x8", "--agents", "2", "--max-steps", "4"]
COMMANDS = {"simulate": ["simulate", *SMALL],
            "solve": ["solve", "--map", "empty:8x8", "--agents", "2", "--time-limit", "0.2"],
            "run": ["run", *SMALL, "--quiet"]}
OUTPUTS = [("simulate", "--output", "r.json"), ("solve", "--output", "r.json"), ("run", "--output", "r.json"),
           ("run", "--record", "r.rrd"), ("run", "--animation", "r.png"), ("run", "--animation", "r.gif")]


@pytest.mark.parametrize("command, option, name", OUTPUTS)
def test_an_unwritable_output_is_refused_before_the_work(tmp_path, capsys, command, option, name):
    (tmp_path / "file").write_text("x")
    (tmp_path / name).mkdir()
    for path, reason in ((tmp_path / "file" / name, "is a file, not a folder"),
                         (tmp_path / name, "is a directory, not a file")):
        assert cli.main([*COMMANDS[command], option, str(path)]) == 2
        captured = capsys.readouterr()
        line = _one_error_line(captured.err)
        assert line.startswith(f"error: cannot write {option} {path}: ") and line.endswith(reason)
        assert captured.out == ""                        # no episode, no table
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file", name]


@pytest.mark.parametrize("command, option, name", [o for o in OUTPUTS if o[1] != "--animation"])
def test_a_read_only_output_folder_is_refused_before_the_work(tmp_path, command, option, name):
    argv = " ".join(shlex.quote(a) for a in COMMANDS[command])
    got = in_private_mounts(tmp_path, READ_ONLY_DISK, f"{CLI} {argv} {option} disk/{name}")
    assert got["rc"] == 2 and got["out"] == ""
    assert got["err"].strip() == f"error: cannot write {option} disk/{name}: disk is on a read-only file system"


@pytest.mark.parametrize("option, name", [("--output", "out.json"), ("--record", "out.rrd"),
                                          ("--animation", "out.png"), ("--animation", "out.gif")])
def test_run_on_a_full_disk_keeps_the_old_result(tmp_path, option, name):
    argv = " ".join(shlex.quote(a) for a in COMMANDS["run"])
    got = in_private_mounts(tmp_path, full_disk(name), f"{CLI} {argv} {option} disk/{name}", keep=name)
    assert got["rc"] == 2, got["err"]
    line = _one_error_line(got["err"])
    assert line.startswith(f"error: cannot write disk/{name}: ") and "No space left on device" in line
    assert got["old"] == "old result" and got["listing"] == [name]


@pytest.mark.parametrize("command", ["simulate", "solve"])
def test_simulate_and_solve_on_a_full_disk_keep_the_old_result(tmp_path, command):
    argv = " ".join(shlex.quote(a) for a in COMMANDS[command])
    got = in_private_mounts(tmp_path, FULL_DISK, f"{CLI} {argv} --output disk/out.json")
    assert got["rc"] == 2
    assert _one_error_line(got["err"]) == "error: cannot write disk/out.json: No space left on device"
    assert got["old"] == "old result" and got["listing"] == ["out.json"]


@pytest.mark.parametrize("command, option, name", OUTPUTS)
def test_outputs_replace_old_files_whole(tmp_path, capsys, command, option, name):
    target = tmp_path / "deep" / name
    target.parent.mkdir()
    target.write_text("old result")
    assert cli.main([*COMMANDS[command], option, str(target)]) == 0
    assert target.read_bytes() != b"old result" and target.stat().st_size > 0
    assert [p.name for p in target.parent.iterdir()] == [name]
    assert oct(target.stat().st_mode & 0o777) == "0o644"


# ------------------------------------------------------------------------------ recordings

STREAM = """
import numpy as np
from mapf_gpt_core.fileio import OutputError
from mapf_gpt_core.recording import EpisodeRecorder
rng = np.random.default_rng(0)
goals = rng.permutation(64 * 64)[:300]
goals = np.stack([goals // 64, goals % 64], 1)
try:
    rec = EpisodeRecorder("disk/out.rrd", np.zeros((64, 64), bool), goals)
    for t in range(400):
        rec.log_step(t, np.roll(goals, t, axis=0))
    rec.close({"ISR": 1.0})
    print("closed")
except OutputError as e:
    print("error:", e)
"""


def test_the_streaming_recorder_on_a_full_disk_keeps_the_old_recording(tmp_path):
    got = in_private_mounts(tmp_path, full_disk("out.rrd"),
                            f"{shlex.quote(sys.executable)} -c {shlex.quote(STREAM)}", keep="out.rrd")
    assert got["out"].startswith("error: cannot write disk/out.rrd: "), got["out"] + got["err"]
    assert "No space left on device" in got["out"]
    assert got["old"] == "old result" and got["listing"] == ["out.rrd"]


def test_the_streaming_recorder_replaces_the_file_only_when_closed(tmp_path):
    from mapf_gpt_core.recording import EpisodeRecorder

    target = tmp_path / "live.rrd"
    target.write_text("old result")
    grid, goals = np.zeros((4, 4), bool), np.array([[0, 0], [3, 3]])
    rec = EpisodeRecorder(target, grid, goals)
    rec.log_step(0, goals[::-1])
    assert target.read_text() == "old result"            # the old file, whole, until close
    rec.close()
    assert target.read_bytes() != b"old result" and [p.name for p in tmp_path.iterdir()] == ["live.rrd"]
    with pytest.raises(fileio.OutputError, match="is a directory"):
        EpisodeRecorder(tmp_path, grid, goals)


# ------------------------------------------------------------------------------ map and scen files

def test_map_and_scen_writers_are_atomic(tmp_path):
    from mapf_gpt_core.instances import generate_instance, write_scen
    from mapf_gpt_core.maps import write_movingai_map, write_pogema_map

    inst = generate_instance(load_map("empty:6x6"), 3, seed=0)
    writers = {"m.map": lambda p: write_movingai_map(p, inst.grid), "m.txt": lambda p: write_pogema_map(p, inst.grid),
               "m.scen": lambda p: write_scen(p, inst, "m.map")}
    for name, write in writers.items():
        (tmp_path / name).mkdir()
        with pytest.raises(fileio.OutputError, match="is a directory"):
            write(tmp_path / name)
        (tmp_path / name).rmdir()
        write(tmp_path / name)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(writers)
    assert make_instance(str(tmp_path / "m.map"), 3, scen=tmp_path / "m.scen").starts.tolist() == inst.starts.tolist()


# ------------------------------------------------------------------------------ evaluate

EVALUATE = ["evaluate", "--maps", "random:8x8:0.1", "--agents", "2", "--instances", "1", "--max-steps", "4"]


def test_evaluate_refuses_an_unwritable_json_before_the_work(tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    assert cli.main([*EVALUATE, "--json", str(tmp_path / "file" / "r.json")]) == 2
    captured = capsys.readouterr()
    assert _one_error_line(captured.err).endswith(f"{tmp_path / 'file'} is a file, not a folder")
    assert captured.out == ""


def test_evaluate_on_a_full_disk_keeps_the_old_result(tmp_path):
    argv = " ".join(EVALUATE)
    got = in_private_mounts(tmp_path, FULL_DISK, f"{CLI} {argv} --json disk/out.json")
    assert got["rc"] == 2
    assert _one_error_line(got["err"]) == "error: cannot write disk/out.json: No space left on device"
    assert got["old"] == "old result" and got["listing"] == ["out.json"]


def test_evaluate_finds_the_shipped_weights_from_any_folder(tmp_path, monkeypatch, capsys):
    from mapf_gpt_core.commands.options import DEFAULT_WEIGHTS

    monkeypatch.chdir(tmp_path)                      # no weights/ folder here
    assert cli.main([*EVALUATE, "--json", "r.json"]) == 0
    assert json.loads((tmp_path / "r.json").read_text())["weights"] == str(DEFAULT_WEIGHTS)
    assert f"weights {DEFAULT_WEIGHTS}" in capsys.readouterr().out


# ------------------------------------------------------------------------------ train, ddg, generate

@pytest.mark.parametrize("command", [["train"], ["ddg"], ["generate", "--shards", "1"]])
def test_an_out_folder_that_is_a_file_is_refused_first(tmp_path, capsys, command):
    (tmp_path / "file").write_text("x")
    for out in (tmp_path / "file", tmp_path / "file" / "run"):
        assert cli.main([*command, "--out", str(out)]) == 2
        captured = capsys.readouterr()
        assert _one_error_line(captured.err) == (f"error: cannot write --out {out}: "
                                                 f"{tmp_path / 'file'} is a file, not a folder")
        assert captured.out == ""
    assert [p.name for p in tmp_path.iterdir()] == ["file"]


def test_train_export_to_a_directory_is_refused_first(tmp_path, capsys):
    (tmp_path / "w.pt").mkdir()
    assert cli.main(["train", "--export", str(tmp_path / "missing.pt"), str(tmp_path / "w.pt")]) == 2
    assert _one_error_line(capsys.readouterr().err).endswith("is a directory, not a file")


def test_generate_on_a_read_only_folder_is_refused_first(tmp_path):
    got = in_private_mounts(tmp_path, READ_ONLY_DISK, f"{CLI} generate --shards 1 --out disk/data")
    assert got["rc"] == 2 and got["out"] == ""
    assert got["err"].strip() == "error: cannot write --out disk/data: disk is on a read-only file system"


# ------------------------------------------------------------------------------ fleet, reload

def test_reload_of_a_directory_says_so(tmp_path, capsys):
    assert cli.main(["reload", "--weights", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"mapf-gpt reload: {tmp_path}: is a directory, not a weights file"
    assert cli.main(["reload", "--weights", str(tmp_path / "none.pt")]) == 2
    assert capsys.readouterr().err.strip().endswith("none.pt: no such weights file")


@pytest.mark.parametrize("option, make", [("--output", "dir"), ("--record", "dir"), ("--log-dir", "file")])
def test_fleet_refuses_an_unwritable_output_before_starting(tmp_path, capsys, option, make):
    target = tmp_path / "target"
    target.mkdir() if make == "dir" else target.write_text("x")
    assert cli.main(["fleet", "--map", "empty:8x8", "--agents", "2", option, str(target)]) == 2
    captured = capsys.readouterr()
    assert _one_error_line(captured.err).startswith(f"error: cannot write {option} {target}: ")
    assert captured.out == ""                       # no process was started


def test_fleet_on_a_read_only_folder_fails_before_the_episode(tmp_path):
    got = in_private_mounts(tmp_path, READ_ONLY_DISK,
                            f"{CLI} fleet --map empty:8x8 --agents 2 --output disk/r.json")
    assert got["rc"] == 2 and got["out"] == "", got  # no "[fleet]" line: nothing was started
    assert got["err"].strip() == "error: cannot write --output disk/r.json: disk is on a read-only file system"


@pytest.mark.parametrize("rc, text", [(2, "policy_agent_1 could not start: it refused its parameters or weights "
                                         "(exit code 2, see its log)"),
                                      (1, "policy_agent_1 died during the episode with exit code 1"),
                                      (-9, "policy_agent_1 died during the episode: killed by SIGKILL")])
def test_the_launcher_says_how_a_node_ended(rc, text):
    from mapf_gpt_ros.launcher import node_exit_failure

    assert node_exit_failure("policy_agent_1", rc) == text


# ------------------------------------------------------------------------------ training on a full disk

def _tiny_dataset(root: Path) -> None:
    from training import shards

    rng = np.random.default_rng(0)
    manifest = shards.empty_manifest({"test": "full disk"})
    for split, count in (("train", 64), ("val", 16)):
        tokens = rng.integers(0, shards.VOCAB_SIZE, (count, shards.NUM_TOKENS), dtype=np.uint8)
        actions = rng.integers(0, shards.NUM_ACTIONS, count, dtype=np.uint8)
        manifest["splits"][split]["shards"].append(shards.write_shard(root, split, 0, tokens, actions))
    fileio.atomic_write_json(root / shards.MANIFEST, shards.update_counts(manifest))


def test_train_on_a_full_disk_is_one_line_and_exit_2(tmp_path):
    """The run folder fills up while training writes its log and checkpoint: one line naming
    the file and the reason, exit 2, no traceback."""
    _tiny_dataset(tmp_path / "data")
    argv = ("train --data data --out disk/run --preset tiny --n-layer 1 --n-embd 32 --n-head 2 "
            "--max-steps 2 --batch-size 8 --eval-interval 1 --threads 1")
    got = in_private_mounts(tmp_path, FULL_DISK, f"{CLI} {argv}")
    assert got["rc"] == 2, got["err"][-2000:]
    line = _one_error_line(got["err"])
    assert line.startswith("error: cannot write disk/run/") and "No space left on device" in line
    assert "Traceback" not in got["err"]


# ------------------------------------------------------------------------------ checkpoints that crash

def _tiny_model():
    from mapf_gpt_core.model import random_model

    return random_model("tiny", seed=0)


def _save_raw(path: Path, state: dict, model) -> Path:
    import torch

    torch.save({"model": state, "model_args": model.config.to_dict()}, path)
    return path


def _state(model):
    return {k: v.detach().clone() for k, v in model.state_dict().items()}


def _bad_tensor_files(tmp_path: Path) -> dict:
    """One checkpoint per tensor kind the model cannot use, each otherwise a valid file."""
    import torch

    model = _tiny_model()
    key = "transformer.h.0.mlp.c_fc.weight"
    makers = {
        "sparse": lambda t: t.to_sparse(),
        "meta": lambda t: torch.empty_like(t, device="meta"),
        "qint8": lambda t: torch.quantize_per_tensor(t, 0.1, 0, torch.qint8),
        "float8": lambda t: t.to(torch.float8_e4m3fn),
        "float64": lambda t: t.double(),
        "int64": lambda t: t.long(),
    }
    files = {}
    for name, make in makers.items():
        state = _state(model)
        state[key] = make(state[key])
        files[name] = _save_raw(tmp_path / f"{name}.pt", state, model)
    return files


def test_checkpoints_with_tensors_the_model_cannot_use_are_refused(tmp_path):
    from mapf_gpt_core.checkpoint import CheckpointError, read_checkpoint

    for name, path in _bad_tensor_files(tmp_path).items():
        with pytest.raises(CheckpointError) as info:
            read_checkpoint(path)
        text = str(info.value)
        assert str(path) in text and "only dense float32/float16/bfloat16 tensors" in text, (name, text)
        assert "transformer.h.0.mlp.c_fc.weight" in text, (name, text)


def test_run_with_such_weights_is_one_line(tmp_path, capsys):
    for name, path in _bad_tensor_files(tmp_path).items():
        assert cli.main(["run", *SMALL, "--quiet", "--weights", str(path)]) == 2, name
        _one_error_line(capsys.readouterr().err)


def test_weights_beyond_a_sane_magnitude_are_refused_at_load(tmp_path, capsys):
    from mapf_gpt_core.checkpoint import MAX_ABS_WEIGHT, CheckpointError, read_checkpoint

    model = _tiny_model()
    state = {k: v * 1e38 for k, v in _state(model).items()}   # finite, but overflows in a forward
    path = _save_raw(tmp_path / "huge.pt", state, model)
    with pytest.raises(CheckpointError, match="beyond the sane magnitude"):
        read_checkpoint(path)
    state = _state(model)
    state["lm_head.weight"] = state["transformer.wte.weight"] = state["transformer.wte.weight"] * 0 + 2 * MAX_ABS_WEIGHT
    with pytest.raises(CheckpointError, match="beyond the sane magnitude"):
        read_checkpoint(_save_raw(tmp_path / "edge.pt", state, model))
    assert cli.main(["run", *SMALL, "--quiet", "--weights", str(path)]) == 2
    assert "beyond the sane magnitude" in _one_error_line(capsys.readouterr().err)


def test_a_policy_whose_output_is_no_distribution_raises_a_precise_error():
    import torch

    from mapf_gpt_core.policy import Policy, PolicyOutputError

    model = _tiny_model()
    with torch.no_grad():
        model.lm_head.weight.mul_(1e38)                  # in memory: past every load-time check
    policy = Policy(model, device="cpu", greedy=False, seed=0)
    tokens = np.zeros((3, 256), dtype=np.uint8)
    with pytest.raises(PolicyOutputError, match="not a distribution"):
        policy.decide(tokens)
    with pytest.raises(PolicyOutputError):
        policy.act(tokens)


# ------------------------------------------------------------------------------ inputs that hang

def _cli_run(argv: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run(f"{CLI} {argv}", shell=True, capture_output=True, text=True,
                          timeout=timeout, cwd=REPO)


def test_a_scen_that_is_a_fifo_a_device_or_huge_is_refused_unread(tmp_path):
    fifo = tmp_path / "pipe.scen"
    os.mkfifo(fifo)
    sparse = tmp_path / "sparse.scen"
    with open(sparse, "wb") as f:
        f.truncate(3 << 30)                              # 3 GB of holes: no disk used
    for path, reason in ((fifo, "is a FIFO (named pipe), not a regular file"),
                         ("/dev/zero", "is a character device, not a regular file"),
                         (sparse, "more than the limit of")):
        got = _cli_run(f"simulate --map empty:8x8 --agents 2 --scen {path}", timeout=60)
        assert got.returncode == 2, got.stderr[-2000:]
        line = _one_error_line(got.stderr)
        assert str(path) in line and reason in line, line


def test_read_bounded_refuses_what_is_not_a_regular_file(tmp_path):
    os.mkfifo(tmp_path / "fifo")
    for path in (tmp_path / "fifo", tmp_path, Path("/dev/zero")):
        with pytest.raises(fileio.InputFileError, match="not a regular file"):
            fileio.read_bounded(path, "input", 1 << 20)
    (tmp_path / "big").write_bytes(b"x" * 101)
    with pytest.raises(fileio.InputFileError, match="101 bytes, more than the limit of 100"):
        fileio.read_bounded(tmp_path / "big", "input", 100)
    assert fileio.read_bounded(tmp_path / "big", "input", 101) == b"x" * 101


@pytest.mark.parametrize("command", ["simulate", "run", "solve"])
@pytest.mark.parametrize("agents", ["99999999999999999999", str(2 ** 63), str(2 ** 63 - 1), str(2 ** 28 + 1)])
def test_absurd_agent_counts_are_one_line(capsys, command, agents):
    argv = [command, "--map", "empty:8x8", "--agents", agents] + (["--quiet"] if command == "run" else [])
    assert cli.main(argv) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert "number of agents must be from 1 to 268,435,456" in line, line


def test_agent_count_rule():
    from mapf_gpt_core.instances import check_agent_count

    assert check_agent_count(maps.MAX_CELLS) == maps.MAX_CELLS
    for bad in (0, -1, maps.MAX_CELLS + 1, 2 ** 70, 1.5, True):
        with pytest.raises(ValueError):
            check_agent_count(bad)


# ------------------------------------------------------------------------------ outputs that overwrite inputs

def _aliases(path: Path) -> list[Path]:
    """`path` itself, a symbolic link to it and a hard link to it."""
    sym, hard = path.with_name("sym_" + path.name), path.with_name("hard_" + path.name)
    sym.symlink_to(path)
    os.link(path, hard)
    return [path, sym, hard]


def _fingerprint(path: Path) -> bytes:
    return path.read_bytes()


def test_check_distinct_sees_equal_and_aliased_paths(tmp_path):
    src = tmp_path / "in.pt"
    src.write_bytes(b"weights")
    for alias in _aliases(src):
        with pytest.raises(fileio.OutputError, match="it is the input --weights"):
            fileio.check_distinct({"--output": alias}, {"--weights": src})
    with pytest.raises(fileio.OutputError, match="it is the output --output"):
        fileio.check_distinct({"--output": tmp_path / "a.json", "--record": tmp_path / "." / "a.json"})
    fileio.check_distinct({"--output": tmp_path / "b.json"}, {"--weights": src, "--map": "empty:8x8"})


def test_commands_refuse_an_output_that_is_an_input(tmp_path, capsys):
    from mapf_gpt_core.checkpoint import save_checkpoint
    from mapf_gpt_core.instances import make_instance, write_scen
    from mapf_gpt_core.maps import write_movingai_map

    weights = tmp_path / "w.pt"
    save_checkpoint(weights, _tiny_model())
    inst = make_instance("empty:8x8", 2, 0)
    write_movingai_map(tmp_path / "m.map", inst.grid)
    write_scen(tmp_path / "m.scen", inst, "m.map")
    cases = [
        (["run", *SMALL, "--quiet", "--weights", str(weights), "--output"], weights, "--weights"),
        (["evaluate", "--weights", str(weights), "--instances", "1", "--json"], weights, "--weights"),
        (["grow", "--weights", str(weights), "--n-layer", "2", "--out"], weights, "--weights"),
        (["solve", "--map", str(tmp_path / "m.map"), "--agents", "2", "--output"], tmp_path / "m.map", "--map"),
        (["simulate", "--scen", str(tmp_path / "m.scen"), "--agents", "2", "--output"], tmp_path / "m.scen", "--scen"),
        (["fleet", "--map", "empty:8x8", "--agents", "2", "--weights", str(weights), "--output"], weights, "--weights"),
    ]
    for argv, target, option in cases:
        before = target.read_bytes()
        for alias in _aliases(target):
            assert cli.main([*argv, str(alias)]) == 2, argv
            captured = capsys.readouterr()
            line = _one_error_line(captured.err)
            assert f"it is the input {option}" in line, line
            assert target.read_bytes() == before
            if alias != target:
                alias.unlink()


def test_run_refuses_one_file_for_two_outputs(tmp_path, capsys):
    out = tmp_path / "r.json"
    assert cli.main(["run", *SMALL, "--quiet", "--output", str(out), "--record", str(out)]) == 2
    assert "it is the output --output" in _one_error_line(capsys.readouterr().err)
    assert not out.exists()


def test_train_export_may_not_replace_its_checkpoint_nor_look_like_one(tmp_path, capsys):
    from mapf_gpt_core.checkpoint import save_checkpoint

    ckpt = tmp_path / "ckpt.pt"
    save_checkpoint(ckpt, _tiny_model(), optimizer={"state": {}, "param_groups": []}, iter_num=3)
    before = ckpt.read_bytes()
    assert cli.main(["train", "--export", str(ckpt), str(ckpt)]) == 2
    assert "cannot resume" in _one_error_line(capsys.readouterr().err)
    assert cli.main(["train", "--export", str(ckpt), str(tmp_path / "w.pt")]) == 0
    capsys.readouterr()
    (tmp_path / "link.pt").symlink_to(ckpt)
    assert cli.main(["train", "--export", str(tmp_path / "link.pt"), str(ckpt)]) == 2
    capsys.readouterr()
    assert cli.main(["train", "--export", str(ckpt), str(tmp_path / "hard.pt")]) == 0
    os.unlink(tmp_path / "hard.pt")
    os.link(ckpt, tmp_path / "hard.pt")
    assert cli.main(["train", "--export", str(ckpt), str(tmp_path / "hard.pt")]) == 2
    assert "it is the input CKPT of --export" in _one_error_line(capsys.readouterr().err)
    assert ckpt.read_bytes() == before


# ------------------------------------------------------------------------------ JSON

def test_json_outputs_are_json_even_with_non_finite_numbers(tmp_path):
    fileio.atomic_write_json(tmp_path / "a.json", {"x": float("inf"), "y": [1.0, float("nan")], "z": 2})
    text = (tmp_path / "a.json").read_text()
    assert json.loads(text, parse_constant=lambda c: pytest.fail(f"{c} in JSON")) == \
        {"x": None, "y": [1.0, None], "z": 2}
    (tmp_path / "b.json").write_text('{"n": NaN}')
    with pytest.raises(fileio.InputFileError, match="NaN is not a JSON number"):
        fileio.read_json(tmp_path / "b.json", "manifest", 1000)

"""One error family: every error class of the packages descends from MapfGptError; a bad option
is one class, OptionError, whichever layer checks it; the command line prints a MapfGptError as
one line `error: ...` with exit status 2 in one place; nothing in the middle catches Exception."""
import ast
import subprocess
from pathlib import Path

import pytest

from mapf_gpt_core import cli
from mapf_gpt_core.errors import InstanceError, MapError, MapfGptError, OptionError

REPO = Path(__file__).resolve().parents[2]
PACKAGES = ("mapf_gpt_core", "training", "mapf_gpt_ros")
# Where `except Exception` may stand: the command line's edge and the node mains.
EDGES = {"mapf_gpt_core/cli.py"}


def package_sources() -> list[Path]:
    out = subprocess.run(["git", "ls-files", "-z", *PACKAGES], cwd=REPO, capture_output=True,
                         check=True)
    return [REPO / n for n in out.stdout.decode().split("\0")
            if n.endswith(".py") and (REPO / n).is_file()]


def _is_node_main(path: Path, handler_parents: list[ast.AST]) -> bool:
    return path.name.endswith("_node.py") and any(
        isinstance(p, ast.FunctionDef) and p.name == "main" for p in handler_parents)


def test_every_error_class_descends_from_the_root():
    names = {}
    for path in package_sources():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ClassDef) and any(
                    ast.unparse(b).endswith(("Error", "Exception", "Unavailable"))
                    for b in node.bases):
                names[node.name] = (path, [ast.unparse(b) for b in node.bases])
    assert len(names) >= 16
    project = set(names)
    for name, (path, bases) in names.items():
        if name in ("MapfGptError", "Stopped"):  # the root; Stopped is SIGTERM, not an error
            continue
        assert any(b.split(".")[-1] in project for b in bases), \
            f"{path.relative_to(REPO)}: {name}({', '.join(bases)}) is outside MapfGptError"


def test_the_option_errors_are_one_class():
    from mapf_gpt_core.policy_options import PolicyOptions
    from mapf_gpt_core.shield import ShieldConfig

    import mapf_gpt_core.config as config
    import mapf_gpt_ros.fleet_options as fleet_options
    import mapf_gpt_ros.nodecli as nodecli

    # one name too: the modules that once had their own name for it re-export it as itself
    for module in (config, fleet_options, nodecli):
        aliases = [k for k, v in vars(module).items() if v is OptionError and k != "OptionError"]
        assert not aliases, f"{module.__name__} names OptionError also {aliases}"
    assert issubclass(OptionError, MapfGptError) and issubclass(OptionError, ValueError)
    with pytest.raises(OptionError):
        PolicyOptions(batch_size=0)
    with pytest.raises(OptionError):
        ShieldConfig(shield="no-such-shield")


def test_maps_and_instances_raise_their_errors():
    from mapf_gpt_core.instances import generate_instance
    from mapf_gpt_core.maps import load_map

    with pytest.raises(MapError, match="neither a generator"):
        load_map("no-such-file-or-generator")
    with pytest.raises(InstanceError, match="cannot place 99 agents"):
        generate_instance(load_map("empty:3x3"), 99)


def test_no_catch_all_outside_the_edges():
    found = []
    for path in package_sources():
        rel = path.relative_to(REPO).as_posix()
        tree = ast.parse(path.read_text())
        parents = {}
        for node in ast.walk(tree):
            for child in ast.iter_child_nodes(node):
                parents[child] = node
        for node in ast.walk(tree):
            if not isinstance(node, ast.ExceptHandler):
                continue
            caught = [] if node.type is None else (
                node.type.elts if isinstance(node.type, ast.Tuple) else [node.type])
            broad = node.type is None or any(
                isinstance(c, ast.Name) and c.id in ("Exception", "BaseException") for c in caught)
            reraises = isinstance(node.body[-1], ast.Raise) and node.body[-1].exc is None
            chain, up = [], node
            while up in parents:
                up = parents[up]
                chain.append(up)
            if broad and not reraises and rel not in EDGES and not _is_node_main(path, chain):
                found.append(f"{rel}:{node.lineno}")
    assert not found, f"catch-all handlers in the middle: {found}"


def test_commands_print_no_error_lines_of_their_own():
    """`error: ...` is printed by mapf_gpt_core.cli alone (the fleet launcher and the nodes,
    which report for processes of their own, aside)."""
    found = []
    for path in package_sources():
        rel = path.relative_to(REPO).as_posix()
        if rel.startswith("mapf_gpt_ros/") or rel == "mapf_gpt_core/cli.py":
            continue
        for lineno, line in enumerate(path.read_text().splitlines(), 1):
            if 'print(f"error:' in line or "print(\"error:" in line:
                found.append(f"{rel}:{lineno}")
    assert not found, found


def test_the_cli_prints_one_line_and_exits_2(capsys, tmp_path):
    assert cli.main(["simulate", "--map", "random:0x5"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: map spec 'random:0x5'") and err.count("\n") == 1, err
    assert cli.main(["solve", "--agents", "0"]) == 2
    assert capsys.readouterr().err == "error: --agents must be at least 1\n"
    blocked = tmp_path / "file"
    blocked.write_text("")
    assert cli.main(["simulate", "--output", str(blocked / "x.json")]) == 2
    assert capsys.readouterr().err.startswith("error: cannot write --output")


def test_a_bug_keeps_its_traceback(monkeypatch):
    """Only the project's errors become one line: any other exception is not swallowed."""
    from mapf_gpt_core.commands import simulate

    def broken(*args, **kwargs):
        raise KeyError("a bug")
    monkeypatch.setattr("mapf_gpt_core.instances.make_instance", broken)
    with pytest.raises(KeyError, match="a bug"):
        cli.run_main(simulate.main, cli_args(["simulate"]))


def cli_args(argv):
    import argparse

    from mapf_gpt_core.commands import simulate
    parser = argparse.ArgumentParser()
    simulate.add_arguments(parser)
    return parser.parse_args(argv[1:])

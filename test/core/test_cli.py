"""The `mapf-gpt` dispatcher: the core discovers every layer's subcommands and names none."""
import ast
from pathlib import Path

import mapf_gpt_core
from mapf_gpt_core import cli

CORE = Path(mapf_gpt_core.__file__).parent


def test_every_layer_registers_its_subcommands():
    commands = cli.discover()
    assert {"run", "solve", "simulate"} <= commands.keys()  # core
    assert {"generate", "train", "evaluate", "ddg"} <= commands.keys()  # training
    assert {"fleet", "reload", "demo"} <= commands.keys()  # ROS
    for name, (module, text) in commands.items():
        assert module.split(".")[0] in ("mapf_gpt_core", "training", "mapf_gpt_ros"), name
        assert text, name


def test_the_core_names_no_upper_layer():
    """No module of mapf_gpt_core imports training or mapf_gpt_ros, nor names one as a string."""
    offenders = []
    for path in CORE.rglob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            elif isinstance(node, ast.Constant) and isinstance(node.value, str):
                names = [node.value] if node.value.startswith(("training.", "mapf_gpt_ros.")) else []
            offenders += [f"{path.relative_to(CORE)}: {n}" for n in names
                          if n.split(".")[0] in ("training", "mapf_gpt_ros")]
    assert offenders == []


def test_an_unknown_subcommand_is_a_usage_error(capsys):
    try:
        cli.main(["no-such-command"])
    except SystemExit as exc:
        assert exc.code == 2
    else:
        raise AssertionError("an unknown subcommand was accepted")
    assert "invalid choice" in capsys.readouterr().err


def test_shipped_weights_resolve_as_package_data():
    from mapf_gpt_core.commands.options import DEFAULT_WEIGHTS

    assert DEFAULT_WEIGHTS.name == "default.pt" and DEFAULT_WEIGHTS.is_file()

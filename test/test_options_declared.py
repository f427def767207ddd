"""Every option of every `mapf-gpt` subcommand is one config dataclass field: this lists each
subcommand's options and fails on a flag that was declared with a bare `add_argument` instead
of coming from a config through `mapf_gpt_core.config.add_options`."""
import argparse
import dataclasses
import importlib

import pytest

from mapf_gpt_core import cli
from mapf_gpt_core.config import CONFIG_FIELD

COMMANDS = cli.discover()


def options_of(parser: argparse.ArgumentParser, prefix: str = ""):
    """(command path, action) for every option of `parser` and of its sub-parsers."""
    for action in parser._actions:
        if isinstance(action, argparse._HelpAction):
            continue
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from options_of(sub, f"{prefix} {name}")
            continue
        yield prefix, action


def parser_of(name: str) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=f"mapf-gpt {name}")
    importlib.import_module(COMMANDS[name][0]).add_arguments(parser)
    return parser


def test_every_layer_registers_its_commands():
    assert {"simulate", "run", "solve", "generate", "train", "dataset", "evaluate", "grow", "ddg",
            "benchmark", "demo", "fleet", "reload"} <= set(COMMANDS)


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_every_option_is_a_config_field(name):
    found = list(options_of(parser_of(name), name))
    assert found, f"{name} has no options"
    bare = [f"{where}: {'/'.join(a.option_strings) or a.dest}" for where, a in found
            if getattr(a, CONFIG_FIELD, None) is None]
    assert not bare, f"options declared outside a config: {bare}"
    for where, action in found:
        cls, field_name = getattr(action, CONFIG_FIELD)
        field = {f.name: f for f in dataclasses.fields(cls)}[field_name]
        assert "help" in field.metadata and action.dest == field_name, (where, action.dest)


def test_a_bare_flag_is_caught():
    """The check above can fail: a parser with one bare add_argument is reported."""
    parser = argparse.ArgumentParser()
    parser.add_argument("--bare")
    assert [a.dest for _, a in options_of(parser) if getattr(a, CONFIG_FIELD, None) is None] == ["bare"]

"""Dataclass fields make the command-line options: one default, one help, one type."""
import argparse
from dataclasses import dataclass

import pytest

from mapf_gpt_core.config import add_options, from_args, option


@dataclass
class Example:
    agents: int = option(16, "number of agents")
    weights: str | None = option(None, "checkpoint file")
    greedy: bool = option(False, "take the most likely action")
    record: bool = option(True, "write a recording")
    precision: str = option("auto", "inference precision", choices=["auto", "float32"])
    seeds: list[int] = option([1, 2], "seeds")


def parse(argv, **kw):
    parser = argparse.ArgumentParser()
    add_options(parser, Example, **kw)
    return from_args(Example, parser.parse_args(argv))


def test_defaults_come_from_the_dataclass():
    assert parse([]) == Example()


def test_each_kind_of_field_parses():
    got = parse(["--agents", "8", "--weights", "w.pt", "--greedy", "--no-record",
                 "--precision", "float32", "--seeds", "5", "6", "7"])
    assert got == Example(8, "w.pt", True, False, "float32", [5, 6, 7])


def test_choices_are_enforced(capsys):
    with pytest.raises(SystemExit):
        parse(["--precision", "float64"])
    assert "invalid choice" in capsys.readouterr().err


def test_a_command_may_override_a_default_and_skip_fields():
    got = parse([], defaults={"agents": 32}, skip=("seeds",))
    assert got.agents == 32 and got.seeds == [1, 2]


def test_list_defaults_are_not_shared_between_instances():
    a, b = Example(), Example()
    a.seeds.append(3)
    assert b.seeds == [1, 2]

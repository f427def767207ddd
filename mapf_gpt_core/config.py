"""One definition of each option: dataclass fields that make the argparse options (and the ROS
node parameters, in mapf_gpt_ros), in the spirit of nanoGPT's GPTConfig.

    @dataclass
    class PolicyOptions:
        greedy: bool = option(False, "take the most likely action")
        batch_size: int | None = option(None, "agents per model call")

    add_options(parser, PolicyOptions)      # --greedy, --batch-size
    opts = from_args(PolicyOptions, args)   # PolicyOptions(greedy=..., batch_size=...)

A field's default, help and choices live in the field; the flag is the field name with dashes.
"""
from __future__ import annotations

import argparse
import dataclasses
import types
import typing

from mapf_gpt_core.errors import OptionError


# The attribute of an argparse action made by `add_options`: (config class, field name).
CONFIG_FIELD = "config_field"


def int_list(text: str, what: str) -> list[int]:
    """`"16,24,32"` -> [16, 24, 32]; OptionError naming the option `what` unless all are
    positive integers."""
    try:
        values = [int(x) for x in str(text).split(",") if x.strip()]
    except ValueError:
        raise OptionError(f"{what} must be comma-separated integers, got {text!r}") from None
    if not values or min(values) < 1:
        raise OptionError(f"{what} must list positive integers, got {text!r}")
    return values


def option(default, help: str, *, choices=None, flag: str | None = None,
           metavar: str | tuple[str, ...] | None = None, group: str | None = None,
           nargs: int | None = None, required: bool = False, positional: bool = False):
    """A dataclass field with its command-line help. Mutable defaults (lists) are copied.
    `group` puts the option under that titled argument group of --help; `nargs` takes a
    fixed number of values (the field is then a `list[T] | None`); `required` makes the flag
    mandatory; `positional` makes it a positional argument named by the field."""
    meta = {"help": help, "choices": choices, "flag": flag, "metavar": metavar}
    if group is not None:
        meta["group"] = group
    if nargs is not None:
        meta["nargs"] = nargs
    if required:
        meta["required"] = True
    if positional:
        meta["positional"] = True
    if isinstance(default, (list, dict, set)):
        return dataclasses.field(default_factory=lambda: type(default)(default), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def field_type(cls, f: dataclasses.Field):
    """(base type, optional) of a field: `int | None` -> (int, True); `list[int]` -> (list, False)."""
    hint = typing.get_type_hints(cls)[f.name]
    args = typing.get_args(hint)
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        inner = [a for a in args if a is not type(None)]
        if len(inner) != 1:
            raise TypeError(f"{cls.__name__}.{f.name}: only `T | None` unions are options")
        return inner[0], True
    if origin is list:
        return list, False
    return hint, False


def default_of(f: dataclasses.Field):
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return f.default


def flag_of(f: dataclasses.Field) -> str:
    return f.metadata.get("flag") or "--" + f.name.replace("_", "-")


def add_options(parser, cls, skip: tuple[str, ...] = (), defaults: dict | None = None,
                only: tuple[str, ...] | None = None, help: dict | None = None,
                grouped: bool = True) -> None:
    """One argparse option per field of `cls` (except `skip`; with `only`, just those), into a
    parser or group. `defaults` / `help` override a field's default / help for this command
    only (shown in --help). Fields with a `group` go into argument groups of that title, made in
    the order fields name them (unless `grouped` is False: all go into `parser`). Each option's
    argparse action carries (cls, field name) as its CONFIG_FIELD attribute."""
    defaults = defaults or {}
    help = help or {}
    groups: dict[str, object] = {}
    for f in dataclasses.fields(cls):
        if f.name in skip or "help" not in f.metadata or (only is not None and f.name not in only):
            continue
        target = parser
        title = f.metadata.get("group") if grouped else None
        if title is not None:
            if title not in groups:
                groups[title] = parser.add_argument_group(title)
            target = groups[title]
        base, _ = field_type(cls, f)
        default = defaults.get(f.name, default_of(f))
        kwargs = {"dest": f.name, "default": default, "help": help.get(f.name, f.metadata["help"])}
        if f.metadata.get("metavar"):
            kwargs["metavar"] = f.metadata["metavar"]
        if base is bool:
            kwargs["action"] = "store_true" if default is False else argparse.BooleanOptionalAction
        elif f.metadata.get("nargs") is not None:
            element = typing.get_args(base)
            kwargs.update(type=element[0] if element else str, nargs=f.metadata["nargs"])
        elif base is list:
            hint = typing.get_type_hints(cls)[f.name]
            kwargs.update(type=typing.get_args(hint)[0], nargs="*")
        else:
            kwargs["type"] = base
            if f.metadata.get("choices"):
                kwargs["choices"] = f.metadata["choices"]
        if f.metadata.get("required"):
            kwargs["required"] = True
        if f.metadata.get("positional"):
            del kwargs["dest"], kwargs["default"]
            action = target.add_argument(f.name, **kwargs)
        else:
            action = target.add_argument(flag_of(f), **kwargs)
        setattr(action, CONFIG_FIELD, (cls, f.name))


def from_args(cls, args: argparse.Namespace, **overrides):
    """Build `cls` from the parsed options that it declares (missing ones keep defaults)."""
    values = {f.name: getattr(args, f.name) for f in dataclasses.fields(cls)
              if hasattr(args, f.name)}
    values.update(overrides)
    return cls(**values)

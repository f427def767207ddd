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


class ConfigError(ValueError):
    """An option value that cannot be used (out of range, inconsistent with another option)."""


def int_list(text: str, what: str) -> list[int]:
    """`"16,24,32"` -> [16, 24, 32]; ConfigError naming the option `what` unless all are
    positive integers."""
    try:
        values = [int(x) for x in str(text).split(",") if x.strip()]
    except ValueError:
        raise ConfigError(f"{what} must be comma-separated integers, got {text!r}") from None
    if not values or min(values) < 1:
        raise ConfigError(f"{what} must list positive integers, got {text!r}")
    return values


def option(default, help: str, *, choices=None, flag: str | None = None,
           metavar: str | tuple[str, ...] | None = None, group: str | None = None,
           nargs: int | None = None):
    """A dataclass field with its command-line help. Mutable defaults (lists) are copied.
    `group` puts the option under that titled argument group of --help; `nargs` takes a
    fixed number of values (the field is then a `list[T] | None`)."""
    meta = {"help": help, "choices": choices, "flag": flag, "metavar": metavar}
    if group is not None:
        meta["group"] = group
    if nargs is not None:
        meta["nargs"] = nargs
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


def add_options(parser, cls, skip: tuple[str, ...] = (), defaults: dict | None = None) -> None:
    """One argparse option per field of `cls` (except `skip`), into a parser or group.
    `defaults` overrides a field's default for this command only (shown in --help). Fields
    with a `group` go into argument groups of that title, made in the order fields name them."""
    defaults = defaults or {}
    groups: dict[str, object] = {}
    for f in dataclasses.fields(cls):
        if f.name in skip or "help" not in f.metadata:
            continue
        target = parser
        title = f.metadata.get("group")
        if title is not None:
            if title not in groups:
                groups[title] = parser.add_argument_group(title)
            target = groups[title]
        base, _ = field_type(cls, f)
        default = defaults.get(f.name, default_of(f))
        kwargs = {"dest": f.name, "default": default, "help": f.metadata["help"]}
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
        target.add_argument(flag_of(f), **kwargs)


def from_args(cls, args: argparse.Namespace, **overrides):
    """Build `cls` from the parsed options that it declares (missing ones keep defaults)."""
    values = {f.name: getattr(args, f.name) for f in dataclasses.fields(cls)
              if hasattr(args, f.name)}
    values.update(overrides)
    return cls(**values)

"""Node parameters from option dataclasses: `--help`, `--name value` flags and ROS arguments.

A node's parameters are the fields of one or more dataclasses made with
mapf_gpt_core.config.option (PolicyOptions, SimulatorOptions, ...), so a default and its help
live in exactly one place for the `mapf-gpt` commands and the nodes alike. Every parameter
can be set as a flag (`--action-timeout 2`), the ROS way (`--ros-args -p action_timeout:=2.0`
or a node-scoped `--params-file`); flags win. An unset optional field (`None`) is "" for a
string and -1 for an integer on the ROS side. Parsing needs no rclpy.init (`--help` never
touches DDS).
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
from dataclasses import dataclass, field

from mapf_gpt_core.config import default_of, field_type
from mapf_gpt_core.errors import OptionError

UNSET_INT = -1  # an optional integer left unset, on the ROS side
UNSET_STR = ""




@dataclass
class Param:
    name: str          # ROS parameter name (snake_case); the flag is --name-with-dashes
    default: object    # ROS-side default; also fixes the type: bool, int, float, str or list[int]
    help: str
    choices: list | None = None
    optional: bool = False   # None in the dataclass <-> UNSET_INT / UNSET_STR here
    read_only: bool = False  # start-up only: `ros2 param set` is refused with the reason
    kind: type = str

    @property
    def flag(self) -> str:
        return "--" + self.name.replace("_", "-")

    def to_python(self, value):
        """ROS value -> dataclass value (the unset sentinel -> None)."""
        if self.kind is list:
            return [int(v) for v in (value or [])]
        if self.optional and value in (UNSET_INT, UNSET_STR):
            return None
        if self.kind is float:
            return float(value)
        return value

    def to_ros(self, value):
        if value is None:
            return UNSET_STR if self.kind is str else UNSET_INT
        if self.kind is float:
            return float(value)
        if self.kind is list:
            return [int(v) for v in value]
        return value


LIVE_HINT = "live: `ros2 param set` applies it at once"
READ_ONLY_REASON = "start-up only: restart the node to change it"


def params_of(cls, skip: tuple[str, ...] = (), live: tuple[str, ...] = (),
              helps: dict | None = None) -> list[Param]:
    """One Param per field of the option dataclass `cls` (except `skip`); fields not in
    `live` are read-only once the node runs; `helps` rewords a field for this node."""
    out = []
    for f in dataclasses.fields(cls):
        if f.name in skip or "help" not in f.metadata:
            continue
        base, optional = field_type(cls, f)
        p = Param(f.name, None, (helps or {}).get(f.name, f.metadata["help"]), choices=f.metadata.get("choices"),
                  optional=optional, read_only=f.name not in live, kind=base)
        p.default = p.to_ros(default_of(f))
        out.append(p)
    return out


def to_options(cls, values: dict, **overrides):
    """The option dataclass `cls` from declared parameter values (ROS side -> Python)."""
    names = {f.name for f in dataclasses.fields(cls)}
    kwargs = {k: v for k, v in values.items() if k in names}
    kwargs.update(overrides)
    return cls(**kwargs)


@dataclass
class NodeCommand:
    prog: str
    description: str
    params: list[Param] = field(default_factory=list)

    def param(self, name: str) -> Param:
        for p in self.params:
            if p.name == name:
                return p
        raise KeyError(name)

    def parse(self, argv: list[str] | None = None) -> tuple[dict, list[str]]:
        """-> (parameter overrides from flags, ROS side values; the ROS argv for rclpy.init)."""
        argv = sys.argv[1:] if argv is None else list(argv)
        ros_args: list[str] = []
        if "--ros-args" in argv:
            i = argv.index("--ros-args")
            argv, ros_args = argv[:i], argv[i:]
        parser = argparse.ArgumentParser(
            prog=self.prog, description=self.description,
            epilog="Every option is also a ROS parameter of the same name with underscores: "
                   "`--ros-args -p name:=value` and node-scoped `--params-file` YAML work too "
                   "(flags win). Unset optional values are \"\" (text) or -1 (numbers).")
        for p in self.params:
            text = f"{p.help} (default: {p.default!r}{'' if p.read_only else '; ' + LIVE_HINT})"
            if p.kind is bool:
                parser.add_argument(p.flag, dest=p.name, type=_parse_bool, default=None,
                                    metavar="{true,false}", help=text)
            elif p.kind is list:
                parser.add_argument(p.flag, dest=p.name, type=int, nargs="*", default=None, help=text)
            else:
                parser.add_argument(p.flag, dest=p.name, type=p.kind, default=None,
                                    choices=p.choices, help=text)
        args = parser.parse_args(argv)
        overrides = {p.name: getattr(args, p.name) for p in self.params
                     if getattr(args, p.name) is not None}
        return overrides, ros_args

    def overrides_for(self, flags: dict, names=None) -> list:
        """rclpy Parameters of the flag values, for Node(parameter_overrides=...): they beat
        `--ros-args -p` and --params-file, and read-only parameters still take them."""
        from rclpy.parameter import Parameter

        wanted = None if names is None else set(names)
        return [Parameter(p.name, value=p.to_ros(flags[p.name])) for p in self.params
                if p.name in flags and (wanted is None or p.name in wanted)
                and not (p.kind is list and not flags[p.name])]

    def declare(self, node, names=None) -> dict:
        """Declare the parameters (all, or `names`) on `node` and return their values, Python
        side (None for unset). Overrides (flags, -p, YAML) were given to the node at creation."""
        from rclpy.exceptions import (InvalidParameterTypeException,
                                      InvalidParameterValueException,
                                      ParameterUninitializedException)
        from rclpy.parameter import Parameter

        values = {}
        for p in self.params:
            if names is not None and p.name not in names:
                continue
            try:
                if p.kind is list:
                    # An empty list has no type for rclpy to infer: declare the type itself.
                    ptype = Parameter.Type.INTEGER_ARRAY
                    node.declare_parameter(p.name, p.default or ptype, _descriptor(p, ptype))
                    try:
                        value = node.get_parameter(p.name).value
                    except ParameterUninitializedException:  # declared by type, no value
                        value = []
                else:
                    node.declare_parameter(p.name, p.default, _descriptor(p, None))
                    value = node.get_parameter(p.name).value
            except (InvalidParameterTypeException, InvalidParameterValueException) as exc:
                raise OptionError(f"parameter {p.name}: {exc}") from None
            if p.choices and value not in p.choices:
                raise OptionError(f"parameter {p.name}={value!r} is not one of {p.choices}")
            values[p.name] = p.to_python(value)
        return values


def _descriptor(p: Param, ptype):
    from rcl_interfaces.msg import ParameterDescriptor

    text = p.help + (f" (one of {', '.join(map(str, p.choices))})" if p.choices else "")
    d = ParameterDescriptor(description=text, read_only=p.read_only)
    if p.read_only:
        d.additional_constraints = READ_ONLY_REASON
    if ptype is not None:
        d.type = ptype.value
    return d


def _parse_bool(text: str) -> bool:
    value = text.strip().lower()
    if value in ("1", "true", "yes", "on"):
        return True
    if value in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")


def argv_of(*option_objects, skip: tuple[str, ...] = ()) -> list[str]:
    """Node flags (`--name value ...`) that carry option dataclass objects to a node process:
    the launcher's side of `NodeCommand.parse`."""
    argv: list[str] = []
    for obj in option_objects:
        for p in params_of(type(obj)):
            if p.name in skip:
                continue
            value = p.to_ros(getattr(obj, p.name))
            if p.kind is list:
                argv += [p.flag, *map(str, value)] if value else []
            elif p.kind is bool:
                argv += [p.flag, "true" if value else "false"]
            else:
                argv += [p.flag, str(value)]
    return argv

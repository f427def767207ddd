"""Command lines of the node console scripts: `--help`, `--name value` flags and ROS arguments.

Every node parameter can be set either as a flag (`--action-timeout 2`) or the ROS way
(`--ros-args -p action_timeout:=2.0`); flags win. Parsing happens before rclpy is imported, so
`--help` is instant and works without a ROS environment.
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, field


@dataclass
class Param:
    name: str          # ROS parameter name (snake_case); the flag is --name-with-dashes
    default: object    # also fixes the type: bool, int, float, str or list[int]
    help: str
    choices: list | None = None


@dataclass
class NodeCommand:
    prog: str
    description: str
    params: list[Param] = field(default_factory=list)

    def parse(self, argv: list[str] | None = None) -> tuple[dict, list[str]]:
        """-> (parameter overrides from flags, the remaining ROS argv for rclpy.init)."""
        argv = sys.argv[1:] if argv is None else list(argv)
        ros_args: list[str] = []
        if "--ros-args" in argv:
            i = argv.index("--ros-args")
            argv, ros_args = argv[:i], argv[i:]
        parser = argparse.ArgumentParser(
            prog=self.prog, description=self.description,
                        epilog="Every option is also a ROS parameter of the same name with underscores: "
                   "`--ros-args -p name:=value` works too (flags win).")
        for p in self.params:
            flag = "--" + p.name.replace("_", "-")
            if isinstance(p.default, bool):
                parser.add_argument(flag, dest=p.name, type=_parse_bool, default=None,
                                    metavar="{true,false}", help=f"{p.help} (default: {p.default})")
            elif isinstance(p.default, list):
                parser.add_argument(flag, dest=p.name, type=int, nargs="*", default=None,
                                    help=f"{p.help} (default: {p.default})")
            else:
                parser.add_argument(flag, dest=p.name, type=type(p.default), default=None,
                                    choices=p.choices, help=f"{p.help} (default: {p.default!r})")
        args = parser.parse_args(argv)
        overrides = {p.name: getattr(args, p.name) for p in self.params
                     if getattr(args, p.name) is not None}
        return overrides, ros_args

    def declare(self, node, overrides: dict) -> dict:
        """Declare every parameter on `node` (flag values as overrides) and return the values."""
        from rclpy.parameter import Parameter

        values = {}
        for p in self.params:
            default = overrides.get(p.name, p.default)
            if isinstance(p.default, list):
                ptype = Parameter.Type.INTEGER_ARRAY
                # An empty list has no type for rclpy to infer: declare the type itself.
                node.declare_parameter(p.name, [int(v) for v in default] if default else ptype,
                                       _descriptor(p, ptype))
                try:
                    values[p.name] = [int(v) for v in node.get_parameter(p.name).value or []]
                except Exception:  # ParameterUninitializedException: declared without a value
                    values[p.name] = []
            else:
                node.declare_parameter(p.name, default, _descriptor(p, None))
                values[p.name] = node.get_parameter(p.name).value
            if p.name in overrides:  # flags beat --ros-args -p
                node.set_parameters([Parameter(p.name, value=overrides[p.name])])
                values[p.name] = node.get_parameter(p.name).value
            if p.choices and values[p.name] not in p.choices:
                raise ValueError(f"parameter {p.name}={values[p.name]!r} is not one of {p.choices}")
        return values


def _descriptor(p: Param, ptype):
    from rcl_interfaces.msg import ParameterDescriptor

    d = ParameterDescriptor(description=p.help)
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

"""The project's errors: one root, so that the command line turns every problem a user can fix
into one line and exit status 2 in one place (mapf_gpt_core.cli), while a bug (any other
exception) still shows its traceback.

    MapfGptError                  the root; caught only at the CLI edge and in the node mains
    ├── OptionError               an option that cannot be used, wherever it is checked: a
    │                             config field, a command-line flag, a ROS parameter
    ├── MapError (MapSizeError)   a map that cannot be read, made or held in memory
    ├── InstanceError             agents that cannot be read (scen) or placed on the map
    └── the layers' own: CheckpointError, OutputError, PlanError, DatasetError, BenchmarkError,
        SuiteError, RunStateError, MessageError, NamespaceError, NameTakenError

Each subclass also derives from the builtin error it refines (ValueError, OSError,
RuntimeError), so code that catches those keeps working.
"""
from __future__ import annotations


class MapfGptError(Exception):
    """A problem with the user's input, files or environment, said in one line."""


class OptionError(MapfGptError, ValueError):
    """An option value that cannot be used (out of range, an unknown name, inconsistent with
    another option), from a config dataclass, a command-line flag or a ROS parameter."""


class MapError(MapfGptError, ValueError):
    """A map that cannot be read or made: an unreadable or malformed file, a bad spec."""


class MapSizeError(MapError):
    """A map too large to hold: over the cell limit, or over the free memory."""


class InstanceError(MapfGptError, ValueError):
    """Agents that cannot be read (a malformed scen) or placed (too many, on an obstacle,
    off the map, sharing a cell, a goal out of reach)."""

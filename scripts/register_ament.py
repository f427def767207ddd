"""Registers the editable venv install of mapf_gpt_ros in the ament index, as colcon would.

pip's editable install puts neither the package marker nor package.xml under the venv prefix,
and it puts the executables in bin/. This writes what ROS tools look for in a prefix:
  share/ament_index/resource_index/packages/mapf_gpt_ros   (get_package_prefix)
  share/mapf_gpt_ros/package.xml -> the repository's       (get_package_share_directory)
  lib/mapf_gpt_ros/<executable> -> bin/<executable>        (`ros2 run` lookup)
and makes .venv/bin/activate put the venv on AMENT_PREFIX_PATH (restored by deactivate).
Idempotent; run by scripts/setup.sh with the venv's Python.

Usage: python scripts/register_ament.py [PREFIX]   (default: this interpreter's sys.prefix)
"""
from __future__ import annotations

import os
import shutil
import sys
from importlib.metadata import distribution
from pathlib import Path

PACKAGE = "mapf_gpt_ros"
ROOT = Path(__file__).resolve().parents[1]
ACTIVATE_MARK = "# >>> mapf_gpt_ros: the venv is an ament prefix (scripts/register_ament.py)"
ACTIVATE_END = "# <<< mapf_gpt_ros"
# Appended to bin/activate. The venv's deactivate is renamed and wrapped so that it restores
# AMENT_PREFIX_PATH as it does PATH. activate redefines deactivate before its own
# `deactivate nondestructive`, so a second `source` undoes the first one's change here.
ACTIVATE_BLOCK = f"""{ACTIVATE_MARK}
_mapf_gpt_restore_ament () {{
    if [ "${{_MAPF_GPT_OLD_AMENT_PREFIX_PATH-}}" = "__unset__" ]; then
        unset AMENT_PREFIX_PATH
    elif [ -n "${{_MAPF_GPT_OLD_AMENT_PREFIX_PATH+set}}" ]; then
        export AMENT_PREFIX_PATH="$_MAPF_GPT_OLD_AMENT_PREFIX_PATH"
    fi
    unset _MAPF_GPT_OLD_AMENT_PREFIX_PATH
}}
_mapf_gpt_restore_ament
_MAPF_GPT_OLD_AMENT_PREFIX_PATH="${{AMENT_PREFIX_PATH-__unset__}}"
export AMENT_PREFIX_PATH="$VIRTUAL_ENV${{AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}}"
eval "_mapf_gpt_venv_deactivate () $(declare -f deactivate | tail -n +2)"
deactivate () {{
    _mapf_gpt_venv_deactivate "$@"
    if [ "${{1:-}}" != "nondestructive" ]; then
        _mapf_gpt_restore_ament
        unset -f _mapf_gpt_venv_deactivate _mapf_gpt_restore_ament
    fi
}}
{ACTIVATE_END}
"""


def executables() -> list[str]:
    """The console scripts setup.py declares, read back from the installed distribution."""
    return sorted(ep.name for ep in distribution(PACKAGE).entry_points
                  if ep.group == "console_scripts")


def register(prefix: Path) -> list[Path]:
    written = []
    marker = prefix / "share/ament_index/resource_index/packages" / PACKAGE
    marker.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(ROOT / "resource" / PACKAGE, marker)
    share = prefix / "share" / PACKAGE
    share.mkdir(parents=True, exist_ok=True)
    manifest = share / "package.xml"   # a link, like the editable install's code
    if manifest.is_symlink() or manifest.exists():
        manifest.unlink()
    manifest.symlink_to(ROOT / "package.xml")
    written += [marker, share / "package.xml"]
    rviz = share / "rviz"            # share/mapf_gpt_ros/rviz/*.rviz, as setup.py installs them
    if rviz.is_symlink() or rviz.exists():
        rviz.unlink() if rviz.is_symlink() else shutil.rmtree(rviz)
    rviz.symlink_to(ROOT / "rviz")
    written.append(rviz)

    lib = prefix / "lib" / PACKAGE
    lib.mkdir(parents=True, exist_ok=True)
    names = executables()
    for stale in lib.iterdir():   # an executable setup.py no longer declares
        if stale.is_symlink() and stale.name not in names:
            stale.unlink()
    for name in names:
        target = prefix / "bin" / name
        if not target.exists():
            raise SystemExit(f"register_ament: {target} is missing (is the project installed "
                             f"in {prefix}? run scripts/setup.sh)")
        link = lib / name
        if link.is_symlink() or link.exists():
            link.unlink()
        link.symlink_to(os.path.relpath(target, lib))
        written.append(link)

    activate = prefix / "bin" / "activate"
    if activate.exists():
        text = activate.read_text()
        if ACTIVATE_MARK in text:   # replace an older block
            head, _, rest = text.partition(ACTIVATE_MARK)
            text = head + rest.partition(ACTIVATE_END + "\n")[2]
        activate.write_text(text.rstrip("\n") + "\n\n" + ACTIVATE_BLOCK)
        written.append(activate)
    return written


def main(argv: list[str]) -> int:
    prefix = Path(argv[0]).resolve() if argv else Path(sys.prefix)
    for path in register(prefix):
        print(f"[register_ament] {path.relative_to(prefix)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))

"""The ROS toolchain finds mapf_gpt_ros: in the venv after
`source .venv/bin/activate`, and in a colcon workspace built with the README's command.

Lookups are the ones `ros2 run` and `ros2 pkg prefix` make: ament_index_python's
get_package_prefix, then <prefix>/lib/<package>/<executable>.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from importlib.metadata import distribution
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
VENV = Path(sys.prefix)
NODE_EXECUTABLES = {"simulator_node", "policy_node", "recorder_node", "marker_node"}
# docs/ROS.md, "Packages, executables and a colcon workspace": colcon does not descend into a package's folder, so the interface
# package inside this one is named as a second base path.
COLCON_BUILD = "colcon build --base-paths src/mapf_gpt_ros src/mapf_gpt_ros/msg_schemas"

LOOKUP = """
import json, os, sys
from ament_index_python.packages import get_package_prefix, get_package_share_directory
prefix = get_package_prefix("mapf_gpt_ros")
lib = os.path.join(prefix, "lib", "mapf_gpt_ros")
import mapf_gpt_ros, mapf_gpt_msgs.msg, mapf_gpt_weights
print(json.dumps({"prefix": prefix, "share": get_package_share_directory("mapf_gpt_ros"),
                  "msgs_prefix": get_package_prefix("mapf_gpt_msgs"),
                  "executables": sorted(os.listdir(lib)), "lib": lib,
                  "module": mapf_gpt_ros.__file__, "msgs_module": mapf_gpt_msgs.msg.__file__,
                  "weights": list(mapf_gpt_weights.__path__)}))
"""


def _clean_env(**extra) -> dict:
    """This process's environment without what an activated venv or a ROS set-up adds."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("AMENT_PREFIX_PATH", "CMAKE_PREFIX_PATH", "VIRTUAL_ENV", "PYTHONPATH",
                        "COLCON_PREFIX_PATH")}
    env["PATH"] = os.pathsep.join(p for p in env.get("PATH", "").split(os.pathsep)
                                  if not p.startswith(str(VENV)))
    env.update(extra)
    return env


def _bash(script: str, cwd: Path, **extra) -> subprocess.CompletedProcess:
    return subprocess.run(["bash", "-c", "set -eo pipefail\n" + script], cwd=cwd,
                          env=_clean_env(**extra), capture_output=True, text=True, timeout=900)


def _lookup(setup: str, cwd: Path) -> dict:
    out = _bash(f"{setup}\npython - <<'PY'\n{LOOKUP}\nPY", cwd)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def _console_scripts() -> set[str]:
    return {ep.name for ep in distribution("mapf_gpt_ros").entry_points
            if ep.group == "console_scripts"}


def test_node_executables_have_snake_case_names():
    scripts = _console_scripts()
    assert NODE_EXECUTABLES <= scripts
    assert all(name.isidentifier() and name.islower() for name in scripts - {"mapf-gpt"}), scripts


def test_activated_venv_registers_mapf_gpt_ros_in_the_ament_index():
    found = _lookup(f"source {VENV}/bin/activate", REPO)
    assert Path(found["prefix"]) == VENV
    assert (Path(found["share"]) / "package.xml").read_text() == (REPO / "package.xml").read_text()
    assert Path(found["msgs_prefix"]) == VENV
    assert set(found["executables"]) == _console_scripts()
    for name in NODE_EXECUTABLES:
        run = subprocess.run([str(Path(found["lib"]) / name), "--help"], capture_output=True,
                             text=True, timeout=120, env=_clean_env())
        assert run.returncode == 0, run.stderr
        assert run.stdout.startswith(f"usage: {name}"), run.stdout[:200]


def test_deactivate_restores_ament_prefix_path():
    out = _bash(f"source {VENV}/bin/activate; source {VENV}/bin/activate\n"
                "echo \"active=$AMENT_PREFIX_PATH\"; deactivate; echo \"after=$AMENT_PREFIX_PATH\"",
                REPO, AMENT_PREFIX_PATH="/opt/ros/jazzy")
    assert out.returncode == 0, out.stderr
    assert f"active={VENV}:/opt/ros/jazzy\n" in out.stdout
    assert out.stdout.endswith("after=/opt/ros/jazzy\n"), out.stdout


def _tracked_files() -> list[str]:
    listed = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard",
                             "-z"], cwd=REPO, capture_output=True, check=True).stdout
    return [name for name in listed.decode().split("\0") if name and (REPO / name).is_file()]


@pytest.mark.slow
def test_colcon_builds_both_packages_and_ros2_run_lookup_finds_the_nodes(tmp_path):
    if shutil.which("colcon", path=str(VENV / "bin")) is None:
        pytest.fail("colcon is missing from the venv: it is in requirements.txt (scripts/setup.sh)")
    source = tmp_path / "ws" / "src" / "mapf_gpt_ros"
    for name in _tracked_files():
        (source / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(REPO / name, source / name)
    ws = tmp_path / "ws"
    build = _bash(f"source {VENV}/bin/activate\n{COLCON_BUILD}", ws,
                  COLCON_HOME=str(tmp_path / "colcon_home"))
    assert build.returncode == 0, build.stdout[-3000:] + build.stderr[-3000:]
    assert "2 packages finished" in build.stdout, build.stdout[-2000:]

    found = _lookup(f"source {VENV}/bin/activate\nsource install/setup.bash", ws)
    install = ws / "install"
    assert Path(found["prefix"]) == install / "mapf_gpt_ros"
    assert Path(found["msgs_prefix"]) == install / "mapf_gpt_msgs"
    # the workspace's copies, not the venv's editable install, are what Python imports
    assert Path(found["module"]).is_relative_to(install / "mapf_gpt_ros")
    assert Path(found["msgs_module"]).is_relative_to(install / "mapf_gpt_msgs")
    assert (Path(found["weights"][0]) / "default.pt").is_file()
    assert NODE_EXECUTABLES <= set(found["executables"])
    run = _bash(f"source {VENV}/bin/activate\nsource install/setup.bash\n"
                f"{found['lib']}/simulator_node --help", ws)
    assert run.returncode == 0, run.stderr
    assert run.stdout.startswith("usage: simulator_node")

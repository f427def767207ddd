"""package.xml declares exactly the ROS packages that mapf_gpt_ros imports."""
from __future__ import annotations

import ast
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def ros_packages_installed() -> set[str]:
    """Every package of the venv's ament index (what `ros2 pkg list` would print)."""
    index = Path(sys.prefix) / "share" / "ament_index" / "resource_index" / "packages"
    return {p.name for p in index.iterdir()}


def imported_top_level(folder: Path) -> set[str]:
    names = set()
    for path in folder.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names.add(node.module.split(".")[0])
    return names


def test_package_xml_declares_exactly_the_imported_ros_packages():
    root = ET.parse(REPO / "package.xml").getroot()
    declared = {e.text for e in root.iter("exec_depend") if not e.text.startswith("python3-")}
    ros = ros_packages_installed() - {"mapf_gpt_ros"}
    used = imported_top_level(REPO / "mapf_gpt_ros") & ros
    assert used, "no ROS import found: the index lookup is broken"
    assert declared == used

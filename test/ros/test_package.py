"""package.xml declares every ROS interface package dea_twin imports (issue 19): a
ros2 run on a full install resolves its dependencies from package.xml alone."""

from __future__ import annotations

import ast
import xml.etree.ElementTree as ET

from conftest import ROOT

# The packages whose names say they hold ROS interfaces (msg/srv/action definitions).
INTERFACE_SUFFIXES = ('_msgs', '_interfaces', '_srvs')


def imported_interface_packages() -> set[str]:
    """Top-level packages named like interface packages, imported anywhere in dea_twin/
    (also inside functions: the node imports some message types lazily)."""
    found: set[str] = set()
    for path in (ROOT / 'dea_twin').rglob('*.py'):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module] if isinstance(node, ast.ImportFrom) and node.module
                     and node.level == 0 else [])
            found.update(n.split('.')[0] for n in names
                         if n.split('.')[0].endswith(INTERFACE_SUFFIXES))
    return found


def test_package_xml_declares_every_interface_package():
    root = ET.parse(ROOT / 'package.xml').getroot()
    declared = {e.text.strip() for tag in ('depend', 'exec_depend') for e in root.iter(tag)}
    used = imported_interface_packages()
    assert {'sensor_msgs', 'std_srvs', 'rosgraph_msgs', 'builtin_interfaces'} <= used
    assert used - declared == set(), sorted(used - declared)

"""Layering: only ``roadside_perception/ros/`` may import rclpy or ROS message packages.

Every other module of the package and all of ``roadside_msgs_py`` is parsed with ``ast`` (never
imported) and each ``import``/``from ... import`` — also ``importlib.import_module("...")`` and
``__import__("...")`` with a literal name — is checked against the forbidden set.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "ros2_ws" / "src"
RP = SRC / "roadside_perception" / "roadside_perception"
MSGS_PY = SRC / "roadside_msgs_py" / "roadside_msgs_py"
ALLOWED_DIR = RP / "ros"

FORBIDDEN_EXACT = {"rclpy", "rcl_interfaces", "builtin_interfaces", "launch", "launch_ros",
                   "rosidl_runtime_py", "rosidl_parser", "ament_index_python", "message_filters",
                   "cv_bridge", "tf2_ros"}
FORBIDDEN_SUFFIXES = ("_msgs", "_srvs", "_interfaces")


def is_forbidden(module: str) -> bool:
    top = module.split(".")[0]
    return top in FORBIDDEN_EXACT or top.endswith(FORBIDDEN_SUFFIXES)


def imported_modules(tree: ast.AST) -> list[tuple[int, str]]:
    """(line, absolute module name) of every import in ``tree``; relative imports skipped."""
    found: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.append((node.lineno, node.module))
        elif isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant):
            func = node.func
            name = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", "")
            if name in ("import_module", "__import__") and isinstance(node.args[0].value, str):
                found.append((node.lineno, node.args[0].value))
    return found


def violations(path: Path) -> list[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    return [f"{path.relative_to(ROOT)}:{line}: imports {name!r}"
            for line, name in imported_modules(tree) if is_forbidden(name)]


def core_modules() -> list[Path]:
    files = [p for p in RP.rglob("*.py") if ALLOWED_DIR not in p.parents]
    files += list(MSGS_PY.rglob("*.py"))
    return sorted(files)


def test_core_modules_exist() -> None:
    names = {p.name for p in core_modules()}
    assert {"errors.py", "geometry.py", "__init__.py"} <= names


def test_no_ros_imports_outside_ros_package() -> None:
    problems = [v for path in core_modules() for v in violations(path)]
    assert not problems, "ROS imports outside roadside_perception/ros/:\n" + "\n".join(problems)


@pytest.mark.parametrize(("source", "bad"), [
    ("import rclpy", True),
    ("from rclpy.node import Node", True),
    ("import sensor_msgs.msg as sm", True),
    ("from geometry_msgs.msg import PoseArray", True),
    ("from std_srvs.srv import Trigger", True),
    ("import importlib\nimportlib.import_module('visualization_msgs.msg')", True),
    ("__import__('rclpy')", True),
    ("def f():\n    from diagnostic_msgs.msg import KeyValue", True),
    ("import roadside_msgs_py", False),
    ("from rosbags.typesys import Stores", False),
    ("from .ros import conversions", False),
    ("import numpy as np", False),
])
def test_checker_flags_ros_imports(source: str, bad: bool) -> None:
    flagged = [name for _, name in imported_modules(ast.parse(source)) if is_forbidden(name)]
    assert bool(flagged) is bad, (source, flagged)


def test_ros_package_does_import_rclpy() -> None:
    """The allowed directory really is where the adapters live (guards a wrong ALLOWED_DIR)."""
    node = ALLOWED_DIR / "detector_node.py"
    assert any(name == "rclpy" for _, name in imported_modules(ast.parse(node.read_text())))

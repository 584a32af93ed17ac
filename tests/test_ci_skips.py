"""Skips cannot hide breakage: with CI=true a skip in the ROS suite fails the run, and every
module of the package imports (no test skips one that is missing or broken).

The ROS-suite rule lives in ``tests/ros/conftest.py``; it is exercised here on a copy of that
conftest in a scratch directory with one test that skips and one module that skips on import,
run by a child pytest with and without ``CI=true``.
"""

from __future__ import annotations

import importlib
import os
import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest
import roadside_perception

ROOT = Path(__file__).resolve().parents[1]
ROS_TESTS = ROOT / "tests" / "ros"


def _run_copy(tmp_path: Path, ci: str | None) -> subprocess.CompletedProcess[str]:
    ros = tmp_path / "ros"
    ros.mkdir(exist_ok=True)
    for name in ("conftest.py", "ros_helpers.py"):
        (ros / name).write_text((ROS_TESTS / name).read_text())
    (ros / "test_skips.py").write_text(
        "import pytest\n\n"
        "def test_runs():\n    assert True\n\n"
        "def test_skips():\n    pytest.skip('no camera on this machine')\n")
    (ros / "test_module_skip.py").write_text(
        "import pytest\n\npytest.importorskip('no_such_module_rp14')\n\n"
        "def test_never():\n    assert True\n")
    (tmp_path / "pytest.ini").write_text("[pytest]\n")
    env = {k: v for k, v in os.environ.items() if k != "CI"}
    if ci is not None:
        env["CI"] = ci
    src = ROOT / "ros2_ws" / "src"
    env["PYTHONPATH"] = os.pathsep.join(
        [str(ros), str(src / "roadside_perception"), str(src / "roadside_msgs_py"),
         env.get("PYTHONPATH", "")])
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-rs",
           "--continue-on-collection-errors", str(ros)]
    return subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=300)


def test_ros_skips_pass_locally_and_fail_with_ci(tmp_path: Path) -> None:
    local = _run_copy(tmp_path, None)
    assert local.returncode == 0, local.stdout + local.stderr
    assert "1 passed, 2 skipped" in local.stdout, local.stdout
    ci = _run_copy(tmp_path, "true")
    assert ci.returncode != 0, ci.stdout
    assert "1 failed, 1 passed, 1 error" in ci.stdout, ci.stdout
    assert "CI=true: a skip in the ROS suite is a failure" in ci.stdout
    assert "no camera on this machine" in ci.stdout and "no_such_module_rp14" in ci.stdout
    off = _run_copy(tmp_path, "false")  # CI=false / 0 / empty: a user's machine
    assert off.returncode == 0 and "2 skipped" in off.stdout, off.stdout


def _modules() -> list[str]:
    pkg = Path(roadside_perception.__file__).parent
    return sorted(m.name for m in pkgutil.walk_packages([str(pkg)], "roadside_perception."))


@pytest.mark.parametrize("name", _modules())
def test_every_package_module_imports(name: str) -> None:
    """An ImportError anywhere in the package fails here, whatever the other tests import."""
    importlib.import_module(name)

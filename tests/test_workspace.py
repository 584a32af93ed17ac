"""Workspace layout: ament_python packages that colcon and `ros2 run` (real or fallback) accept."""

from __future__ import annotations

import configparser
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SRC = REPO / "ros2_ws" / "src"
FALLBACK = REPO / "tools" / "ros2-fallback" / "ros2"
PACKAGES = ["roadside_perception", "roadside_msgs_py"]


@pytest.mark.parametrize("package", PACKAGES)
def test_package_xml_is_valid_format3_ament_python(package: str) -> None:
    catkin_pkg = pytest.importorskip("catkin_pkg.package")
    pkg = catkin_pkg.parse_package(str(SRC / package / "package.xml"))
    assert pkg.package_format == 3
    assert pkg.name == package
    assert pkg.get_build_type() == "ament_python"
    # catkin_pkg silently degrades packages whose maintainer e-mail it rejects
    assert all("@" in m.email and "." in m.email.split("@")[1] for m in pkg.maintainers)


@pytest.mark.parametrize("package", PACKAGES)
def test_scripts_install_under_lib_package(package: str) -> None:
    cfg = configparser.ConfigParser()
    cfg.read(SRC / package / "setup.cfg")
    assert cfg["install"]["install_scripts"] == f"$base/lib/{package}"
    assert cfg["develop"]["script_dir"] == f"$base/lib/{package}"
    assert (SRC / package / "resource" / package).is_file()


def _fake_prefix(tmp_path: Path) -> Path:
    prefix = tmp_path / "install"
    (prefix / "share/ament_index/resource_index/packages").mkdir(parents=True)
    (prefix / "share/ament_index/resource_index/packages/demo_pkg").touch()
    lib = prefix / "lib" / "demo_pkg"
    lib.mkdir(parents=True)
    exe = lib / "hello"
    exe.write_text("#!/bin/sh\necho hello \"$@\"\n")
    exe.chmod(0o755)
    return prefix


def _fallback(args: list[str], prefix: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "AMENT_PREFIX_PATH": str(prefix)}
    return subprocess.run([sys.executable, str(FALLBACK), *args], env=env, text=True,
                          capture_output=True, timeout=30, check=False)


def test_fallback_runs_executable_with_arguments(tmp_path: Path) -> None:
    args = ["run", "demo_pkg", "hello", "--ros-args", "-p", "a:=1"]
    out = _fallback(args, _fake_prefix(tmp_path))
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "hello --ros-args -p a:=1"


def test_fallback_lists_executables(tmp_path: Path) -> None:
    out = _fallback(["pkg", "executables", "demo_pkg"], _fake_prefix(tmp_path))
    assert out.stdout.split() == ["demo_pkg", "hello"]


@pytest.mark.parametrize(("args", "message"), [
    (["run", "no_such_pkg", "hello"], "package 'no_such_pkg' not found"),
    (["run", "demo_pkg", "nope"], "no executable 'nope' in package 'demo_pkg' (known: hello)"),
    (["launch", "demo_pkg", "x.launch.py"], "verb 'launch' is not available"),
])
def test_fallback_errors_are_clear(tmp_path: Path, args: list[str], message: str) -> None:
    out = _fallback(args, _fake_prefix(tmp_path))
    assert out.returncode == 1
    assert message in out.stderr


def test_built_workspace_exposes_console_scripts() -> None:
    install = REPO / "ros2_ws" / "install"
    if not (install / "roadside_perception").is_dir():
        pytest.skip("workspace not built (run ./setup.sh)")
    out = _fallback(["pkg", "executables", "roadside_perception"], install / "roadside_perception")
    names = {line.split()[1] for line in out.stdout.splitlines()}
    assert {"detector", "v2i_consumer", "synth", "train", "bag_tool"} <= names

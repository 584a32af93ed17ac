"""config/detector.yaml matches DetectorConfig and loads into the node; launch files parse.

The launch files are never imported (launch/launch_ros are not installed here): they are parsed
with ast and checked for the package's real executables, arguments and config path.
"""

from __future__ import annotations

import ast
import dataclasses
from pathlib import Path

import pytest
import yaml
from rclpy.parameter import Parameter
from roadside_perception.ros.detector_node import DetectorNode
from roadside_perception.ros.params import DetectorConfig
from ros_helpers import FakePerception, RosHarness

PKG = Path(__file__).resolve().parents[2] / "ros2_ws" / "src" / "roadside_perception"
YAML = PKG / "config" / "detector.yaml"
LAUNCH = sorted((PKG / "launch").glob("*.launch.py"))


def test_yaml_lists_every_parameter_with_its_default() -> None:
    doc = yaml.safe_load(YAML.read_text())
    params = doc["/**/detector"]["ros__parameters"]
    defaults = {f.name: f.default for f in dataclasses.fields(DetectorConfig)}
    assert params == defaults
    assert {k: type(v) for k, v in params.items()} == {k: type(v) for k, v in defaults.items()}


def test_yaml_loads_into_namespaced_node_and_overrides_win(ros: RosHarness) -> None:
    node = DetectorNode(perception=FakePerception(), context=ros.ctx, namespace="cam_east",
                        cli_args=["--ros-args", "--params-file", str(YAML),
                                  "-p", "qos_depth:=3", "-p", "marker_style:=cube"])
    ros.add_node(node)
    assert node.config == dataclasses.replace(DetectorConfig(), qos_depth=3, marker_style="cube")
    assert node.sensor_id == "cam_east/detector"


def test_yaml_values_reach_the_config(ros: RosHarness, tmp_path) -> None:
    doc = yaml.safe_load(YAML.read_text())
    doc["/**/detector"]["ros__parameters"]["conf_threshold"] = 0.4
    path = tmp_path / "p.yaml"
    path.write_text(yaml.safe_dump(doc))
    node = ros.add_node(DetectorNode(perception=FakePerception(), context=ros.ctx,
                                     cli_args=["--ros-args", "--params-file", str(path)],
                                     parameter_overrides=[Parameter("frame_id", value="F2")]))
    assert (node.config.conf_threshold, node.config.frame_id) == (0.4, "F2")


@pytest.mark.parametrize("path", LAUNCH, ids=lambda p: p.name)
def test_launch_file_is_valid_python_with_generate_function(path: Path) -> None:
    tree = ast.parse(path.read_text())
    functions = {n.name for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)}
    assert "generate_launch_description" in functions
    imports = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    assert imports <= {"launch", "launch.actions", "launch.conditions", "launch.substitutions",
                       "launch.launch_description_sources", "launch_ros.actions",
                       "launch_ros.substitutions"}, imports


def test_launch_files_name_real_executables_and_files() -> None:
    setup = (PKG / "setup.py").read_text()
    names = [p.name for p in LAUNCH]
    assert names == ["detector.launch.py", "multi_camera.launch.py"]
    single = (PKG / "launch" / "detector.launch.py").read_text()
    for exe in ("detector", "v2i_consumer"):
        assert f'executable="{exe}"' in single and f"{exe} = " in setup
    assert '"config", "detector.yaml"' in single
    multi = (PKG / "launch" / "multi_camera.launch.py").read_text()
    assert '"detector.launch.py"' in multi and 'CAMERAS = ("north", "south")' in multi
    # replay with bag_tool play --clock: both files pass use_sim_time on to every node
    assert 'DeclareLaunchArgument("use_sim_time"' in single and "parameters=[_sim_time" in single
    assert '"use_sim_time": LaunchConfiguration("use_sim_time")' in multi

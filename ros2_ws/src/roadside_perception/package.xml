<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>roadside_perception</name>
  <version>0.1.0</version>
  <description>One-stage monocular roadside perception: YOLOv5 ground-plane detector, UAV ground-truth pipeline, Kalman tracking and V2I vehicle-state output for a fixed intersection camera.</description>
  <maintainer email="maintainers@roadside-perception.org">roadside-perception maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>roadside_msgs_py</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- torch, filterpy, mcap, rosbags, simplejpeg, onnx/onnxruntime and matplotlib have no (or no matching)
       rosdep keys: they are pinned in requirements.lock at the repository root and installed by
       setup.sh into the workspace's venv. -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

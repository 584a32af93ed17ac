"""Two cameras = two detector nodes under two namespaces (ROS 2 Jazzy, launch_ros).

    ros2 launch roadside_perception multi_camera.launch.py \\
        north_model:=/data/models/north.pt north_calibration:=/data/sites/north.yaml \\
        south_model:=/data/models/south.pt south_calibration:=/data/sites/south.yaml

Each camera publishes its own ``/<ns>/vehicles``, ``/<ns>/vehicle_states``, ... and reads
``/<ns>/image_raw[/compressed]``; every node reports on the shared ``/diagnostics`` under its
own fully qualified name. Each camera needs the model trained for its viewpoint and its site
calibration (sensor_id defaults to ``<ns>/detector``).
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, IncludeLaunchDescription
from launch.launch_description_sources import PythonLaunchDescriptionSource
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.substitutions import FindPackageShare

CAMERAS = ("north", "south")


def generate_launch_description():
    single = PathJoinSubstitution([FindPackageShare("roadside_perception"), "launch",
                                   "detector.launch.py"])
    actions = [DeclareLaunchArgument("use_sim_time", default_value="false",
                                     description="true: every node's clock follows /clock")]
    for cam in CAMERAS:
        actions += [
            DeclareLaunchArgument(f"{cam}_namespace", default_value=f"cam_{cam}"),
            DeclareLaunchArgument(f"{cam}_model", default_value="",
                                  description=f"checkpoint of the {cam} camera"),
            DeclareLaunchArgument(f"{cam}_calibration", default_value="",
                                  description=f"site calibration of the {cam} camera"),
        ]
        actions.append(IncludeLaunchDescription(
            PythonLaunchDescriptionSource(single),
            launch_arguments={
                "namespace": LaunchConfiguration(f"{cam}_namespace"),
                "model_path": LaunchConfiguration(f"{cam}_model"),
                "calibration": LaunchConfiguration(f"{cam}_calibration"),
                "use_sim_time": LaunchConfiguration("use_sim_time"),
            }.items(),
        ))
    return LaunchDescription(actions)

"""Launch one roadside detector node (one camera) — ROS 2 Jazzy, launch_ros.

    ros2 launch roadside_perception detector.launch.py
    ros2 launch roadside_perception detector.launch.py namespace:=cam_north \\
        model_path:=/data/models/north.pt calibration:=/data/sites/north.yaml \\
        image_topic:=/north/camera/image_raw compressed_topic:=/north/camera/image_raw/compressed

Parameters come from ``params_file`` (default: this package's config/detector.yaml); the
``model_path``, ``calibration``, ``device`` and ``publish_debug_image`` arguments override it
only when given (empty = keep the file's value). The node runs in ``namespace`` (default
``camera``, so it reads ``/camera/image_raw[/compressed]`` as recorded in the sample bags) and
publishes ``<namespace>/vehicles``, ``vehicle_states``, ``vehicle_markers``, ``debug_image``.
``consumer:=true`` also starts a v2i_consumer on the same namespace. ``use_sim_time:=true``
gives both nodes the ``/clock`` time (replay with ``bag_tool play BAG --clock``).
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

PACKAGE = "roadside_perception"
OVERRIDABLE = ("model_path", "calibration", "device", "publish_debug_image")


def _sim_time(context):
    return {"use_sim_time": LaunchConfiguration("use_sim_time").perform(context).lower() == "true"}


def _detector(context, *args, **kwargs):
    overrides = {}
    for name in OVERRIDABLE:
        value = LaunchConfiguration(name).perform(context)
        if value != "":
            overrides[name] = value.lower() == "true" if name == "publish_debug_image" else value
    params_file = LaunchConfiguration("params_file").perform(context)
    parameters = [params_file] + ([overrides] if overrides else []) + [_sim_time(context)]
    return [Node(
        package=PACKAGE,
        executable="detector",
        name="detector",
        namespace=LaunchConfiguration("namespace"),
        parameters=parameters,
        remappings=[
            ("image_raw", LaunchConfiguration("image_topic")),
            ("image_raw/compressed", LaunchConfiguration("compressed_topic")),
        ],
        output="screen",
        emulate_tty=True,
    )]


def _consumer(context, *args, **kwargs):
    return [Node(
        package=PACKAGE,
        executable="v2i_consumer",
        name="v2i_consumer",
        namespace=LaunchConfiguration("namespace"),
        parameters=[_sim_time(context)],
        output="screen",
        emulate_tty=True,
        condition=IfCondition(LaunchConfiguration("consumer")),
    )]


def generate_launch_description():
    default_params = PathJoinSubstitution([FindPackageShare(PACKAGE), "config", "detector.yaml"])
    return LaunchDescription([
        DeclareLaunchArgument("namespace", default_value="camera",
                              description="namespace of this camera's node and topics"),
        DeclareLaunchArgument("params_file", default_value=default_params,
                              description="parameter YAML for the detector node"),
        DeclareLaunchArgument("model_path", default_value="",
                              description="detector checkpoint; empty: params_file / default"),
        DeclareLaunchArgument("calibration", default_value="",
                              description="site calibration YAML; empty: params_file / beside"
                                          " the model"),
        DeclareLaunchArgument("device", default_value="", description="e.g. cpu, cuda:0"),
        DeclareLaunchArgument("publish_debug_image", default_value="",
                              description="true/false; empty: params_file"),
        DeclareLaunchArgument("image_topic", default_value="image_raw",
                              description="raw image input (relative to namespace)"),
        DeclareLaunchArgument("compressed_topic", default_value="image_raw/compressed",
                              description="compressed image input (relative to namespace)"),
        DeclareLaunchArgument("consumer", default_value="false",
                              description="also start a v2i_consumer (live table)"),
        DeclareLaunchArgument("use_sim_time", default_value="false",
                              description="true: node clocks follow /clock (bag_tool play "
                                          "--clock)"),
        OpaqueFunction(function=_detector),
        OpaqueFunction(function=_consumer),
    ])

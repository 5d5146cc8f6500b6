"""Launch odom_node (and optionally a bag replay) on a full ROS 2 install.

ros2 launch super4dr_ros super4dr.launch.py [params_file:=...] [bag:=/path/to/bag]
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, ExecuteProcess
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PythonExpression
from launch_ros.actions import Node


def generate_launch_description() -> LaunchDescription:
    share = get_package_share_directory("super4dr_ros")
    params = LaunchConfiguration("params_file")
    bag = LaunchConfiguration("bag")
    return LaunchDescription([
        DeclareLaunchArgument("params_file", default_value=os.path.join(share, "config", "odom_node.yaml")),
        DeclareLaunchArgument("bag", default_value="", description="recording to replay (empty: none)"),
        DeclareLaunchArgument("rate", default_value="1.0"),
        Node(package="super4dr_ros", executable="odom_node", name="super4dr_odometry", parameters=[params],
             output="screen"),
        ExecuteProcess(
            cmd=["super4dr", "replay", bag, "--rate", LaunchConfiguration("rate")],
            condition=IfCondition(PythonExpression(["'", bag, "' != ''"])),
            output="screen",
        ),
    ])

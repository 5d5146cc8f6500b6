"""Launch odom_node and map_optimizer_node (optionally a bag replay and RViz) on a full ROS 2 install.

ros2 launch super4dr_ros super4dr.launch.py [params_file:=...] [map_params_file:=...] [extrinsics:=...]
    [bag:=/path/to/bag] [rate:=1.0] [rviz:=true]

Then `ros2 service call /super4dr_map_optimizer/optimize std_srvs/srv/Trigger` optimizes the gathered keyframes.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument, ExecuteProcess
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PythonExpression
from launch_ros.actions import Node

from launch import LaunchDescription

MAP_INPUT = [("radar/points", "radar/static_points")]  # map_optimizer_node gathers odom_node's static points


def generate_launch_description() -> LaunchDescription:
    share = get_package_share_directory("super4dr_ros")
    params = LaunchConfiguration("params_file")
    map_params = LaunchConfiguration("map_params_file")
    extrinsics = LaunchConfiguration("extrinsics")
    bag = LaunchConfiguration("bag")
    has_extrinsics = PythonExpression(["'", extrinsics, "' != ''"])
    no_extrinsics = IfCondition(PythonExpression(["not ", has_extrinsics]))

    return LaunchDescription([
        DeclareLaunchArgument("params_file", default_value=os.path.join(share, "config", "odom_node.yaml")),
        DeclareLaunchArgument("map_params_file", default_value=os.path.join(share, "config", "map_optimizer.yaml")),
        DeclareLaunchArgument("extrinsics", default_value="",
                              description="params file with extrinsics.* for both nodes (e.g. a recording's "
                                          "extrinsics.yaml)"),
        DeclareLaunchArgument("bag", default_value="", description="recording to replay (empty: none)"),
        DeclareLaunchArgument("rate", default_value="1.0"),
        DeclareLaunchArgument("rviz", default_value="false"),
        Node(package="super4dr_ros", executable="odom_node", name="super4dr_odometry", parameters=[params],
             output="screen", condition=no_extrinsics),
        Node(package="super4dr_ros", executable="odom_node", name="super4dr_odometry",
             parameters=[params, extrinsics], output="screen", condition=IfCondition(has_extrinsics)),
        # the map is made of the odometry's static points of each scan (movers and ghosts removed), not every raw
        # radar point: radar/points remapped to odom_node's radar/static_points
        Node(package="super4dr_ros", executable="map_optimizer_node", name="super4dr_map_optimizer",
             parameters=[map_params], remappings=MAP_INPUT, output="screen", condition=no_extrinsics),
        Node(package="super4dr_ros", executable="map_optimizer_node", name="super4dr_map_optimizer",
             parameters=[map_params, extrinsics], remappings=MAP_INPUT, output="screen",
             condition=IfCondition(has_extrinsics)),
        ExecuteProcess(
            cmd=["super4dr", "replay", bag, "--rate", LaunchConfiguration("rate")],
            condition=IfCondition(PythonExpression(["'", bag, "' != ''"])),
            output="screen",
        ),
        Node(package="rviz2", executable="rviz2", name="rviz2",
             arguments=["-d", os.path.join(share, "rviz", "super4dr.rviz")],
             condition=IfCondition(LaunchConfiguration("rviz"))),
    ])

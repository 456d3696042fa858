"""ros2 launch sdv sdv.launch.py [agent:=policy|expert] [family:=dense] [town_seed:=1100] [viewer:=false]
                                [operator_key:=keys/operator.pub]

The graph `sdv-graph` starts, for a full ROS 2 install: town_sim, segmenter (policy
only), instruction_encoder and the agent, each its own process, all reading
share/sdv/config/sdv.yaml (the file sdv-graph reads) with the launch arguments on top;
`viewer:=true` adds the Foxglove viewer node; `operator_key:=` the operator's public key
puts the encoder in authenticated mode (only instructions signed with sdv-say --key).
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition, LaunchConfigurationEquals
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from launch import LaunchDescription


def generate_launch_description() -> LaunchDescription:
    config = os.path.join(get_package_share_directory("sdv"), "config", "sdv.yaml")
    family, seed = LaunchConfiguration("family"), LaunchConfiguration("town_seed")
    sim_overrides = {"town_family": family, "town_seed": seed}
    return LaunchDescription(
        [
            DeclareLaunchArgument("agent", default_value="policy", description="policy (ModelV2) or expert"),
            DeclareLaunchArgument("family", default_value="dense", description="town family"),
            DeclareLaunchArgument("town_seed", default_value="1100", description="town seed"),
            DeclareLaunchArgument("viewer", default_value="false", description="also start the Foxglove viewer"),
            DeclareLaunchArgument(
                "operator_key",
                default_value="",
                description="operator's public key (sdv-keystore): take only signed instructions",
            ),
            Node(package="sdv", executable="town_sim", name="town_sim", parameters=[config, sim_overrides], output="screen"),
            Node(
                package="sdv",
                executable="instruction_encoder",
                name="instruction_encoder",
                parameters=[config, {"operator_public_key": LaunchConfiguration("operator_key")}],
                output="screen",
            ),
            Node(
                package="sdv",
                executable="segmenter",
                name="segmenter",
                parameters=[config],
                output="screen",
                condition=LaunchConfigurationEquals("agent", "policy"),
            ),
            Node(
                package="sdv",
                executable="policy",
                name="policy",
                parameters=[config],
                output="screen",
                condition=LaunchConfigurationEquals("agent", "policy"),
            ),
            Node(
                package="sdv",
                executable="expert",
                name="expert",
                parameters=[config],
                output="screen",
                condition=LaunchConfigurationEquals("agent", "expert"),
            ),
            Node(
                package="sdv",
                executable="viewer",
                name="viewer",
                parameters=[config],
                output="screen",
                condition=IfCondition(LaunchConfiguration("viewer")),
            ),
        ]
    )

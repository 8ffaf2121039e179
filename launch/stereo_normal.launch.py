# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""Launch the normal-stereo triangulation node with a parameter file."""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description():
    """Return the launch description: one node, parameters from ``params_file``."""
    default_params = os.path.join(
        get_package_share_directory('stereo_normal_ros'), 'config', 'stereo_normal.yaml')
    return LaunchDescription([
        DeclareLaunchArgument(
            'params_file', default_value=default_params,
            description='YAML file with the node parameters (rig, limits, QoS)'),
        Node(
            package='stereo_normal_ros',
            executable='triangulation_node',
            name='stereo_normal_triangulation',
            parameters=[LaunchConfiguration('params_file')],
            output='screen',
        ),
    ])

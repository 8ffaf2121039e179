# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""Launch the normal-stereo triangulation node (a managed node) with a parameter file."""

from launch import LaunchDescription
from launch_ros.actions import Node
from stereo_normal_ros.ros import launch_args


def generate_launch_description():
    """Return the launch description: one node, parameters from ``params_file``."""
    return LaunchDescription(
        launch_args.lifecycle_arguments(
            'YAML file with the node parameters (rig, limits, QoS)', 'the node')
        + launch_args.with_fastdds_profile([
            Node(
                package='stereo_normal_ros',
                executable='triangulation_node',
                name='stereo_normal_triangulation',
                **launch_args.node_options(),
            ),
        ]))

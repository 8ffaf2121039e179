# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""Launch the normal-stereo triangulation node (a managed node) with a parameter file."""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, GroupAction, SetEnvironmentVariable
from launch.conditions import IfCondition
from launch.substitutions import (
    AndSubstitution, LaunchConfiguration, NotEqualsSubstitution)
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue


def generate_launch_description():
    """Return the launch description: one node, parameters from ``params_file``."""
    share = get_package_share_directory('stereo_normal_ros')
    default_params = os.path.join(share, 'config', 'stereo_normal.yaml')
    default_profile = os.path.join(share, 'config', 'fastdds_large_images.xml')
    fastdds_profile = LaunchConfiguration('fastdds_profile')
    # 'none' (or '', which ros2 launch's command line cannot pass): no profile.
    with_profile = IfCondition(AndSubstitution(NotEqualsSubstitution(fastdds_profile, ''),
                                               NotEqualsSubstitution(fastdds_profile, 'none')))
    return LaunchDescription([
        DeclareLaunchArgument(
            'params_file', default_value=default_params,
            description='YAML file with the node parameters (rig, limits, QoS)'),
        DeclareLaunchArgument(
            'namespace', default_value='',
            description='namespace of the node (and of its relative topics)'),
        DeclareLaunchArgument(
            'use_sim_time', default_value='false',
            description='true: run on the /clock topic (ros2 bag play --clock)'),
        DeclareLaunchArgument(
            'autostart', default_value='true',
            description='true: configure and activate at start; false: stay unconfigured '
                        'for a lifecycle manager (or ros2 lifecycle set)'),
        DeclareLaunchArgument(
            'log_level', default_value='info',
            description='logging level (debug, info, warn, error, fatal)'),
        DeclareLaunchArgument(
            'fastdds_profile', default_value=default_profile,
            description='Fast DDS XML profile of the node (default: the shipped '
                        'large-image transports); none: Fast DDS defaults'),
        # Scoped: the profile reaches the node, not the processes of a launch
        # file that includes this one.
        GroupAction(scoped=True, actions=[
            SetEnvironmentVariable('FASTRTPS_DEFAULT_PROFILES_FILE', fastdds_profile,
                                   condition=with_profile),
            Node(
                package='stereo_normal_ros',
                executable='triangulation_node',
                name='stereo_normal_triangulation',
                namespace=LaunchConfiguration('namespace'),
                parameters=[LaunchConfiguration('params_file'), {
                    'use_sim_time': ParameterValue(LaunchConfiguration('use_sim_time'),
                                                   value_type=bool),
                    'autostart': ParameterValue(LaunchConfiguration('autostart'),
                                                value_type=bool)}],
                ros_arguments=['--log-level', LaunchConfiguration('log_level')],
                output='screen',
            ),
        ]),
    ])

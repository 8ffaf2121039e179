# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""Launch the keypoint matcher and the triangulation node (managed) from one parameter file."""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, GroupAction, SetEnvironmentVariable
from launch.conditions import IfCondition, UnlessCondition
from launch.substitutions import (
    AndSubstitution, LaunchConfiguration, NotEqualsSubstitution)
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue


def generate_launch_description():
    """Return the launch description: images -> matcher -> triangulation -> points."""
    share = get_package_share_directory('stereo_normal_ros')
    default_params = os.path.join(share, 'config', 'stereo_normal.yaml')
    default_profile = os.path.join(share, 'config', 'fastdds_large_images.xml')
    params_file = LaunchConfiguration('params_file')
    fastdds_profile = LaunchConfiguration('fastdds_profile')
    single_process = LaunchConfiguration('single_process')
    cameras = ('left', 'right', 'top')
    arguments = [
        DeclareLaunchArgument(
            'params_file', default_value=default_params,
            description='YAML file with the parameters of both nodes (rig, matcher, limits)'),
        DeclareLaunchArgument(
            'namespace', default_value='',
            description='namespace of both nodes (and of their relative topics)'),
        DeclareLaunchArgument(
            'use_sim_time', default_value='false',
            description='true: both nodes run on the /clock topic (ros2 bag play --clock)'),
        DeclareLaunchArgument(
            'autostart', default_value='true',
            description='true: both nodes configure and activate at start; false: they stay '
                        'unconfigured for a lifecycle manager (or ros2 lifecycle set)'),
        DeclareLaunchArgument(
            'log_level', default_value='info',
            description='logging level of both nodes (debug, info, warn, error, fatal)'),
        DeclareLaunchArgument(
            'image_transport', default_value='raw',
            description='raw: sensor_msgs/Image; compressed: CompressedImage on '
                        '<image>/compressed'),
        DeclareLaunchArgument(
            'rectify', default_value='false',
            description='true: the matcher rectifies <camera>_image_raw with the camera info'),
        DeclareLaunchArgument(
            'sync_tolerance_s', default_value='0.0',
            description='0: identical stamps pair; > 0: nearest stamps within this many s')]
    for camera in cameras:
        arguments += [
            DeclareLaunchArgument(
                f'{camera}_image', default_value=f'/{camera}/image_rect',
                description=f'rectified image topic of camera {camera}'),
            DeclareLaunchArgument(
                f'{camera}_image_raw', default_value=f'/{camera}/image_raw',
                description=f'raw image topic of camera {camera} (with rectify:=true)'),
            DeclareLaunchArgument(
                f'{camera}_camera_info', default_value=f'/{camera}/camera_info',
                description=f'camera info topic of camera {camera}')]
    arguments += [
        DeclareLaunchArgument(
            'single_process', default_value='false',
            description='true: both nodes in one process (stereo_pipeline_node), the pairs '
                        'passed in memory; keypoint_pairs is still published'),
        DeclareLaunchArgument(
            'fastdds_profile', default_value=default_profile,
            description='Fast DDS XML profile of the processes started here (default: the '
                        'shipped large-image transports); none: Fast DDS defaults')]
    streams = {
        'image_transport': LaunchConfiguration('image_transport'),
        'rectify': ParameterValue(LaunchConfiguration('rectify'), value_type=bool),
        'sync_tolerance_s': ParameterValue(LaunchConfiguration('sync_tolerance_s'),
                                           value_type=float)}
    # What both nodes take besides the parameter file.
    lifecycle = {
        'use_sim_time': ParameterValue(LaunchConfiguration('use_sim_time'), value_type=bool),
        'autostart': ParameterValue(LaunchConfiguration('autostart'), value_type=bool)}
    namespace = LaunchConfiguration('namespace')
    ros_arguments = ['--log-level', LaunchConfiguration('log_level')]
    image_remappings = [(f'{camera}/image_rect', LaunchConfiguration(f'{camera}_image'))
                        for camera in cameras] + [
        (f'{camera}/image_raw', LaunchConfiguration(f'{camera}_image_raw'))
        for camera in cameras]
    info_remappings = [(f'{camera}/camera_info', LaunchConfiguration(f'{camera}_camera_info'))
                       for camera in cameras]
    # 'none' (or '', which ros2 launch's command line cannot pass): no profile.
    with_profile = IfCondition(AndSubstitution(NotEqualsSubstitution(fastdds_profile, ''),
                                               NotEqualsSubstitution(fastdds_profile, 'none')))
    # Scoped: the profile reaches the processes started here, not those of
    # a launch file that includes this one.
    return LaunchDescription(arguments + [GroupAction(scoped=True, actions=[
        SetEnvironmentVariable('FASTRTPS_DEFAULT_PROFILES_FILE', fastdds_profile,
                               condition=with_profile),
        Node(
            package='stereo_normal_ros',
            executable='stereo_matcher_node',
            name='stereo_keypoint_matcher',
            namespace=namespace,
            parameters=[params_file, lifecycle, streams],
            remappings=image_remappings + info_remappings,
            ros_arguments=ros_arguments,
            output='screen',
            condition=UnlessCondition(single_process),
        ),
        Node(
            package='stereo_normal_ros',
            executable='triangulation_node',
            name='stereo_normal_triangulation',
            namespace=namespace,
            parameters=[params_file, lifecycle],
            remappings=info_remappings,
            ros_arguments=ros_arguments,
            output='screen',
            condition=UnlessCondition(single_process),
        ),
        # Both nodes keep their own names: a name here would rename both.
        Node(
            package='stereo_normal_ros',
            executable='stereo_pipeline_node',
            namespace=namespace,
            parameters=[params_file, lifecycle, streams],
            remappings=image_remappings + info_remappings,
            ros_arguments=ros_arguments,
            output='screen',
            condition=IfCondition(single_process),
        ),
    ])])

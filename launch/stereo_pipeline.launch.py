# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""Launch the keypoint matcher and the triangulation node (managed) from one parameter file."""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition, UnlessCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue
from stereo_normal_ros.ros import launch_args


def generate_launch_description():
    """Return the launch description: images -> matcher -> triangulation -> points."""
    single_process = LaunchConfiguration('single_process')
    cameras = ('left', 'right', 'top')
    arguments = launch_args.lifecycle_arguments(
        'YAML file with the parameters of both nodes (rig, matcher, limits)', 'both nodes') + [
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
                        'passed in memory; keypoint_pairs is still published')]
    streams = {
        'image_transport': LaunchConfiguration('image_transport'),
        'rectify': ParameterValue(LaunchConfiguration('rectify'), value_type=bool),
        'sync_tolerance_s': ParameterValue(LaunchConfiguration('sync_tolerance_s'),
                                           value_type=float)}
    image_remappings = [(f'{camera}/image_rect', LaunchConfiguration(f'{camera}_image'))
                        for camera in cameras] + [
        (f'{camera}/image_raw', LaunchConfiguration(f'{camera}_image_raw'))
        for camera in cameras]
    info_remappings = [(f'{camera}/camera_info', LaunchConfiguration(f'{camera}_camera_info'))
                       for camera in cameras]
    return LaunchDescription(arguments + launch_args.with_fastdds_profile([
        Node(
            package='stereo_normal_ros',
            executable='stereo_matcher_node',
            name='stereo_keypoint_matcher',
            remappings=image_remappings + info_remappings,
            condition=UnlessCondition(single_process),
            **launch_args.node_options(streams),
        ),
        Node(
            package='stereo_normal_ros',
            executable='triangulation_node',
            name='stereo_normal_triangulation',
            remappings=info_remappings,
            condition=UnlessCondition(single_process),
            **launch_args.node_options(),
        ),
        # Both nodes keep their own names: a name here would rename both.
        Node(
            package='stereo_normal_ros',
            executable='stereo_pipeline_node',
            remappings=image_remappings + info_remappings,
            condition=IfCondition(single_process),
            **launch_args.node_options(streams),
        ),
    ]))
